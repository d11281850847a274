#include "apbr/renderer/camera.hpp"

#include "apbr/renderer/errors.hpp"

#include <glm/gtc/matrix_transform.hpp>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <string>

namespace apbr::renderer {

namespace {

bool finite3(const glm::dvec3& v) { return std::isfinite(v.x) && std::isfinite(v.y) && std::isfinite(v.z); }

// Sine of the angle below which `up` counts as parallel to the view direction: the right vector
// cross(forward, up) would then be dominated by rounding (1e-6 rad is far below any real use).
constexpr double kParallelSine = 1e-6;

struct Basis {
  glm::dvec3 forward, right, up;
};

Basis basisOf(const Camera& c) {
  const glm::dvec3 f = glm::normalize(c.target - c.eye);
  const glm::dvec3 r = glm::normalize(glm::cross(f, c.up));
  return {f, r, glm::cross(r, f)};
}

} // namespace

void Camera::validate() const {
  if (!finite3(eye) || !finite3(target) || !finite3(up))
    throw RequestError("camera: eye, target and up must be finite");
  if (!std::isfinite(fovYDegrees) || !std::isfinite(orthoHeight) || !std::isfinite(nearPlane) ||
      !std::isfinite(farPlane))
    throw RequestError("camera: fov, ortho height, near and far must be finite");
  const glm::dvec3 view = target - eye;
  if (!(glm::length(view) > 0.0)) throw RequestError("camera: eye and target are the same point");
  if (!(glm::length(up) > 0.0)) throw RequestError("camera: up vector is zero");
  if (glm::length(glm::cross(glm::normalize(view), glm::normalize(up))) < kParallelSine)
    throw RequestError("camera: up vector is parallel to the view direction");
  if (!(fovYDegrees > 0.0 && fovYDegrees < 180.0))
    throw RequestError("camera: fov_y_deg must be in (0, 180), got " + std::to_string(fovYDegrees));
  if (!(orthoHeight > 0.0)) throw RequestError("camera: ortho_height must be positive");
  if (!(nearPlane > 0.0)) throw RequestError("camera: near must be positive");
  if (!(farPlane > nearPlane)) throw RequestError("camera: far must be greater than near");
}

glm::dmat4 Camera::viewMatrix() const { return glm::lookAt(eye, target, up); }

glm::dmat4 Camera::projectionMatrix(double aspect) const {
  APBR_CHECK(aspect > 0.0 && std::isfinite(aspect), "aspect must be positive");
  if (projection == Projection::Perspective)
    return glm::perspective(glm::radians(fovYDegrees), aspect, nearPlane, farPlane);
  const double h = 0.5 * orthoHeight;
  return glm::ortho(-h * aspect, h * aspect, -h, h, nearPlane, farPlane);
}

Ray Camera::pixelRay(double px, double py, int width, int height) const {
  APBR_CHECK(width > 0 && height > 0, "image size must be positive");
  const Basis b = basisOf(*this);
  const double aspect = static_cast<double>(width) / height;
  // Normalised device coordinates of the point, y up (image rows run down).
  const double x = 2.0 * px / width - 1.0;
  const double y = 1.0 - 2.0 * py / height;
  Ray ray;
  if (projection == Projection::Perspective) {
    // Same frustum as glm::perspective: tan(fov/2) is the half height of the image plane at
    // distance 1.
    const double tanY = std::tan(glm::radians(fovYDegrees) * 0.5);
    ray.direction = glm::normalize(b.forward + (x * tanY * aspect) * b.right + (y * tanY) * b.up);
    ray.origin = eye + ray.direction * (nearPlane / glm::dot(ray.direction, b.forward));
  } else {
    const double h = 0.5 * orthoHeight;
    ray.direction = b.forward;
    ray.origin = eye + nearPlane * b.forward + (x * h * aspect) * b.right + (y * h) * b.up;
  }
  return ray;
}

double Camera::farDistance(const Ray& ray) const {
  // The planes are perpendicular to the view direction: a ray at angle theta to it crosses the
  // slab between them over (far - near) / cos(theta).
  const glm::dvec3 forward = glm::normalize(target - eye);
  return (farPlane - nearPlane) / glm::dot(ray.direction, forward);
}

Camera frameBox(const glm::dvec3& lo, const glm::dvec3& hi, double aspect) {
  if (!finite3(lo) || !finite3(hi)) throw RequestError("frameBox: the box must be finite");
  if (!(aspect > 0.0 && std::isfinite(aspect))) throw RequestError("frameBox: aspect must be positive");
  Camera c;
  const glm::dvec3 centre = 0.5 * (lo + hi);
  double radius = 0.5 * glm::length(hi - lo);
  if (!(radius > 0.0)) radius = 0.5; // a point: frame a unit box around it
  const double halfFovY = glm::radians(c.fovYDegrees) * 0.5;
  const double halfFovX = std::atan(std::tan(halfFovY) * aspect);
  // A sphere of radius R fits a cone of half angle h from distance R / sin(h); 5% margin.
  const double distance = 1.05 * radius / std::sin(std::min(halfFovY, halfFovX));
  c.target = centre;
  c.eye = centre + distance * glm::normalize(glm::dvec3(0.6, 0.5, 1.0));
  c.up = glm::dvec3(0.0, 1.0, 0.0);
  c.nearPlane = 0.5 * (distance - radius);
  c.farPlane = 2.0 * (distance + radius);
  c.orthoHeight = 2.1 * radius;
  c.validate();
  return c;
}

namespace {

double numberAt(const nlohmann::json& j, const char* key) {
  const auto& v = j.at(key);
  if (!v.is_number()) throw RequestError(std::string("camera: '") + key + "' must be a number");
  return v.get<double>();
}

glm::dvec3 vec3At(const nlohmann::json& j, const char* key) {
  const auto& v = j.at(key);
  if (!v.is_array() || v.size() != 3 || !v[0].is_number() || !v[1].is_number() || !v[2].is_number())
    throw RequestError(std::string("camera: '") + key + "' must be an array of 3 numbers");
  return {v[0].get<double>(), v[1].get<double>(), v[2].get<double>()};
}

} // namespace

Camera cameraFromJson(const nlohmann::json& j) {
  if (!j.is_object()) throw RequestError("camera: expected a JSON object");
  Camera c;
  for (const auto& [key, value] : j.items()) {
    if (key == "eye") c.eye = vec3At(j, "eye");
    else if (key == "target") c.target = vec3At(j, "target");
    else if (key == "up") c.up = vec3At(j, "up");
    else if (key == "projection") {
      if (value == "perspective") c.projection = Projection::Perspective;
      else if (value == "orthographic") c.projection = Projection::Orthographic;
      else throw RequestError("camera: 'projection' must be \"perspective\" or \"orthographic\"");
    } else if (key == "fov_y_deg") c.fovYDegrees = numberAt(j, "fov_y_deg");
    else if (key == "ortho_height") c.orthoHeight = numberAt(j, "ortho_height");
    else if (key == "near") c.nearPlane = numberAt(j, "near");
    else if (key == "far") c.farPlane = numberAt(j, "far");
    else
      throw RequestError("camera: unknown key '" + key +
                         "' (known: eye, target, up, projection, fov_y_deg, ortho_height, near, far)");
  }
  c.validate();
  return c;
}

nlohmann::json cameraToJson(const Camera& camera) {
  auto vec = [](const glm::dvec3& v) { return nlohmann::json::array({v.x, v.y, v.z}); };
  return {{"eye", vec(camera.eye)},
          {"target", vec(camera.target)},
          {"up", vec(camera.up)},
          {"projection", camera.projection == Projection::Perspective ? "perspective" : "orthographic"},
          {"fov_y_deg", camera.fovYDegrees},
          {"ortho_height", camera.orthoHeight},
          {"near", camera.nearPlane},
          {"far", camera.farPlane}};
}

} // namespace apbr::renderer
