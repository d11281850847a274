#pragma once
// The GPU renderers of DESIGN.md 2: O-PBR (opaque particles from the TF, projected without
// sorting, averaged over Lr ensembles) and I-PBR (per-pixel stochastic particles along each ray,
// averaged over N ensembles, or its expected value), with fields and meshes fused in one depth
// test. Everything runs in a GpuContext; every GPU byte is charged to a GpuMemoryAccount.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_memory.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "apbr/renderer/renderer.hpp"

#include <cstdint>
#include <memory>
#include <vector>

namespace apbr::renderer {

// The names from before the common interface (renderer.hpp); each goes once its users move.
using GpuMethod = Method;
using GpuRenderSettings = FrameSettings;
using GpuRenderStats = FrameStats;

/// The GL back end of the common interface: one finished image per call (the accumulator and
/// the method's passes are kept between calls, the other method's data is released).
class GpuRenderer final : public Renderer {
public:
  GpuRenderer(GpuContext& context, GpuMemoryAccount& account);
  ~GpuRenderer() override;

  Backend backend() const override { return Backend::Gl; }

  /// Renders one step of the scene. Throws RequestError for an invalid request (naming it),
  /// GpuBudgetExceeded when the account cannot hold what the method needs (nothing stays
  /// allocated), DataError for unreadable bricks.
  Image render(const FrameRequest& request, FrameStats* stats = nullptr) override;

  /// The same render with the request's parts passed apart (the form from before FrameRequest,
  /// kept for its callers): the same checks and the same image.
  Image render(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
               const std::vector<TriangleMesh>& meshes, const Camera& camera, const GpuRenderSettings& settings,
               GpuRenderStats* stats = nullptr);

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::renderer
