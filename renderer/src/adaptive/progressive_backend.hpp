#pragma once
// The back end's side of the adaptive controller (AdaptiveRenderer): the stateful, progressive
// part of rendering that Renderer::render (one finished image per call) does not expose. A back
// end implementing it keeps each method's data resident across frames (I-PBR bricks, uploaded in
// bounded chunks; O-PBR particle sets), both at once while the budget allows, and accumulates
// ensembles into one image across frames. Every byte it holds is charged to account(), so the
// controller's S_D / S_GPU figures are what the back end really uses. The GL implementation is
// gl::ProgressiveGlBackend; renderer/README.md says what another back end must provide.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/gpu_memory.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/particles.hpp"
#include "apbr/renderer/renderer.hpp"
#include "apbr/renderer/residency_estimate.hpp"
#include "particles/generation_plan.hpp"

#include <cstdint>
#include <exception>
#include <functional>
#include <vector>

namespace apbr::renderer {

/// Where a back end takes the CPU-generated O-PBR set `ensemble` of `plan` (for `step`) from:
/// the adaptive controller's particle cache. It returns what particles::generateSet would.
using ParticleSetProvider = std::function<ParticleSet(const particles::GenerationPlan& plan, std::int64_t step,
                                                      int ensemble, std::uint32_t seed)>;

/// One frame's ensembles [first, first + count) of `method`, added to the accumulation. The
/// ensemble index keys the RNG (with settings.seed, settings.frame and the step), so a frame
/// that adds ensembles 4..7 continues exactly where the one that added 0..3 stopped.
struct EnsembleBatch {
  Method method = Method::Ipbr;
  const Camera& camera;
  const GridGeometry& grid;
  const std::vector<FieldLayer>& layers;
  std::int64_t step = 0;
  /// base (size, sample step, shading, background), estimator, seed and frame.
  const FrameSettings& settings;
  int first = 0;
  int count = 0;
  bool restart = false; // clear the accumulation first (a new view)
  /// AdaptiveFrameRequest::cancelled (null or empty: never): asked between slices of the work;
  /// when it says true the back end throws FrameCancelled, and the controller restarts the
  /// accumulation at the next frame (what this batch added so far is not counted).
  const std::function<bool()>* cancelled = nullptr;
  /// AdaptiveFrameRequest::betweenSlices (null or empty: none): the GL back end calls it at its
  /// slice boundaries, through sliceBoundary().
  const std::function<void()>* betweenSlices = nullptr;
  bool cancelRequested() const { return cancelled && *cancelled && (*cancelled)(); }
  /// A slice boundary: throws FrameCancelled when cancelled, else hands over (betweenSlices) and
  /// asks again, so a frame cancelled while it waited for its turn stops at once. True when it
  /// handed over: the caller's GL state is to be bound again.
  bool sliceBoundary() const;
};

/// Thrown by ProgressiveBackend::accumulate when the batch's cancellation said so.
class FrameCancelled : public std::exception {
public:
  const char* what() const noexcept override { return "frame cancelled by a newer request"; }
};

inline bool EnsembleBatch::sliceBoundary() const {
  if (cancelRequested()) throw FrameCancelled();
  if (!betweenSlices || !*betweenSlices) return false;
  (*betweenSlices)();
  if (cancelRequested()) throw FrameCancelled();
  return true;
}

/// Not thread-safe: the controller calls it from its frame thread only (its background threads
/// touch the BrickCache and the particle cache, never the back end).
class ProgressiveBackend {
public:
  virtual ~ProgressiveBackend() = default;
  ProgressiveBackend() = default;
  ProgressiveBackend(const ProgressiveBackend&) = delete;
  ProgressiveBackend& operator=(const ProgressiveBackend&) = delete;

  virtual Backend backend() const = 0;
  /// The account every byte the back end holds is charged to.
  virtual GpuMemoryAccount& account() = 0;
  /// Free device memory as the driver reports it; -1 where it does not say.
  virtual std::int64_t deviceFreeBytes() const = 0;
  /// What ParticleGenerator::Auto means here: Cpu or Gpu.
  virtual ParticleGenerator automaticGenerator() const = 0;
  /// The most particles one set may hold (a device limit): plans are clipped to it, and the
  /// controller's cache keys with them.
  virtual std::int64_t maxParticlesPerSet() const = 0;
  /// What one particle costs while its set is held and drawn: the set's own bytes, plus the
  /// projection's scratch for it where the back end needs one. The controller predicts from it
  /// which radius fits before it generates a set.
  virtual std::int64_t bytesToHoldParticle() const = 0;

  // I-PBR: the visible occupied bricks, resident in chunks.
  /// Makes the visible occupied bricks of (step, layers) resident, uploading at most
  /// `maxUploads` (field, brick) slots now (< 0: all), and returns the slots still missing (0:
  /// ready to render). Throws GpuBudgetExceeded, holding no bricks, when they do not fit.
  virtual std::int64_t prepareBricks(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                                     const BrickOccupancy& occupancy, const std::vector<std::int64_t>& visible,
                                     std::int64_t maxUploads, FrameStats& stats) = 0;
  virtual void releaseBricks() = 0;
  virtual std::int64_t brickBytes() const = 0;     // charged for the bricks and their table
  /// How the bricks are held: what S_D counts per slot and for the table, the same bytes
  /// prepareBricks charges for them.
  virtual BrickLayout brickLayout() const = 0;
  virtual std::int64_t residentBricks() const = 0; // (field, brick) slots now
  virtual std::int64_t uploadedBricks() const = 0; // (field, brick) slots over the back end's life

  // O-PBR: the Lr particle sets.
  /// Makes the Lr sets of (step, layers, radius, seed) resident, keeping them when nothing they
  /// depend on changed. `stats` receives the particle counts and must outlive this frame's
  /// accumulate() (sets drawn one at a time report there). Throws GpuBudgetExceeded, holding
  /// nothing new, when the first set does not fit.
  virtual void prepareParticles(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                                const BrickOccupancy& occupancy, const ParticleSettings& particles, double radius,
                                int sets, std::uint32_t seed, FrameStats& stats) = 0;
  virtual void releaseParticles() = 0;
  /// Where CPU-generated sets come from (set once, before the first prepareParticles).
  virtual void setParticleProvider(ParticleSetProvider provider) = 0;

  // The accumulation.
  /// Replaces the meshes fused with the volume (the old ones are released first).
  virtual void setMeshes(const std::vector<TriangleMesh>& meshes) = 0;
  /// Adds the batch's ensembles with the method's resident data (prepared this frame) and the
  /// meshes set last; (re)allocates the accumulation for the image size first.
  virtual void accumulate(const EnsembleBatch& batch) = 0;
  virtual int accumulatedEnsembles() const = 0;
  /// The accumulated image: the sum divided by the ensemble count (waits for the device).
  virtual Image resolve() = 0;
};

} // namespace apbr::renderer
