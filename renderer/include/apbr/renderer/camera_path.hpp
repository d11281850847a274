#pragma once
// Camera paths: keyframes (camera, time step) at times, interpolated into frames. Used by
// `apbr render --script` and by scripted sessions.
#include "apbr/renderer/camera.hpp"

#include <nlohmann/json_fwd.hpp>

#include <cstdint>
#include <vector>

namespace apbr::renderer {

enum class PathInterpolation : std::uint8_t { Linear, Smooth }; // Smooth: Catmull-Rom through the keys

struct CameraKeyframe {
  double time = 0.0;       // seconds (or any increasing unit)
  Camera camera;
  std::int64_t step = 0;   // dataset time step shown at this key
};

struct CameraPathFrame {
  Camera camera;
  std::int64_t step = 0;
};

struct CameraPath {
  std::vector<CameraKeyframe> keyframes; // at least one, times strictly increasing
  std::int64_t frames = 1;               // frames sampled uniformly in time, both ends included
  PathInterpolation interpolation = PathInterpolation::Smooth;

  /// Throws RequestError naming the problem (no keys, unsorted times, bad cameras, frames < 1).
  void validate() const;
  /// Frame i of `frames`: eye, target and up interpolated (up renormalised and re-orthogonalised
  /// against the view direction), fov, ortho height, near and far linearly; the step is the
  /// linear interpolation of the keys' steps, rounded to the nearest.
  CameraPathFrame frame(std::int64_t index) const;
};

/// JSON form: {"frames": 48, "interpolation": "smooth" | "linear", "keyframes": [{"time": 0,
/// "step": 0, "camera": {camera JSON}}, ...]}. Unknown keys are errors. Validated.
CameraPath cameraPathFromJson(const nlohmann::json& j);

} // namespace apbr::renderer
