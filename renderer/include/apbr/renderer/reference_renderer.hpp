#pragma once
// The deterministic CPU ray caster: ground truth for every accuracy test and benchmark.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <vector>

namespace apbr::renderer {

/// Blinn-Phong headlight shading, used identically by every renderer.
struct Shading {
  bool enabled = true;
  double ambient = 0.3;
  double diffuse = 0.6;
  double specular = 0.3;
  double shininess = 32.0;
};

struct RenderSettings {
  int width = 512;
  int height = 512;
  /// Sample spacing along the ray as a fraction of the grid's smallest spacing.
  double stepFraction = 0.5;
  /// Rays stop once the transmittance falls below this (the rest changes a pixel by less).
  double terminationTransmittance = 1e-4;
  Shading shading;
  glm::dvec4 background{0.0}; // premultiplied, composited behind everything
  int threads = 0;            // 0: hardware concurrency
};

/// One field as drawn in a scene: which field of the source and its TF.
struct FieldLayer {
  std::size_t field = 0;
  TransferFunction tf;
};

struct ReferenceStats {
  std::int64_t samples = 0;        // volume samples evaluated
  std::int64_t skippedSamples = 0; // samples in bricks empty under the TFs
  double seconds = 0.0;
};

/// Renders one step: emission-absorption in double precision over every field layer and mesh
/// (meshes composited exactly in depth order with the volume samples). See the .cpp for the
/// sampling rule.
Image renderReference(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                      const std::vector<TriangleMesh>& meshes, const Camera& camera,
                      const RenderSettings& settings, ReferenceStats* stats = nullptr);

} // namespace apbr::renderer
