// PixelRays (cpu/ray_caster.hpp): the camera's pixel rays, computed as Camera computes them, and
// the volume box's bound on screen.
#include "cpu/ray_caster.hpp"

#include <algorithm>
#include <cmath>

namespace apbr::renderer::cpu {

PixelRays::PixelRays(const Camera& camera, int w, int h) : width(w), height(h) {
  // As Camera's basisOf, pixelRay and farDistance (camera.cpp).
  forward = glm::normalize(camera.target - camera.eye);
  right = glm::normalize(glm::cross(forward, camera.up));
  up = glm::cross(right, forward);
  eye = camera.eye;
  perspective = camera.projection == Projection::Perspective;
  tanY = std::tan(glm::radians(camera.fovYDegrees) * 0.5);
  halfHeight = 0.5 * camera.orthoHeight;
  aspect = static_cast<double>(w) / h;
  nearPlane = camera.nearPlane;
  farPlane = camera.farPlane;
}

Ray PixelRays::ray(int px, int py) const {
  const double x = 2.0 * (px + 0.5) / width - 1.0;
  const double y = 1.0 - 2.0 * (py + 0.5) / height;
  Ray r;
  if (perspective) {
    r.direction = glm::normalize(forward + (x * tanY * aspect) * right + (y * tanY) * up);
    r.origin = eye + r.direction * (nearPlane / glm::dot(r.direction, forward));
  } else {
    r.direction = forward;
    r.origin = eye + nearPlane * forward + (x * halfHeight * aspect) * right + (y * halfHeight) * up;
  }
  return r;
}

std::optional<ScreenBox> PixelRays::boxOnScreen(const glm::dmat4& worldFromIndex, const glm::dvec3& low,
                                                const glm::dvec3& high) const {
  ScreenBox box;
  for (int c = 0; c < 8; ++c) {
    const glm::dvec3 corner((c & 1) ? high.x : low.x, (c & 2) ? high.y : low.y, (c & 4) ? high.z : low.z);
    const glm::dvec3 v = glm::dvec3(worldFromIndex * glm::dvec4(corner, 1.0)) - eye;
    const double f = glm::dot(v, forward), r = glm::dot(v, right), u = glm::dot(v, up);
    if (!std::isfinite(f) || !std::isfinite(r) || !std::isfinite(u)) return std::nullopt;
    double x = 0.0, y = 0.0;
    if (perspective) {
      if (!(f > 0.0)) return std::nullopt; // a corner at or behind the eye: no bound
      x = r / (f * tanY * aspect);
      y = u / (f * tanY);
    } else {
      x = r / (halfHeight * aspect);
      y = u / halfHeight;
    }
    box.xLow = std::min(box.xLow, x);
    box.xHigh = std::max(box.xHigh, x);
    box.yLow = std::min(box.yLow, y);
    box.yHigh = std::max(box.yHigh, y);
  }
  // Two pixels of margin, far beyond the rounding of the rays and of the box test.
  box.xLow -= 4.0 / width;
  box.xHigh += 4.0 / width;
  box.yLow -= 4.0 / height;
  box.yHigh += 4.0 / height;
  return box;
}

} // namespace apbr::renderer::cpu
