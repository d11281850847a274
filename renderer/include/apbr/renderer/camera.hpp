#pragma once
// The renderer's camera: look-at with perspective or orthographic projection.
#include <glm/glm.hpp>
#include <nlohmann/json_fwd.hpp>

#include <cstdint>

namespace apbr::renderer {

enum class Projection : std::uint8_t { Perspective, Orthographic };

struct Ray {
  glm::dvec3 origin{0.0};
  glm::dvec3 direction{0.0, 0.0, -1.0}; // unit length
};

/// World-space camera. A pixel's ray passes through the pixel's centre; ray parameter t is the
/// world distance from the origin, which starts on the near plane (perspective: where the line
/// from the eye through the pixel meets the near plane; orthographic: the pixel's own position
/// on the near plane). Everything before the near plane and beyond the far plane is clipped.
struct Camera {
  glm::dvec3 eye{0.0, 0.0, 1.0};
  glm::dvec3 target{0.0};
  glm::dvec3 up{0.0, 1.0, 0.0};
  Projection projection = Projection::Perspective;
  double fovYDegrees = 30.0;   // perspective
  double orthoHeight = 1.0;    // orthographic: world height of the view
  double nearPlane = 0.01;
  double farPlane = 1000.0;

  /// Throws RequestError for an impossible camera (eye == target, up zero or parallel to the
  /// view direction, non-finite numbers, fov outside (0, 180), ortho height <= 0, near <= 0 or
  /// far <= near). Every field is checked, whichever projection is in use.
  void validate() const;
  /// GLM's right-handed look-at and its OpenGL-style projections (clip z in [-1, 1]).
  glm::dmat4 viewMatrix() const;
  glm::dmat4 projectionMatrix(double aspect) const;
  /// px, py: image coordinates, pixel centres at +0.5, py = 0 at the top row (Image's row 0);
  /// the aspect is width / height. Expects a valid camera.
  Ray pixelRay(double px, double py, int width, int height) const;
  /// Ray parameter at which `ray` (one of this camera's pixel rays) meets the far plane.
  double farDistance(const Ray& ray) const;
};

/// A camera looking at the box [lo, hi] from the front-right-above (+x, +y, +z of the centre,
/// y up), framing all of it: the box's bounding sphere fits the narrower of the two fields of view.
Camera frameBox(const glm::dvec3& lo, const glm::dvec3& hi, double aspect);

/// JSON form: {"eye": [x,y,z], "target": [...], "up": [...], "projection": "perspective" |
/// "orthographic", "fov_y_deg": 30, "ortho_height": 1, "near": 0.01, "far": 1000}; unknown keys
/// are an error, omitted keys keep the defaults above. Validated.
Camera cameraFromJson(const nlohmann::json& j);
nlohmann::json cameraToJson(const Camera& camera);

} // namespace apbr::renderer
