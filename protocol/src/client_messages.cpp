// Client-to-server messages (README section 5) and script commands (section 9).
#include "apbr/protocol/json_codec.hpp"

#include "wire_types.hpp"

#include <algorithm>
#include <cmath>

namespace apbr::protocol {

using detail::Json;
using detail::Object;
using detail::Value;

namespace {

// In the order of the ClientPayload and ScriptCommand alternatives (static_asserts below).
constexpr std::array<std::string_view, 12> kMessageTypes{"hello",  "open",   "camera", "time",
                                                         "transfer_function", "render", "resize", "ack",
                                                         "script", "stats_request", "histogram_request", "ping"};
constexpr std::array<std::string_view, 8> kCommandTypes{"open",   "camera", "time", "transfer_function",
                                                        "render", "resize", "wait", "wait_until_still"};
static_assert(std::variant_size_v<ClientPayload> == kMessageTypes.size());
static_assert(std::variant_size_v<ScriptCommand> == kCommandTypes.size());

constexpr std::array<std::string_view, 2> kMessageEnvelope{"type", "id"};
constexpr std::array<std::string_view, 1> kCommandEnvelope{"type"};
using Envelope = std::span<const std::string_view>;

std::string typeList(std::span<const std::string_view> types) {
  std::string names;
  for (const auto type : types) names += (names.empty() ? "" : ", ") + std::string(type);
  return names;
}

std::size_t indexOf(std::span<const std::string_view> types, std::string_view type) {
  return static_cast<std::size_t>(std::find(types.begin(), types.end(), type) - types.begin());
}

constexpr detail::NumberRange kDevicePixelRatioRange{0.0, kMaxDevicePixelRatio, true, false};
constexpr detail::NumberRange kWaitRange{0.0, kMaxWaitSeconds};
constexpr detail::NumberRange kTimeoutRange{0.0, kMaxWaitSeconds, true, false};

// ----- readers

Hello readHello(const Object& object, const Limits& limits) {
  // The version before anything else: a later version's hello may hold fields this one does
  // not know, and the client must learn that the version is the problem.
  const Value protocol = object.at("protocol");
  if (protocol.json().is_number()) {
    const double version = protocol.json().get<double>();
    if (std::trunc(version) == version && version != kProtocolVersion)
      throw ProtocolError(ErrorCode::VersionMismatch, "hello.protocol: this server speaks protocol " +
                                                          std::to_string(kProtocolVersion) + ", not " +
                                                          detail::dumpJson(protocol.json()));
  }
  object.checkKeys({"protocol", "viewport", "device_pixel_ratio", "client"}, kMessageEnvelope);
  Hello hello;
  hello.protocol = protocol.integer(kProtocolVersion, kProtocolVersion);
  hello.viewport = detail::readViewport(object.at("viewport"));
  if (const auto ratio = object.find("device_pixel_ratio")) hello.devicePixelRatio = ratio->number(kDevicePixelRatioRange);
  if (const auto client = object.find("client")) hello.client = client->string(0, limits.maxStringLength);
  return hello;
}

Open readOpen(const Object& object, Envelope envelope, const Limits& limits) {
  object.checkKeys({"dataset"}, envelope);
  return {object.at("dataset").string(1, limits.maxStringLength)};
}

Resize readResize(const Object& object, Envelope envelope) {
  object.checkKeys({"viewport", "device_pixel_ratio"}, envelope);
  Resize resize;
  resize.viewport = detail::readViewport(object.at("viewport"));
  if (const auto ratio = object.find("device_pixel_ratio")) resize.devicePixelRatio = ratio->number(kDevicePixelRatioRange);
  return resize;
}

Wait readWait(const Object& object) {
  object.checkKeys({"seconds"}, kCommandEnvelope);
  return {object.at("seconds").number(kWaitRange)};
}

WaitUntilStill readWaitUntilStill(const Object& object) {
  object.checkKeys({"timeout_seconds"}, kCommandEnvelope);
  WaitUntilStill wait;
  if (const auto timeout = object.find("timeout_seconds")) wait.timeoutSeconds = timeout->number(kTimeoutRange);
  return wait;
}

ScriptCommand readCommand(const Value& value, const Limits& limits) {
  const Object object = value.object();
  if (object.has("id"))
    throw ProtocolError(ErrorCode::UnknownField,
                        object.path() + ".id: unknown field (script commands carry no id: their frames answer the script's)");
  const Value typeValue = object.at("type");
  if (!typeValue.json().is_string()) typeValue.fail(ErrorCode::BadValue, "not a string");
  const auto& type = typeValue.json().get_ref<const std::string&>();
  switch (indexOf(kCommandTypes, type)) {
  case 0: return readOpen(object, kCommandEnvelope, limits);
  case 1: return detail::readCamera(object, kCommandEnvelope, false);
  case 2: return detail::readTime(object, kCommandEnvelope, false);
  case 3: return detail::readTransferFunction(object, kCommandEnvelope, limits);
  case 4: return detail::readRender(object, kCommandEnvelope, false);
  case 5: return readResize(object, kCommandEnvelope);
  case 6: return readWait(object);
  case 7: return readWaitUntilStill(object);
  default:
    typeValue.fail(ErrorCode::UnknownType,
                   detail::quoted(type) + " is not a script command (known: " + typeList(kCommandTypes) + ")");
  }
}

Script readScript(const Object& object, const Limits& limits) {
  object.checkKeys({"commands"}, kMessageEnvelope);
  const detail::Array commands = object.at("commands").array(1, limits.maxScriptCommands, "commands");
  Script script;
  script.commands.reserve(commands.size());
  for (std::size_t i = 0; i < commands.size(); ++i) script.commands.push_back(readCommand(commands.at(i), limits));
  return script;
}

HistogramRequest readHistogramRequest(const Object& object, const Limits& limits) {
  object.checkKeys({"field", "step", "bins"}, kMessageEnvelope);
  HistogramRequest request;
  request.field = object.at("field").string(1, limits.maxStringLength);
  if (const auto step = object.find("step")) request.step = step->integer(0, kMaxSteps - 1);
  if (const auto bins = object.find("bins")) request.bins = bins->integer(1, kMaxHistogramBins);
  return request;
}

ClientPayload readPayload(std::size_t typeIndex, const Object& object, const Limits& limits) {
  switch (typeIndex) {
  case 0: return readHello(object, limits);
  case 1: return readOpen(object, kMessageEnvelope, limits);
  case 2: return detail::readCamera(object, kMessageEnvelope, false);
  case 3: return detail::readTime(object, kMessageEnvelope, false);
  case 4: return detail::readTransferFunction(object, kMessageEnvelope, limits);
  case 5: return detail::readRender(object, kMessageEnvelope, false);
  case 6: return readResize(object, kMessageEnvelope);
  case 7: object.checkKeys({"frame"}, kMessageEnvelope); return Ack{object.at("frame").integer(1, kMaxSafeInteger)};
  case 8: return readScript(object, limits);
  case 9: object.checkKeys({}, kMessageEnvelope); return StatsRequest{};
  case 10: return readHistogramRequest(object, limits);
  default: object.checkKeys({}, kMessageEnvelope); return Ping{};
  }
}

// ----- writers

void write(const Hello& hello, Json& out) {
  out["protocol"] = hello.protocol;
  out["viewport"] = detail::writeViewport(hello.viewport);
  out["device_pixel_ratio"] = detail::finiteNumber(hello.devicePixelRatio, "hello.device_pixel_ratio");
  out["client"] = hello.client;
}
void write(const Open& open, Json& out) { out["dataset"] = open.dataset; }
void write(const Camera& camera, Json& out) { detail::writeCamera(camera, out); }
void write(const Time& time, Json& out) { detail::writeTime(time, out); }
void write(const TransferFunction& tf, Json& out) { detail::writeTransferFunction(tf, out); }
void write(const Render& render, Json& out) { detail::writeRender(render, out); }
void write(const Resize& resize, Json& out) {
  out["viewport"] = detail::writeViewport(resize.viewport);
  out["device_pixel_ratio"] = detail::finiteNumber(resize.devicePixelRatio, "resize.device_pixel_ratio");
}
void write(const Ack& ack, Json& out) { out["frame"] = ack.frame; }
void write(const Wait& wait, Json& out) { out["seconds"] = detail::finiteNumber(wait.seconds, "wait.seconds"); }
void write(const WaitUntilStill& wait, Json& out) {
  out["timeout_seconds"] = detail::finiteNumber(wait.timeoutSeconds, "wait_until_still.timeout_seconds");
}
void write(const Script& script, Json& out) {
  Json commands = Json::array();
  for (const auto& command : script.commands) {
    Json entry = Json::object();
    entry["type"] = wireName(command);
    std::visit([&](const auto& c) { write(c, entry); }, command);
    commands.push_back(std::move(entry));
  }
  out["commands"] = std::move(commands);
}
void write(const StatsRequest&, Json&) {}
void write(const HistogramRequest& request, Json& out) {
  out["field"] = request.field;
  if (request.step) out["step"] = *request.step;
  out["bins"] = request.bins;
}
void write(const Ping&, Json&) {}

} // namespace

std::string_view wireName(const ClientPayload& payload) { return kMessageTypes[payload.index()]; }
std::string_view wireName(const ScriptCommand& command) { return kCommandTypes[command.index()]; }

ClientMessage parseClientMessage(std::string_view text, const Limits& limits) {
  try {
    const Json root = detail::parseStrictJson(text, limits.maxMessageBytes, limits.maxJsonDepth, kMessageTypes);
    const Object envelope(root, "message");
    ClientMessage message;
    // The id before the type, so that every later error can answer it.
    if (const auto id = envelope.find("id")) message.id = detail::readRequestId(*id, limits.maxStringLength);
    try {
      const Value typeValue = envelope.at("type");
      if (!typeValue.json().is_string()) typeValue.fail(ErrorCode::BadValue, "not a string");
      const auto& type = typeValue.json().get_ref<const std::string&>();
      const std::size_t typeIndex = indexOf(kMessageTypes, type);
      if (typeIndex == kMessageTypes.size())
        typeValue.fail(ErrorCode::UnknownType,
                       detail::quoted(type) + " is not a client message type (known: " + typeList(kMessageTypes) + ")");
      message.payload = readPayload(typeIndex, Object(root, type), limits);
    } catch (const ProtocolError& e) {
      throw ProtocolError(e.code(), e.what(), message.id);
    }
    return message;
  } catch (const ProtocolError&) {
    throw;
  } catch (const std::exception& e) {
    // Not expected (the readers check types before reading); kept so that the only exception
    // a client can cause is a ProtocolError.
    throw ProtocolError(ErrorCode::Internal, std::string("message: ") + e.what());
  }
}

std::string serialize(const ClientMessage& message) {
  Json out = Json::object();
  out["type"] = wireName(message.payload);
  if (message.id) out["id"] = detail::writeRequestId(message.id);
  std::visit([&](const auto& payload) { write(payload, out); }, message.payload);
  return detail::dumpJson(out);
}

} // namespace apbr::protocol
