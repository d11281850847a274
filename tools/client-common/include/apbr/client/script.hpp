#pragma once
// Client scripts (config/scripts/*.json): what apbr-client and apbr-load send a session, command
// by command. The protocol's script commands (protocol/README.md 5.9) are read by the protocol
// module's own parser; the commands only a client knows (camera paths, orbits and zooms relative
// to the opened view, TF edits) are read here, as strictly: an unknown key is an error.
#include "apbr/protocol/messages.hpp"
#include "apbr/renderer/camera_path.hpp"
#include "apbr/bridge/translate.hpp"

#include <cstdint>
#include <stdexcept>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

namespace apbr::client {

/// A script that cannot be read; what() names the file and the key path first
/// ("orbit.json: commands[2].frames: 0 is outside [1, 10000]").
class ScriptError : public std::runtime_error {
public:
  using std::runtime_error::runtime_error;
};

/// Bound of the frames a path, orbit or zoom expands into, and of commands per script: the
/// protocol's max_script_commands, so that a client script is never longer than a server one.
inline constexpr std::int64_t kMaxScriptFrames = 10000;
inline constexpr std::int64_t kMaxScriptCommands = 10000;

/// A keyframed camera path (renderer::CameraPath's JSON form plus "type": "path"): one camera
/// message per frame, and a time message where the interpolated step changes.
struct PathCommand {
  renderer::CameraPath path;
};

/// Cameras on a circle about the opened camera's target, around its up axis: frame i turns the
/// opened eye by degrees * (i + 1) / frames, at `distance` times the opened eye's distance.
struct OrbitCommand {
  std::int64_t frames = 36;
  double degrees = 360.0;
  double distance = 1.0;
};

/// Cameras moving along the opened view direction, from `from` to `to` times the opened eye's
/// distance, in equal ratios (a zoom looks uniform on a log scale).
struct ZoomCommand {
  std::int64_t frames = 16;
  double from = 1.0;
  double to = 0.25;
};

/// Multiplies the opacities of a field's TF as the session opened it (clamped to 1): a TF edit
/// that needs no field names, so one script fits every dataset.
struct TransferFunctionScaleCommand {
  std::int64_t fieldIndex = 0;
  double opacityScale = 1.0;
};

using Command = std::variant<protocol::ScriptCommand, PathCommand, OrbitCommand, ZoomCommand, TransferFunctionScaleCommand>;

struct Script {
  protocol::Viewport viewport{128, 128};
  /// Every view-changing message waits this long for its first frame; longer is an error.
  double frameTimeoutSeconds = 60.0;
  /// wait_until_still also ends once no frame has come for this long (a server that does not
  /// refine sends no still frame: the view is as good as it gets).
  double stillQuietSeconds = 1.0;
  std::vector<Command> commands;
};

/// The wire-style name of a command ("camera", "orbit", ...), for logs and the CSV.
std::string_view commandName(const Command& command);

/// Parses a script. `name` prefixes every error (the file name). Throws ScriptError only.
Script parseScript(std::string_view text, const std::string& name);
/// Reads and parses a file; a missing file is a ScriptError too.
Script loadScript(const std::string& path);

// The renderer's camera as a protocol camera message, and back (validated: RequestError).
using bridge::toProtocol;
using bridge::toRenderer;

/// The cameras an orbit or zoom command visits, relative to `opened` (the session's camera after
/// open). Throws renderer::RequestError when a camera comes out impossible (up parallel to the
/// view after the turn cannot happen: the turn is about up).
std::vector<renderer::Camera> expand(const OrbitCommand& orbit, const renderer::Camera& opened);
std::vector<renderer::Camera> expand(const ZoomCommand& zoom, const renderer::Camera& opened);

} // namespace apbr::client
