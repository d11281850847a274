// The request checks and names every back end shares (renderer.hpp): the one place where a
// request's bounds are enforced, so the reference, the GL back end and the adaptive controller
// refuse the same requests with the same messages.
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/renderer.hpp"

#include <algorithm>
#include <cmath>
#include <string>

namespace apbr::renderer {

std::string_view backendName(Backend backend) {
  switch (backend) {
  case Backend::Reference:
    return "reference";
  case Backend::Gl:
    return "gl";
  case Backend::Cpu:
    return "cpu";
  }
  return "unknown";
}

std::string_view methodName(Method method) { return method == Method::Opbr ? "opbr" : "ipbr"; }

void validateRenderSettings(const RenderSettings& s) {
  const std::string side = std::to_string(kMaxImageSide);
  if (s.width < 1 || s.height < 1 || s.width > kMaxImageSide || s.height > kMaxImageSide)
    throw RequestError("image size must be 1.." + side + " on each side");
  if (!(s.stepFraction >= kMinStepFraction && s.stepFraction <= kMaxStepFraction))
    throw RequestError("step fraction must be in [0.001, 16]");
  if (!(s.terminationTransmittance >= 0.0 && s.terminationTransmittance <= 1.0))
    throw RequestError("termination transmittance must be in [0, 1]");
  const Shading& sh = s.shading;
  for (double v : {sh.ambient, sh.diffuse, sh.specular, sh.shininess})
    if (!(std::isfinite(v) && v >= 0.0)) throw RequestError("shading coefficients must be finite and non-negative");
  for (int c = 0; c < 4; ++c)
    if (!(s.background[c] >= 0.0 && s.background[c] <= 1.0))
      throw RequestError("background components must be in [0, 1]");
  if (s.threads < 0) throw RequestError("threads must be >= 0");
}

void validateFrameSettings(const FrameSettings& s) {
  validateRenderSettings(s.base);
  if (s.ensembles < 1 || s.ensembles > kMaxEnsembles)
    throw RequestError("ensembles must be 1.." + std::to_string(kMaxEnsembles));
  if (!(s.particles.radius >= 0.0) || !std::isfinite(s.particles.radius))
    throw RequestError("particle radius must be finite and >= 0");
  if (s.particles.maxPerCell < 1 || s.particles.maxParticles < 1) throw RequestError("particle caps must be positive");
}

void validateFrameScene(const DatasetInfo& info, std::int64_t step, const std::vector<FieldLayer>& layers) {
  if (layers.size() > kMaxFieldLayers)
    throw RequestError("at most " + std::to_string(kMaxFieldLayers) + " field layers");
  for (const auto& layer : layers)
    if (layer.field >= info.fields.size())
      throw RequestError("field layer names field " + std::to_string(layer.field) + ", which the dataset lacks");
  if (step < 0 || step >= info.stepCount())
    throw RequestError("step " + std::to_string(step) + " is out of range (the dataset has " +
                       std::to_string(info.stepCount()) + " steps)");
}

void validateFrameRequest(const FrameRequest& request) {
  if (request.scene.bricks == nullptr) throw RequestError("render request: the scene has no brick source");
  validateFrameSettings(request.settings);
  validateFrameScene(request.scene.bricks->source().info(), request.scene.step, request.scene.layers);
  request.camera.validate();
}

double defaultParticleRadius(const Camera& camera, int width, int height, const GridGeometry& grid) {
  // One pixel's world footprint at the volume's centre: a particle of that radius covers about
  // one pixel there (its disc's area pi r^2 is about the pixel's area times pi / 4 ... 1).
  glm::dvec3 lo, hi;
  grid.worldBounds(lo, hi);
  const glm::dvec3 centre = 0.5 * (lo + hi);
  double worldPerPixel;
  if (camera.projection == Projection::Orthographic) {
    worldPerPixel = camera.orthoHeight / height;
  } else {
    const double distance = std::max(glm::length(centre - camera.eye), camera.nearPlane);
    worldPerPixel = 2.0 * distance * std::tan(glm::radians(camera.fovYDegrees) * 0.5) / height;
  }
  (void)width;
  return 0.5 * worldPerPixel;
}

} // namespace apbr::renderer
