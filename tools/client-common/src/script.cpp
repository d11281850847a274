#include "apbr/client/script.hpp"

#include "apbr/protocol/json_codec.hpp"
#include "apbr/renderer/errors.hpp"

#include <glm/gtc/quaternion.hpp>
#include <nlohmann/json.hpp>

#include <cmath>
#include <fstream>
#include <set>
#include <sstream>

namespace apbr::client {

namespace {

using nlohmann::json;

// The largest script file read: 10000 commands of a few hundred bytes each.
constexpr std::size_t kMaxScriptBytes = std::size_t{16} << 20;

[[noreturn]] void fail(const std::string& path, const std::string& message) {
  throw ScriptError(path + ": " + message);
}

std::string describe(const json& value) {
  const auto text = value.dump();
  return text.size() > 40 ? text.substr(0, 37) + "..." : text;
}

/// nlohmann keeps the last of two equal keys; the protocol calls that bad_json (README 2), and
/// so does a script, so that a file means one thing to every reader.
json parseStrict(std::string_view text, const std::string& name) {
  if (text.size() > kMaxScriptBytes)
    fail(name, std::to_string(text.size()) + " bytes is over the limit of " + std::to_string(kMaxScriptBytes));
  std::vector<std::set<std::string>> keys; // one set per open object, at most the nesting depth
  std::string duplicate;
  auto callback = [&](int /*depth*/, json::parse_event_t event, json& parsed) {
    switch (event) {
    case json::parse_event_t::object_start: keys.emplace_back(); break;
    case json::parse_event_t::object_end: keys.pop_back(); break;
    case json::parse_event_t::key: {
      const auto key = parsed.get<std::string>();
      if (!keys.empty() && !keys.back().insert(key).second && duplicate.empty()) duplicate = key;
      break;
    }
    default: break;
    }
    return true;
  };
  json j;
  try {
    j = json::parse(text.begin(), text.end(), callback);
  } catch (const json::exception& e) {
    fail(name, std::string("not valid JSON: ") + e.what());
  }
  if (!duplicate.empty()) fail(name, "the key '" + duplicate + "' is given twice");
  if (!j.is_object()) fail(name, "a script is a JSON object {\"commands\": [...]}");
  return j;
}

void allowOnly(const json& object, const std::string& path, std::initializer_list<std::string_view> allowed) {
  for (const auto& [key, value] : object.items()) {
    bool known = false;
    for (const auto& a : allowed) known = known || key == a;
    if (!known) {
      std::string list;
      for (const auto& a : allowed) list += (list.empty() ? "" : ", ") + std::string(a);
      throw ScriptError(path + "." + key + ": unknown key (expected one of: " + list + ")");
    }
  }
}

double number(const json& object, const std::string& key, const std::string& path, double lo, double hi,
              double fallback, bool open = false) {
  const auto it = object.find(key);
  if (it == object.end()) return fallback;
  if (!it->is_number()) throw ScriptError(path + "." + key + ": " + describe(*it) + " is not a number");
  const double v = it->get<double>();
  const bool inside = open ? (v > lo && v <= hi) : (v >= lo && v <= hi);
  if (!std::isfinite(v) || !inside) {
    std::ostringstream range;
    range << (open ? "(" : "[") << lo << ", " << hi << "]";
    throw ScriptError(path + "." + key + ": " + describe(*it) + " is outside " + range.str());
  }
  return v;
}

std::int64_t integer(const json& object, const std::string& key, const std::string& path, std::int64_t lo,
                     std::int64_t hi, std::int64_t fallback) {
  const auto it = object.find(key);
  if (it == object.end()) return fallback;
  if (!it->is_number() || std::floor(it->get<double>()) != it->get<double>())
    throw ScriptError(path + "." + key + ": " + describe(*it) + " is not an integer");
  const double v = it->get<double>();
  if (v < double(lo) || v > double(hi))
    throw ScriptError(path + "." + key + ": " + describe(*it) + " is outside [" + std::to_string(lo) + ", " +
                      std::to_string(hi) + "]");
  return static_cast<std::int64_t>(v);
}

/// A protocol command, through the protocol module's parser: the same checks and messages as the
/// server's, with "script.commands[0]" replaced by this command's path.
protocol::ScriptCommand protocolCommand(const json& command, const std::string& path) {
  const json wrapper = {{"type", "script"}, {"commands", json::array({command})}};
  try {
    auto message = protocol::parseClientMessage(wrapper.dump());
    return std::get<protocol::Script>(message.payload).commands.at(0);
  } catch (const protocol::ProtocolError& e) {
    std::string text = e.what();
    const std::string prefix = "script.commands[0]";
    if (text.starts_with(prefix)) text = path + text.substr(prefix.size());
    throw ScriptError(text + " (" + std::string(protocol::wireName(e.code())) + ")");
  }
}

Command parseCommand(const json& command, const std::string& path) {
  if (!command.is_object()) throw ScriptError(path + ": " + describe(command) + " is not an object");
  const auto type = command.find("type");
  if (type == command.end()) throw ScriptError(path + ".type: missing");
  if (!type->is_string()) throw ScriptError(path + ".type: " + describe(*type) + " is not a string");
  const auto name = type->get<std::string>();
  if (name == "path") {
    json rest = command;
    rest.erase("type");
    PathCommand parsed;
    try {
      parsed.path = renderer::cameraPathFromJson(rest);
    } catch (const std::exception& e) {
      throw ScriptError(path + ": " + e.what());
    }
    // The renderer allows longer offline paths; a session's are bounded like its other commands.
    if (parsed.path.frames > kMaxScriptFrames)
      throw ScriptError(path + ".frames: " + std::to_string(parsed.path.frames) + " is outside [1, " +
                        std::to_string(kMaxScriptFrames) + "]");
    return parsed;
  }
  if (name == "orbit") {
    allowOnly(command, path, {"type", "frames", "degrees", "distance"});
    OrbitCommand orbit;
    orbit.frames = integer(command, "frames", path, 1, kMaxScriptFrames, orbit.frames);
    orbit.degrees = number(command, "degrees", path, -3600.0, 3600.0, orbit.degrees);
    orbit.distance = number(command, "distance", path, 0.0, 1e6, orbit.distance, true);
    return orbit;
  }
  if (name == "zoom") {
    allowOnly(command, path, {"type", "frames", "from", "to"});
    ZoomCommand zoom;
    zoom.frames = integer(command, "frames", path, 1, kMaxScriptFrames, zoom.frames);
    zoom.from = number(command, "from", path, 0.0, 1e6, zoom.from, true);
    zoom.to = number(command, "to", path, 0.0, 1e6, zoom.to, true);
    return zoom;
  }
  if (name == "tf_scale") {
    allowOnly(command, path, {"type", "field_index", "opacity_scale"});
    TransferFunctionScaleCommand scale;
    scale.fieldIndex = integer(command, "field_index", path, 0, protocol::kMaxFieldsPerDataset - 1, 0);
    scale.opacityScale = number(command, "opacity_scale", path, 0.0, 1e6, 1.0);
    return scale;
  }
  return protocolCommand(command, path);
}

} // namespace

std::string_view commandName(const Command& command) {
  return std::visit(
      [](const auto& c) -> std::string_view {
        using T = std::decay_t<decltype(c)>;
        if constexpr (std::is_same_v<T, protocol::ScriptCommand>) return protocol::wireName(c);
        else if constexpr (std::is_same_v<T, PathCommand>) return "path";
        else if constexpr (std::is_same_v<T, OrbitCommand>) return "orbit";
        else if constexpr (std::is_same_v<T, ZoomCommand>) return "zoom";
        else return "tf_scale";
      },
      command);
}

Script parseScript(std::string_view text, const std::string& name) {
  const json j = parseStrict(text, name);
  Script script;
  try {
    allowOnly(j, "script", {"viewport", "frame_timeout_seconds", "still_quiet_seconds", "commands"});
    if (const auto it = j.find("viewport"); it != j.end()) {
      if (!it->is_object()) throw ScriptError("script.viewport: " + describe(*it) + " is not an object");
      allowOnly(*it, "script.viewport", {"width", "height"});
      if (!it->contains("width") || !it->contains("height"))
        throw ScriptError("script.viewport: needs both width and height");
      script.viewport.width = integer(*it, "width", "script.viewport", 1, protocol::kMaxImageSide, 128);
      script.viewport.height = integer(*it, "height", "script.viewport", 1, protocol::kMaxImageSide, 128);
    }
    script.frameTimeoutSeconds =
        number(j, "frame_timeout_seconds", "script", 0.0, protocol::kMaxWaitSeconds, script.frameTimeoutSeconds, true);
    script.stillQuietSeconds =
        number(j, "still_quiet_seconds", "script", 0.0, protocol::kMaxWaitSeconds, script.stillQuietSeconds, true);
    const auto commands = j.find("commands");
    if (commands == j.end()) throw ScriptError("script.commands: missing");
    if (!commands->is_array() || commands->empty() || commands->size() > std::size_t(kMaxScriptCommands))
      throw ScriptError("script.commands: expected an array of 1 to " + std::to_string(kMaxScriptCommands) + " commands");
    for (std::size_t i = 0; i < commands->size(); ++i)
      script.commands.push_back(parseCommand((*commands)[i], "commands[" + std::to_string(i) + "]"));
  } catch (const ScriptError& e) {
    fail(name, e.what());
  }
  return script;
}

Script loadScript(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw ScriptError(path + ": cannot open the file");
  std::string text;
  char buffer[65536];
  while (in.read(buffer, sizeof buffer) || in.gcount() > 0) {
    text.append(buffer, static_cast<std::size_t>(in.gcount()));
    if (text.size() > kMaxScriptBytes)
      fail(path, "over the limit of " + std::to_string(kMaxScriptBytes) + " bytes");
  }
  return parseScript(text, path);
}


std::vector<renderer::Camera> expand(const OrbitCommand& orbit, const renderer::Camera& opened) {
  std::vector<renderer::Camera> cameras;
  const glm::dvec3 axis = glm::normalize(opened.up);
  const glm::dvec3 offset = (opened.eye - opened.target) * orbit.distance;
  for (std::int64_t i = 0; i < orbit.frames; ++i) {
    const double angle = glm::radians(orbit.degrees * double(i + 1) / double(orbit.frames));
    auto camera = opened;
    camera.eye = opened.target + glm::angleAxis(angle, axis) * offset;
    // The near and far planes follow the distance so that the volume stays between them.
    camera.farPlane = opened.farPlane * std::max(1.0, orbit.distance);
    camera.validate();
    cameras.push_back(camera);
  }
  return cameras;
}

std::vector<renderer::Camera> expand(const ZoomCommand& zoom, const renderer::Camera& opened) {
  std::vector<renderer::Camera> cameras;
  const glm::dvec3 offset = opened.eye - opened.target;
  for (std::int64_t i = 0; i < zoom.frames; ++i) {
    const double t = zoom.frames == 1 ? 1.0 : double(i) / double(zoom.frames - 1);
    const double scale = zoom.from * std::pow(zoom.to / zoom.from, t);
    auto camera = opened;
    camera.eye = opened.target + offset * scale;
    camera.farPlane = opened.farPlane * std::max(1.0, scale);
    camera.nearPlane = std::min(opened.nearPlane, 0.5 * glm::length(offset) * scale);
    camera.orthoHeight = opened.orthoHeight * scale;
    camera.validate();
    cameras.push_back(camera);
  }
  return cameras;
}

} // namespace apbr::client
