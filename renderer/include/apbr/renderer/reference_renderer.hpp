#pragma once
// The deterministic CPU ray caster: ground truth for every accuracy test and benchmark.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp" // FieldLayer
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/renderer.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <vector>

namespace apbr::renderer {

struct ReferenceStats {
  std::int64_t samples = 0;        // volume samples evaluated
  std::int64_t skippedSamples = 0; // samples in bricks empty under the TFs
  double seconds = 0.0;
};

/// The nominal sample spacing dt in world units: stepFraction times the grid's smallest world
/// spacing (the length of the shortest index axis after worldFromIndex, which is the smallest
/// `spacing` for a rigid placement). Every ray interval of length L gets ceil(L / dt) equal
/// segments, so the real step is at most dt.
double referenceStepLength(const GridGeometry& grid, double stepFraction);

/// The reference as a back end of the common interface (renderer.hpp): it renders the request's
/// scene as renderReference does and ignores the method, ensembles, estimator, seed and particle
/// settings (its FrameStats carry the samples, the skipped samples and the time).
class ReferenceRenderer final : public Renderer {
public:
  Backend backend() const override { return Backend::Reference; }
  Image render(const FrameRequest& request, FrameStats* stats = nullptr) override;
};

/// Renders one step: emission-absorption in double precision over every field layer and mesh
/// (meshes composited exactly in depth order with the volume samples). See the .cpp for the
/// sampling rule. Throws RequestError for a bad camera, settings, layer, step or mesh (the checks
/// of validateFrameRequest), DataError if a brick cannot be read. The same image as
/// ReferenceRenderer::render of the same scene, camera and base settings.
Image renderReference(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                      const std::vector<TriangleMesh>& meshes, const Camera& camera,
                      const RenderSettings& settings, ReferenceStats* stats = nullptr);

} // namespace apbr::renderer
