// Server-to-client messages (README section 6) and the binary frame's JSON header (section 7).
// Every field is required; the fields that may be unknown are null.
#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/json_codec.hpp"

#include "wire_types.hpp"

#include <algorithm>

namespace apbr::protocol {

using detail::Json;
using detail::Object;
using detail::Value;

namespace {

// In the order of the ServerPayload alternatives.
constexpr std::array<std::string_view, 8> kMessageTypes{"welcome",   "datasets", "opened", "stats",
                                                        "histogram", "error",    "pong",   "script_done"};
static_assert(std::variant_size_v<ServerPayload> == kMessageTypes.size());
constexpr std::array<std::string_view, 1> kFrameTypes{"frame"};
constexpr std::array<std::string_view, 2> kEnvelope{"type", "request_id"};

constexpr std::int64_t kNameLength = 256; // the ceiling of Limits::maxStringLength
constexpr detail::NumberRange kFinite = detail::kAnyFinite;

std::string typeList(std::span<const std::string_view> types) {
  std::string names;
  for (const auto type : types) names += (names.empty() ? "" : ", ") + std::string(type);
  return names;
}

std::int64_t readCount(const Value& value) { return value.integer(0, kMaxSafeInteger); }

template <class T, class Read>
std::optional<T> readNullable(const Value& value, Read read) {
  if (value.isNull()) return std::nullopt;
  return read(value);
}

template <class T, class Write>
Json writeNullable(const std::optional<T>& value, Write write) {
  return value ? Json(write(*value)) : Json(nullptr);
}

std::array<double, 2> readRange(const Value& value) {
  const detail::Array items = value.tuple(2, "numbers [lo, hi]");
  return {items.at(0).number(kFinite), items.at(1).number(kFinite)};
}

Json writeRange(const std::array<double, 2>& range, std::string_view what) {
  return Json::array({detail::finiteNumber(range[0], what), detail::finiteNumber(range[1], what)});
}

Json writeVec3(const Vec3& v, std::string_view what) {
  return Json::array({detail::finiteNumber(v[0], what), detail::finiteNumber(v[1], what), detail::finiteNumber(v[2], what)});
}

// ----- welcome

Limits readLimits(const Value& value) {
  const Object object = value.object();
  object.checkKeys({"max_message_bytes", "max_string_length", "max_transfer_function_points", "max_script_commands",
                    "max_json_depth", "max_unacked_frames", "max_image_size", "max_messages_per_second"});
  Limits limits;
  limits.maxMessageBytes = object.at("max_message_bytes").integer(1024, std::int64_t{64} << 20);
  limits.maxStringLength = object.at("max_string_length").integer(1, 256);
  limits.maxTransferFunctionPoints = object.at("max_transfer_function_points").integer(1, 4096);
  limits.maxScriptCommands = object.at("max_script_commands").integer(1, 10000);
  limits.maxJsonDepth = object.at("max_json_depth").integer(8, 64);
  limits.maxUnackedFrames = object.at("max_unacked_frames").integer(1, 64);
  limits.maxImageSize = object.at("max_image_size").integer(1, kMaxImageSide);
  limits.maxMessagesPerSecond = object.at("max_messages_per_second").integer(1, 1'000'000);
  return limits;
}

Json writeLimits(const Limits& limits) {
  Json out = Json::object();
  out["max_message_bytes"] = limits.maxMessageBytes;
  out["max_string_length"] = limits.maxStringLength;
  out["max_transfer_function_points"] = limits.maxTransferFunctionPoints;
  out["max_script_commands"] = limits.maxScriptCommands;
  out["max_json_depth"] = limits.maxJsonDepth;
  out["max_unacked_frames"] = limits.maxUnackedFrames;
  out["max_image_size"] = limits.maxImageSize;
  out["max_messages_per_second"] = limits.maxMessagesPerSecond;
  return out;
}

Welcome readWelcome(const Object& object) {
  object.checkKeys({"protocol", "server", "session", "budget_bytes", "limits", "transfer_function_presets",
                    "idle_timeout_s", "max_image_pixels"},
                   kEnvelope);
  Welcome welcome;
  welcome.protocol = object.at("protocol").integer(1, 2147483647);
  welcome.server = object.at("server").string(0, kNameLength);
  welcome.session = object.at("session").string(1, kNameLength);
  welcome.budgetBytes = readCount(object.at("budget_bytes"));
  welcome.limits = readLimits(object.at("limits"));
  const detail::Array presets = object.at("transfer_function_presets").array(0, kMaxPresets, "presets");
  for (std::size_t i = 0; i < presets.size(); ++i)
    welcome.transferFunctionPresets.push_back(presets.at(i).string(1, kNameLength));
  welcome.idleTimeoutSeconds = object.at("idle_timeout_s").number({0.0, 86400.0, true, false});
  welcome.maxImagePixels = readNullable<std::int64_t>(object.at("max_image_pixels"), readCount);
  return welcome;
}

void write(const Welcome& welcome, Json& out) {
  out["protocol"] = welcome.protocol;
  out["server"] = welcome.server;
  out["session"] = welcome.session;
  out["budget_bytes"] = welcome.budgetBytes;
  out["limits"] = writeLimits(welcome.limits);
  out["transfer_function_presets"] = welcome.transferFunctionPresets;
  out["idle_timeout_s"] = detail::finiteNumber(welcome.idleTimeoutSeconds, "welcome.idle_timeout_s");
  out["max_image_pixels"] = welcome.maxImagePixels ? Json(*welcome.maxImagePixels) : Json(nullptr);
}

// ----- datasets

FieldDescription readField(const Value& value) {
  const Object object = value.object();
  object.checkKeys({"name", "type", "range", "units"});
  FieldDescription field;
  field.name = object.at("name").string(1, kNameLength);
  field.type = object.at("type").enumeration(detail::kFieldTypes);
  field.range = readNullable<std::array<double, 2>>(object.at("range"), readRange);
  field.units = object.at("units").string(0, kNameLength);
  return field;
}

MeshDescription readMesh(const Value& value) {
  const Object object = value.object();
  object.checkKeys({"name", "colour", "opacity"});
  MeshDescription mesh;
  mesh.name = object.at("name").string(1, kNameLength);
  mesh.colour = object.at("colour").vec3(detail::kUnitRange);
  mesh.opacity = object.at("opacity").number(detail::kUnitRange);
  return mesh;
}

LevelDescription readLevel(const Value& value) {
  const Object object = value.object();
  object.checkKeys({"dims", "spacing"});
  LevelDescription level;
  const detail::Array dims = object.at("dims").tuple(3, "integers");
  for (std::size_t i = 0; i < 3; ++i) level.dims[i] = dims.at(i).integer(1, 2147483647);
  level.spacing = object.at("spacing").vec3(detail::kPositiveLength);
  return level;
}

DatasetDescription readDataset(const Value& value) {
  const Object object = value.object();
  object.checkKeys(
      {"name", "description", "dims", "spacing", "bounds", "fields", "steps", "time_values", "meshes", "levels"});
  DatasetDescription dataset;
  dataset.name = object.at("name").string(1, kNameLength);
  dataset.description = object.at("description").string(0, kMaxTextLength);
  const detail::Array dims = object.at("dims").tuple(3, "integers");
  for (std::size_t i = 0; i < 3; ++i) dataset.dims[i] = dims.at(i).integer(1, 2147483647);
  dataset.spacing = object.at("spacing").vec3(detail::kPositiveLength);
  const Object bounds = object.at("bounds").object();
  bounds.checkKeys({"min", "max"});
  dataset.boundsMin = bounds.at("min").vec3(detail::kCoordinateRange);
  dataset.boundsMax = bounds.at("max").vec3(detail::kCoordinateRange);
  const detail::Array fields = object.at("fields").array(0, kMaxFieldsPerDataset, "fields");
  for (std::size_t i = 0; i < fields.size(); ++i) dataset.fields.push_back(readField(fields.at(i)));
  dataset.steps = object.at("steps").integer(1, kMaxSteps);
  const detail::Array times = object.at("time_values").array(0, kMaxSteps, "values");
  dataset.timeValues.reserve(times.size());
  for (std::size_t i = 0; i < times.size(); ++i) dataset.timeValues.push_back(times.at(i).number(kFinite));
  const detail::Array meshes = object.at("meshes").array(0, kMaxMeshesPerDataset, "meshes");
  for (std::size_t i = 0; i < meshes.size(); ++i) dataset.meshes.push_back(readMesh(meshes.at(i)));
  if (const auto levels = object.find("levels")) {
    const detail::Array list = levels->array(1, kMaxLevelsPerDataset, "levels");
    for (std::size_t i = 0; i < list.size(); ++i) dataset.levels.push_back(readLevel(list.at(i)));
  }
  return dataset;
}

DatasetList readDatasets(const Object& object) {
  object.checkKeys({"list"}, kEnvelope);
  const detail::Array list = object.at("list").array(0, kMaxDatasets, "datasets");
  DatasetList datasets;
  for (std::size_t i = 0; i < list.size(); ++i) datasets.list.push_back(readDataset(list.at(i)));
  return datasets;
}

void write(const DatasetList& datasets, Json& out) {
  Json list = Json::array();
  for (const auto& d : datasets.list) {
    Json entry = Json::object();
    entry["name"] = d.name;
    entry["description"] = d.description;
    entry["dims"] = Json::array({d.dims[0], d.dims[1], d.dims[2]});
    entry["spacing"] = writeVec3(d.spacing, "datasets.spacing");
    Json bounds = Json::object();
    bounds["min"] = writeVec3(d.boundsMin, "datasets.bounds.min");
    bounds["max"] = writeVec3(d.boundsMax, "datasets.bounds.max");
    entry["bounds"] = std::move(bounds);
    Json fields = Json::array();
    for (const auto& f : d.fields) {
      Json field = Json::object();
      field["name"] = f.name;
      field["type"] = wireName(f.type);
      field["range"] = writeNullable(f.range, [](const auto& r) { return writeRange(r, "datasets.fields.range"); });
      field["units"] = f.units;
      fields.push_back(std::move(field));
    }
    entry["fields"] = std::move(fields);
    entry["steps"] = d.steps;
    Json times = Json::array();
    for (const double t : d.timeValues) times.push_back(detail::finiteNumber(t, "datasets.time_values"));
    entry["time_values"] = std::move(times);
    Json meshes = Json::array();
    for (const auto& m : d.meshes) {
      Json mesh = Json::object();
      mesh["name"] = m.name;
      mesh["colour"] = writeVec3(m.colour, "datasets.meshes.colour");
      mesh["opacity"] = detail::finiteNumber(m.opacity, "datasets.meshes.opacity");
      meshes.push_back(std::move(mesh));
    }
    entry["meshes"] = std::move(meshes);
    if (!d.levels.empty()) {
      Json levels = Json::array();
      for (const auto& l : d.levels) {
        Json level = Json::object();
        level["dims"] = Json::array({l.dims[0], l.dims[1], l.dims[2]});
        level["spacing"] = writeVec3(l.spacing, "datasets.levels.spacing");
        levels.push_back(std::move(level));
      }
      entry["levels"] = std::move(levels);
    }
    list.push_back(std::move(entry));
  }
  out["list"] = std::move(list);
}

// ----- opened

Opened readOpened(const Object& object) {
  object.checkKeys({"dataset", "camera", "time", "transfer_functions", "render", "max_image_pixels"}, kEnvelope);
  Opened opened;
  opened.dataset = object.at("dataset").string(1, kNameLength);
  opened.camera = detail::readCamera(object.at("camera").object(), {}, true);
  opened.time = detail::readPlayback(object.at("time").object());
  const detail::Array tfs = object.at("transfer_functions").array(0, kMaxFieldsPerDataset, "transfer functions");
  for (std::size_t i = 0; i < tfs.size(); ++i)
    opened.transferFunctions.push_back(detail::readTransferFunction(tfs.at(i).object(), {}, Limits{}));
  opened.render = detail::readRenderSettings(object.at("render").object());
  opened.maxImagePixels = readCount(object.at("max_image_pixels"));
  return opened;
}

void write(const Opened& opened, Json& out) {
  out["dataset"] = opened.dataset;
  Json camera = Json::object();
  detail::writeCamera(opened.camera, camera);
  out["camera"] = std::move(camera);
  Json time = Json::object();
  detail::writeTime(detail::asUpdate(opened.time), time);
  out["time"] = std::move(time);
  Json tfs = Json::array();
  for (const auto& tf : opened.transferFunctions) {
    Json entry = Json::object();
    detail::writeTransferFunction(tf, entry);
    tfs.push_back(std::move(entry));
  }
  out["transfer_functions"] = std::move(tfs);
  Json render = Json::object();
  detail::writeRender(detail::asUpdate(opened.render), render);
  out["render"] = std::move(render);
  out["max_image_pixels"] = opened.maxImagePixels;
}

// ----- stats

RendererSwitch readSwitch(const Value& value) {
  const Object object = value.object();
  object.checkKeys({"from", "to", "reason", "seconds", "at_frame"});
  RendererSwitch change;
  change.from = object.at("from").enumeration(detail::kRenderMethods);
  change.to = object.at("to").enumeration(detail::kRenderMethods);
  change.reason = object.at("reason").enumeration(detail::kSwitchReasons);
  change.seconds = object.at("seconds").number(detail::kNonNegative);
  change.atFrame = readCount(object.at("at_frame"));
  return change;
}

MethodChoice readChoice(const Value& value) {
  const Object object = value.object();
  object.checkKeys({"method", "reason", "predicted_seconds"});
  MethodChoice choice;
  choice.method = object.at("method").enumeration(detail::kRenderMethods);
  choice.reason = object.at("reason").enumeration(detail::kSwitchReasons);
  const Object predicted = object.at("predicted_seconds").object();
  predicted.checkKeys({"opbr", "ipbr"});
  const auto seconds = [](const Value& v) { return v.number(detail::kNonNegative); };
  choice.opbrSeconds = readNullable<double>(predicted.at("opbr"), seconds);
  choice.ipbrSeconds = readNullable<double>(predicted.at("ipbr"), seconds);
  return choice;
}

Stats readStats(const Object& object) {
  object.checkKeys({"renderer", "backend", "mode", "pending_switch", "budget_bytes", "used_bytes", "s_d_bytes", "s_gpu_bytes",
                    "particle_bytes", "brick_bytes", "device_free_bytes", "fps", "latency_ms", "ensembles", "step",
                    "still", "frames_sent", "frames_dropped", "last_switch", "switches", "cache_hits", "cache_misses",
                    "particle_cache_hits", "particle_cache_misses", "steps_skipped", "fallback", "choice", "lod"},
                   kEnvelope);
  const auto method = [](const Value& v) { return v.enumeration(detail::kRenderMethods); };
  Stats stats;
  stats.renderer = readNullable<RenderMethod>(object.at("renderer"), method);
  stats.backend = readNullable<RenderBackend>(object.at("backend"),
                                              [](const Value& v) { return v.enumeration(detail::kRenderBackends); });
  stats.mode = object.at("mode").enumeration(detail::kRenderModes);
  stats.pendingSwitch = readNullable<RenderMethod>(object.at("pending_switch"), method);
  stats.budgetBytes = readCount(object.at("budget_bytes"));
  stats.usedBytes = readCount(object.at("used_bytes"));
  stats.frustumDataBytes = readNullable<std::int64_t>(object.at("s_d_bytes"), readCount);
  stats.availableGpuBytes = readCount(object.at("s_gpu_bytes"));
  stats.particleBytes = readCount(object.at("particle_bytes"));
  stats.brickBytes = readCount(object.at("brick_bytes"));
  stats.deviceFreeBytes = readNullable<std::int64_t>(object.at("device_free_bytes"), readCount);
  stats.fps = object.at("fps").number(detail::kNonNegative);
  stats.latencyMs = readNullable<double>(object.at("latency_ms"), [](const Value& v) { return v.number(detail::kNonNegative); });
  stats.ensembles = object.at("ensembles").integer(0, kMaxEnsembles);
  stats.step = object.at("step").integer(0, kMaxSteps - 1);
  stats.still = object.at("still").boolean();
  stats.framesSent = readCount(object.at("frames_sent"));
  stats.framesDropped = readCount(object.at("frames_dropped"));
  stats.lastSwitch = readNullable<RendererSwitch>(object.at("last_switch"), readSwitch);
  stats.switches = readCount(object.at("switches"));
  stats.cacheHits = readCount(object.at("cache_hits"));
  stats.cacheMisses = readCount(object.at("cache_misses"));
  stats.particleCacheHits = readCount(object.at("particle_cache_hits"));
  stats.particleCacheMisses = readCount(object.at("particle_cache_misses"));
  stats.stepsSkipped = readCount(object.at("steps_skipped"));
  stats.fallback = readNullable<std::string>(object.at("fallback"), [](const Value& v) { return v.string(0, kMaxTextLength); });
  // A later addition (README 6.4): optional, so that stats from a server before it still parse.
  if (const auto choice = object.find("choice")) stats.choice = readNullable<MethodChoice>(*choice, readChoice);
  if (const auto lod = object.find("lod"))
    stats.lod = readNullable<LevelOfDetail>(*lod, [](const Value& v) {
      const Object o = v.object();
      o.checkKeys({"level", "ipbr_level", "levels"});
      LevelOfDetail l;
      l.levels = static_cast<int>(o.at("levels").integer(1, kMaxLevelsPerDataset));
      l.level = static_cast<int>(o.at("level").integer(0, l.levels - 1));
      l.ipbrLevel = static_cast<int>(o.at("ipbr_level").integer(0, l.levels - 1));
      return l;
    });
  return stats;
}

void write(const Stats& stats, Json& out) {
  const auto method = [](RenderMethod m) { return Json(wireName(m)); };
  const auto count = [](std::int64_t n) { return Json(n); };
  out["renderer"] = writeNullable(stats.renderer, method);
  out["backend"] = writeNullable(stats.backend, [](RenderBackend b) { return Json(wireName(b)); });
  out["mode"] = wireName(stats.mode);
  out["pending_switch"] = writeNullable(stats.pendingSwitch, method);
  out["budget_bytes"] = stats.budgetBytes;
  out["used_bytes"] = stats.usedBytes;
  out["s_d_bytes"] = writeNullable(stats.frustumDataBytes, count);
  out["s_gpu_bytes"] = stats.availableGpuBytes;
  out["particle_bytes"] = stats.particleBytes;
  out["brick_bytes"] = stats.brickBytes;
  out["device_free_bytes"] = writeNullable(stats.deviceFreeBytes, count);
  out["fps"] = detail::finiteNumber(stats.fps, "stats.fps");
  out["latency_ms"] = writeNullable(stats.latencyMs, [](double ms) { return detail::finiteNumber(ms, "stats.latency_ms"); });
  out["ensembles"] = stats.ensembles;
  out["step"] = stats.step;
  out["still"] = stats.still;
  out["frames_sent"] = stats.framesSent;
  out["frames_dropped"] = stats.framesDropped;
  out["last_switch"] = writeNullable(stats.lastSwitch, [](const RendererSwitch& s) {
    Json change = Json::object();
    change["from"] = wireName(s.from);
    change["to"] = wireName(s.to);
    change["reason"] = wireName(s.reason);
    change["seconds"] = detail::finiteNumber(s.seconds, "stats.last_switch.seconds");
    change["at_frame"] = s.atFrame;
    return change;
  });
  out["switches"] = stats.switches;
  out["cache_hits"] = stats.cacheHits;
  out["cache_misses"] = stats.cacheMisses;
  out["particle_cache_hits"] = stats.particleCacheHits;
  out["particle_cache_misses"] = stats.particleCacheMisses;
  out["steps_skipped"] = stats.stepsSkipped;
  out["fallback"] = writeNullable(stats.fallback, [](const std::string& text) { return Json(text); });
  out["choice"] = writeNullable(stats.choice, [](const MethodChoice& c) {
    Json choice = Json::object();
    choice["method"] = wireName(c.method);
    choice["reason"] = wireName(c.reason);
    const auto seconds = [](double s) { return detail::finiteNumber(s, "stats.choice.predicted_seconds"); };
    Json predicted = Json::object();
    predicted["opbr"] = writeNullable(c.opbrSeconds, seconds);
    predicted["ipbr"] = writeNullable(c.ipbrSeconds, seconds);
    choice["predicted_seconds"] = std::move(predicted);
    return choice;
  });
  out["lod"] = writeNullable(stats.lod, [](const LevelOfDetail& l) {
    Json lod = Json::object();
    lod["level"] = l.level;
    lod["ipbr_level"] = l.ipbrLevel;
    lod["levels"] = l.levels;
    return lod;
  });
}

// ----- histogram, error, pong, script_done

Histogram readHistogram(const Object& object) {
  object.checkKeys({"field", "step", "bins", "range"}, kEnvelope);
  Histogram histogram;
  histogram.field = object.at("field").string(1, kNameLength);
  histogram.step = object.at("step").integer(0, kMaxSteps - 1);
  const detail::Array bins = object.at("bins").array(1, kMaxHistogramBins, "bins");
  histogram.bins.reserve(bins.size());
  for (std::size_t i = 0; i < bins.size(); ++i) histogram.bins.push_back(readCount(bins.at(i)));
  histogram.range = readRange(object.at("range"));
  return histogram;
}

void write(const Histogram& histogram, Json& out) {
  out["field"] = histogram.field;
  out["step"] = histogram.step;
  out["bins"] = histogram.bins;
  out["range"] = writeRange(histogram.range, "histogram.range");
}

ErrorReply readError(const Object& object) {
  object.checkKeys({"code", "message", "fatal"}, kEnvelope);
  ErrorReply error;
  const Value code = object.at("code");
  const auto parsed = code.json().is_string() ? errorCodeFromName(code.json().get_ref<const std::string&>()) : std::nullopt;
  if (!parsed) {
    std::string names;
    for (const auto c : allErrorCodes()) names += (names.empty() ? "" : ", ") + std::string(wireName(c));
    code.fail(ErrorCode::BadValue, "not one of " + names);
  }
  error.code = *parsed;
  error.message = object.at("message").string(0, kMaxTextLength);
  error.fatal = object.at("fatal").boolean();
  return error;
}

void write(const ErrorReply& error, Json& out) {
  out["code"] = wireName(error.code);
  out["message"] = error.message;
  out["fatal"] = error.fatal;
}

void write(const Pong&, Json&) {}

ScriptDone readScriptDone(const Object& object) {
  object.checkKeys({"status", "commands_run", "frames"}, kEnvelope);
  ScriptDone done;
  done.status = object.at("status").enumeration(detail::kScriptStatuses);
  done.commandsRun = readCount(object.at("commands_run"));
  done.frames = readCount(object.at("frames"));
  return done;
}

void write(const ScriptDone& done, Json& out) {
  out["status"] = wireName(done.status);
  out["commands_run"] = done.commandsRun;
  out["frames"] = done.frames;
}

ServerPayload readPayload(std::size_t typeIndex, const Object& object) {
  switch (typeIndex) {
  case 0: return readWelcome(object);
  case 1: return readDatasets(object);
  case 2: return readOpened(object);
  case 3: return readStats(object);
  case 4: return readHistogram(object);
  case 5: return readError(object);
  case 6: object.checkKeys({}, kEnvelope); return Pong{};
  default: return readScriptDone(object);
  }
}

/// The checks every server-side entry point shares: parse, type, request id.
template <class Body>
auto parseServerSide(std::string_view text, std::size_t maxBytes, std::span<const std::string_view> types, Body body) {
  try {
    const Json root = detail::parseStrictJson(text, static_cast<std::int64_t>(maxBytes), Limits{}.maxJsonDepth, types);
    const Object envelope(root, "message");
    const Value typeValue = envelope.at("type");
    if (!typeValue.json().is_string()) typeValue.fail(ErrorCode::BadValue, "not a string");
    const auto& type = typeValue.json().get_ref<const std::string&>();
    const auto typeIndex = static_cast<std::size_t>(std::find(types.begin(), types.end(), type) - types.begin());
    if (typeIndex == types.size())
      typeValue.fail(ErrorCode::UnknownType, detail::quoted(type) + " is not one of " + typeList(types));
    const Object object(root, type);
    const RequestId requestId = detail::readReplyId(object.at("request_id"));
    try {
      return body(typeIndex, object, requestId);
    } catch (const ProtocolError& e) {
      throw ProtocolError(e.code(), e.what(), requestId);
    }
  } catch (const ProtocolError&) {
    throw;
  } catch (const std::exception& e) {
    throw ProtocolError(ErrorCode::Internal, std::string("message: ") + e.what());
  }
}

} // namespace

std::string_view wireName(const ServerPayload& payload) { return kMessageTypes[payload.index()]; }

ServerMessage parseServerMessage(std::string_view text) {
  return parseServerSide(text, kMaxServerMessageBytes, kMessageTypes,
                         [](std::size_t typeIndex, const Object& object, const RequestId& requestId) {
                           return ServerMessage{requestId, readPayload(typeIndex, object)};
                         });
}

std::string serialize(const ServerMessage& message) {
  Json out = Json::object();
  out["type"] = wireName(message.payload);
  out["request_id"] = detail::writeRequestId(message.requestId);
  std::visit([&](const auto& payload) { write(payload, out); }, message.payload);
  return detail::dumpJson(out);
}

FrameHeader parseFrameHeader(std::string_view text) {
  return parseServerSide(text, kMaxFrameHeaderBytes, kFrameTypes, [](std::size_t, const Object& object, const RequestId& requestId) {
    object.checkKeys({"frame", "step", "renderer", "ensembles", "width", "height", "codec", "render_ms", "encode_ms",
                      "still", "image_bytes", "script_command"},
                     kEnvelope);
    FrameHeader header;
    header.requestId = requestId;
    header.frame = object.at("frame").integer(1, kMaxSafeInteger);
    header.step = object.at("step").integer(0, kMaxSteps - 1);
    header.renderer = object.at("renderer").enumeration(detail::kRenderMethods);
    header.ensembles = object.at("ensembles").integer(1, kMaxEnsembles);
    header.width = object.at("width").integer(1, kMaxImageSide);
    header.height = object.at("height").integer(1, kMaxImageSide);
    header.codec = object.at("codec").enumeration(detail::kCodecs);
    header.renderMs = object.at("render_ms").number(detail::kNonNegative);
    header.encodeMs = object.at("encode_ms").number(detail::kNonNegative);
    header.still = object.at("still").boolean();
    header.imageBytes = object.at("image_bytes").integer(1, kMaxSafeInteger);
    header.scriptCommand = readNullable<std::int64_t>(object.at("script_command"),
                                                      [](const Value& v) { return v.integer(0, 9999); });
    return header;
  });
}

std::string serialize(const FrameHeader& header) {
  Json out = Json::object();
  out["type"] = "frame";
  out["frame"] = header.frame;
  out["request_id"] = detail::writeRequestId(header.requestId);
  out["step"] = header.step;
  out["renderer"] = wireName(header.renderer);
  out["ensembles"] = header.ensembles;
  out["width"] = header.width;
  out["height"] = header.height;
  out["codec"] = wireName(header.codec);
  out["render_ms"] = detail::finiteNumber(header.renderMs, "frame.render_ms");
  out["encode_ms"] = detail::finiteNumber(header.encodeMs, "frame.encode_ms");
  out["still"] = header.still;
  out["image_bytes"] = header.imageBytes;
  out["script_command"] = writeNullable(header.scriptCommand, [](std::int64_t i) { return Json(i); });
  return detail::dumpJson(out);
}

ServerMessage errorMessage(const ProtocolError& error) {
  // Cut to the bound the client's parser holds it to (three code points for the "...").
  return {error.requestId(), ErrorReply{error.code(), detail::truncated(error.what(), kMaxTextLength - 3),
                                         isFatal(error.code())}};
}

} // namespace apbr::protocol
