#include "apbr/renderer/camera_path.hpp"

#include "apbr/renderer/errors.hpp"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>

namespace apbr::renderer {

void CameraPath::validate() const {
  if (keyframes.empty()) throw RequestError("camera path has no keyframes");
  if (frames < 1 || frames > 100000) throw RequestError("camera path frames must be 1..100000");
  for (std::size_t i = 0; i < keyframes.size(); ++i) {
    if (!std::isfinite(keyframes[i].time)) throw RequestError("keyframe " + std::to_string(i) + ": time is not finite");
    if (i > 0 && !(keyframes[i].time > keyframes[i - 1].time))
      throw RequestError("keyframe " + std::to_string(i) + ": times must increase");
    if (keyframes[i].step < 0) throw RequestError("keyframe " + std::to_string(i) + ": step must be >= 0");
    try {
      keyframes[i].camera.validate();
    } catch (const RequestError& e) {
      throw RequestError("keyframe " + std::to_string(i) + ": " + e.what());
    }
  }
}

namespace {

// Catmull-Rom on non-uniform key times (the tangent at key i from its neighbours' slope).
glm::dvec3 catmullRom(const glm::dvec3& p0, const glm::dvec3& p1, const glm::dvec3& p2, const glm::dvec3& p3, double t0,
                      double t1, double t2, double t3, double t) {
  const glm::dvec3 m1 = (p2 - p0) / std::max(t2 - t0, 1e-12) * (t2 - t1);
  const glm::dvec3 m2 = (p3 - p1) / std::max(t3 - t1, 1e-12) * (t2 - t1);
  const double s = (t - t1) / (t2 - t1), s2 = s * s, s3 = s2 * s;
  return (2 * s3 - 3 * s2 + 1) * p1 + (s3 - 2 * s2 + s) * m1 + (-2 * s3 + 3 * s2) * p2 + (s3 - s2) * m2;
}

} // namespace

CameraPathFrame CameraPath::frame(std::int64_t index) const {
  APBR_CHECK(!keyframes.empty() && index >= 0 && index < frames, "camera path frame out of range");
  const auto& keys = keyframes;
  if (keys.size() == 1) return {keys[0].camera, keys[0].step};
  const double t = frames == 1 ? keys.front().time
                               : keys.front().time + (keys.back().time - keys.front().time) * double(index) / double(frames - 1);
  std::size_t i = 0;
  while (i + 2 < keys.size() && t > keys[i + 1].time) ++i;
  const CameraKeyframe& a = keys[i];
  const CameraKeyframe& b = keys[i + 1];
  const double w = std::clamp((t - a.time) / (b.time - a.time), 0.0, 1.0);
  Camera c = a.camera;
  auto lerp = [w](double x, double y) { return x + (y - x) * w; };
  if (interpolation == PathInterpolation::Smooth) {
    const CameraKeyframe& k0 = keys[i > 0 ? i - 1 : i];
    const CameraKeyframe& k3 = keys[std::min(i + 2, keys.size() - 1)];
    // At the ends, mirror the neighbour's time so the spline stays defined.
    const double t0 = i > 0 ? k0.time : a.time - (b.time - a.time);
    const double t3 = i + 2 < keys.size() ? k3.time : b.time + (b.time - a.time);
    c.eye = catmullRom(k0.camera.eye, a.camera.eye, b.camera.eye, k3.camera.eye, t0, a.time, b.time, t3, t);
    c.target = catmullRom(k0.camera.target, a.camera.target, b.camera.target, k3.camera.target, t0, a.time, b.time, t3, t);
  } else {
    c.eye = glm::mix(a.camera.eye, b.camera.eye, w);
    c.target = glm::mix(a.camera.target, b.camera.target, w);
  }
  // Up: interpolate, then make it perpendicular to the view direction (keeps validate() happy
  // unless the keys themselves are degenerate).
  const glm::dvec3 forward = glm::normalize(c.target - c.eye);
  glm::dvec3 up = glm::mix(a.camera.up, b.camera.up, w);
  up -= glm::dot(up, forward) * forward;
  c.up = glm::length(up) > 1e-9 ? glm::normalize(up) : a.camera.up;
  c.fovYDegrees = lerp(a.camera.fovYDegrees, b.camera.fovYDegrees);
  c.orthoHeight = lerp(a.camera.orthoHeight, b.camera.orthoHeight);
  c.nearPlane = lerp(a.camera.nearPlane, b.camera.nearPlane);
  c.farPlane = lerp(a.camera.farPlane, b.camera.farPlane);
  const auto step = static_cast<std::int64_t>(std::llround(lerp(double(a.step), double(b.step))));
  return {c, step};
}

CameraPath cameraPathFromJson(const nlohmann::json& j) {
  if (!j.is_object()) throw RequestError("camera path must be a JSON object");
  for (const auto& [key, value] : j.items())
    if (key != "frames" && key != "interpolation" && key != "keyframes")
      throw RequestError("camera path: unknown key '" + key + "' (known: frames, interpolation, keyframes)");
  CameraPath path;
  if (j.contains("frames")) {
    if (!j["frames"].is_number_integer()) throw RequestError("camera path: frames must be an integer");
    path.frames = j["frames"].get<std::int64_t>();
  }
  if (j.contains("interpolation")) {
    const auto s = j["interpolation"].is_string() ? j["interpolation"].get<std::string>() : "";
    if (s == "smooth") path.interpolation = PathInterpolation::Smooth;
    else if (s == "linear") path.interpolation = PathInterpolation::Linear;
    else throw RequestError("camera path: interpolation must be \"smooth\" or \"linear\"");
  }
  if (!j.contains("keyframes") || !j["keyframes"].is_array()) throw RequestError("camera path: keyframes must be an array");
  for (std::size_t i = 0; i < j["keyframes"].size(); ++i) {
    const auto& k = j["keyframes"][i];
    const std::string where = "keyframe " + std::to_string(i);
    if (!k.is_object()) throw RequestError(where + " must be an object");
    for (const auto& [key, value] : k.items())
      if (key != "time" && key != "step" && key != "camera")
        throw RequestError(where + ": unknown key '" + key + "' (known: time, step, camera)");
    CameraKeyframe key;
    if (!k.contains("time") || !k["time"].is_number()) throw RequestError(where + ": time must be a number");
    key.time = k["time"].get<double>();
    if (k.contains("step")) {
      if (!k["step"].is_number_integer()) throw RequestError(where + ": step must be an integer");
      key.step = k["step"].get<std::int64_t>();
    }
    if (!k.contains("camera")) throw RequestError(where + ": camera is missing");
    try {
      key.camera = cameraFromJson(k["camera"]);
    } catch (const RequestError& e) {
      throw RequestError(where + ": " + e.what());
    }
    path.keyframes.push_back(key);
  }
  path.validate();
  return path;
}

} // namespace apbr::renderer
