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

#include <cstdint>
#include <memory>
#include <vector>

namespace apbr::renderer {

enum class GpuMethod : std::uint8_t { Opbr, Ipbr };
enum class IpbrEstimator : std::uint8_t {
  Stochastic, // the paper's: the first Bernoulli birth along the ray gives the pixel
  Expected,   // the same samples composited front to back: no volume variance
};

/// Where O-PBR particles are generated. Auto: the GPU's compute shader on a hardware device, the
/// multi-threaded CPU generator on a software rasteriser (on llvmpipe the CPU one is about 5x faster).
enum class ParticleGenerator : std::uint8_t { Auto, Cpu, Gpu };

struct ParticleSettings {
  /// Particle radius in world units; 0 picks one that covers about one pixel at the distance
  /// from the eye to the volume's centre.
  double radius = 0.0;
  /// Hard caps; a cell or set that would exceed them is clipped and counted in the stats
  /// (it happens where alpha is near 1).
  std::int64_t maxPerCell = 64;
  std::int64_t maxParticles = std::int64_t{1} << 26;
  ParticleGenerator generator = ParticleGenerator::Auto;
};

struct GpuRenderSettings {
  RenderSettings base;        // size, sample step, termination, shading, background
  GpuMethod method = GpuMethod::Ipbr;
  int ensembles = 16;         // Lr (O-PBR) or N (I-PBR); 1..4096
  IpbrEstimator estimator = IpbrEstimator::Stochastic;
  std::uint32_t seed = 1;
  std::uint32_t frame = 0;    // part of the I-PBR RNG key, so successive frames differ
  ParticleSettings particles;
};

struct GpuRenderStats {
  GpuMethod method = GpuMethod::Ipbr;
  int ensembles = 0;
  double seconds = 0.0;            // whole render, GPU finished
  double generationSeconds = 0.0;  // O-PBR particle generation
  std::int64_t particles = 0;      // over all Lr sets
  std::int64_t particleBytes = 0;
  std::int64_t cappedCells = 0;    // cells clipped by maxPerCell
  bool particleCapReached = false; // maxParticles clipped the set
  std::int64_t residentBricks = 0; // I-PBR
  std::int64_t brickBytes = 0;
  std::int64_t skippedBricks = 0;  // empty under the TFs: never uploaded, never sampled
};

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
