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

class GpuRenderer {
public:
  GpuRenderer(GpuContext& context, GpuMemoryAccount& account);
  ~GpuRenderer();
  GpuRenderer(const GpuRenderer&) = delete;
  GpuRenderer& operator=(const GpuRenderer&) = delete;

  /// Renders one step of the scene. Throws RequestError for invalid settings (naming them),
  /// GpuBudgetExceeded when the account cannot hold what the method needs (nothing stays
  /// allocated), DataError for unreadable bricks.
  Image render(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
               const std::vector<TriangleMesh>& meshes, const Camera& camera, const GpuRenderSettings& settings,
               GpuRenderStats* stats = nullptr);

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// The radius `ParticleSettings::radius = 0` resolves to for this camera, image and volume.
double defaultParticleRadius(const Camera& camera, int width, int height, const GridGeometry& grid);

} // namespace apbr::renderer
