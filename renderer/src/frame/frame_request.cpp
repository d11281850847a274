// The request checks and names every back end shares (renderer.hpp).
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/renderer.hpp"

#include <cmath>
#include <string>

namespace apbr::renderer {

std::string_view backendName(Backend backend) {
  switch (backend) {
  case Backend::Reference: return "reference";
  case Backend::Gl: return "gl";
  case Backend::Cpu: return "cpu";
  }
  return "unknown";
}

std::string_view methodName(Method method) { return method == Method::Opbr ? "opbr" : "ipbr"; }

void validateFrameRequest(const FrameRequest& request) {
  const FrameScene& scene = request.scene;
  const FrameSettings& s = request.settings;
  if (scene.bricks == nullptr) throw RequestError("render request: the scene has no brick source");
  const DatasetInfo& info = scene.bricks->source().info();
  const std::string side = std::to_string(kMaxImageSide);
  if (s.base.width < 1 || s.base.height < 1 || s.base.width > kMaxImageSide || s.base.height > kMaxImageSide)
    throw RequestError("image size must be 1.." + side + " on each side");
  if (s.ensembles < 1 || s.ensembles > kMaxEnsembles)
    throw RequestError("ensembles must be 1.." + std::to_string(kMaxEnsembles));
  if (!(s.base.stepFraction >= kMinStepFraction && s.base.stepFraction <= kMaxStepFraction))
    throw RequestError("step fraction must be in [0.001, 16]");
  if (!(s.base.terminationTransmittance >= 0.0 && s.base.terminationTransmittance <= 1.0))
    throw RequestError("termination transmittance must be in [0, 1]");
  if (s.base.threads < 0) throw RequestError("threads must be >= 0");
  if (!(s.particles.radius >= 0.0) || !std::isfinite(s.particles.radius))
    throw RequestError("particle radius must be finite and >= 0");
  if (s.particles.maxPerCell < 1 || s.particles.maxParticles < 1) throw RequestError("particle caps must be positive");
  if (scene.layers.size() > kMaxFieldLayers)
    throw RequestError("at most " + std::to_string(kMaxFieldLayers) + " field layers");
  for (const auto& layer : scene.layers)
    if (layer.field >= info.fields.size())
      throw RequestError("field layer names field " + std::to_string(layer.field) + ", which the dataset lacks");
  if (scene.step < 0 || scene.step >= info.stepCount())
    throw RequestError("step " + std::to_string(scene.step) + " is out of range");
  request.camera.validate();
}

} // namespace apbr::renderer
