#pragma once
// APBR's frame loop (DESIGN.md 2, APBR; issue 4): per frame the visible occupied bricks and S_D,
// S_GPU, the switch policy's decision, and one progressive-refinement step rendered with the
// method in use. Switching to I-PBR never freezes the view: O-PBR frames keep coming while the
// visible bricks stream disk -> host on a background thread (BrickPrefetcher) and host -> device
// in bounded chunks per frame on the render thread. Switching back is immediate while the
// particle sets are still resident; each method's data is released only when the budget needs
// the room. The controller is GL-free (renderer/src/adaptive); the back end it drives implements
// ProgressiveBackend (the GL one in renderer/src/gl).
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_memory.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/level_of_detail.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/particle_cache.hpp"

#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace apbr::renderer {

struct AdaptiveRendererSettings {
  SwitchPolicySettings policy;
  RefinementSettings refinement;
  /// (field, brick) slots uploaded per frame while an I-PBR switch is prepared (the host -> GPU
  /// part of the switch), so an O-PBR frame in between costs at most this many uploads. >= 1.
  std::int64_t uploadsPerFrame = 16;
  /// Bound of the background read-ahead queue (BrickPrefetcher): bricks waiting to be read into
  /// the host cache. A new request replaces what is queued (the newest view wins). >= 1.
  std::size_t prefetchQueueLimit = 4096;
  /// Byte limit of the in-RAM particle-set cache (LRU): generated O-PBR sets are kept here, so
  /// a zoom back, a TF change of another field or a replayed step reuses them. >= 0 (0: off).
  /// Per renderer: a server with one renderer per session multiplies it by the sessions.
  std::int64_t particleCacheBytes = std::int64_t{128} << 20;
  /// On-disk particle-set cache: a directory (created if missing) and its byte limit. Empty
  /// directory (the default): no disk cache. Files are written atomically and verified on read.
  std::string particleCacheDirectory;
  std::int64_t particleDiskCacheBytes = std::int64_t{1} << 30;
  /// Playback: steps of AdaptiveFrameRequest::upcomingSteps generated ahead in the background
  /// (K), 1..PlaybackSettings::kMaxPrefetch. Each step's sets are held in the RAM cache, so
  /// memory stays within particleCacheBytes plus the one set being generated; give the cache
  /// room for K + 1 steps' sets, or prefetched steps are evicted before they are shown. Cache
  /// keys name the dataset by its description and brick value ranges (particleDatasetIdentity).
  std::int64_t prefetchSteps = 4;
  /// The cost-aware choice (method_cost.hpp): what the session's frames measured, per method
  /// and image size, predicts each method's time to the refinement's target, which the policy
  /// weighs where both methods fit (SwitchPolicySettings::costMargin).
  CostModelSettings cost;
  /// Seconds on a monotonic clock, read around each frame's ensembles (accumulate and resolve)
  /// for the cost model; empty: std::chrono::steady_clock. Tests give the methods known costs.
  std::function<double()> workClock;
  /// Levels of detail (level_of_detail.hpp): per frame I-PBR draws the coarsest level whose
  /// voxel projects to at most about a pixel at the nearest visible brick, O-PBR generates from
  /// the level matching the particle radius; S_D counts the chosen level's bricks. Off: level 0.
  LevelOfDetailSettings lod;
  /// The deadline of one slice where a frame may hand the context (GL) or the thread pool (CPU)
  /// over (AdaptiveFrameRequest::betweenSlices): I-PBR strips of rows are sized by their
  /// measured time to take about this long (renderer/src/core/strip_planner.hpp); 0: GL strips
  /// of a fixed kIpbrSlicePixels, CPU frames not cut into strips.
  double sliceSeconds = 0.05;
  void validate() const; // throws RequestError naming the bad setting
};

/// One frame's request. `render` gives the image size, sample step, shading, estimator, seed and
/// particle settings; its `method` and `ensembles` are decided here (the policy and the
/// refinement), except that `render.ensembles` is Lr, the O-PBR particle sets (O-PBR refines up
/// to Lr sets, each drawn once). The accumulation restarts when the camera, size, step, method,
/// the layers' TFs or `sceneRevision` change: bump it for a mesh or setting change.
///
/// Particle sets: `render.particles.radius` 0 picks defaultParticleRadius rounded to a power of
/// sqrt(2) (bucketParticleRadius), so zooming back finds the sets made before. Sets made on the
/// CPU (the generator Cpu, or Auto on a software GL) go through the particle cache, one entry per
/// (layer, set): a TF change of one layer regenerates only that layer's sets. GPU-generated sets
/// are not cached (they are made faster than read back). When the sets do not fit the budget,
/// the bricks are released first, then the radius is doubled (up to 3 times) and
/// stats.fallback says so.
struct AdaptiveFrameRequest {
  Camera camera;
  std::int64_t step = 0;
  std::vector<FieldLayer> layers;
  std::vector<TriangleMesh> meshes;
  FrameSettings render;
  ModeRequest mode = ModeRequest::Auto;
  std::uint64_t sceneRevision = 0;
  /// Time-series playback. While true the frame's method is playback's choice
  /// (renderer/src/adaptive/playback_method.hpp): I-PBR where the step's bricks at I-PBR's level
  /// of detail fit (S_D as a paused view counts it), unless O-PBR's measured playing frames are
  /// clearly faster with the step's sets ready; O-PBR otherwise, or when `mode` forces it. I-PBR
  /// draws the step whose bricks the host cache holds, read ahead on a background thread; O-PBR
  /// draws `step`'s particle sets, generated on a background thread. When the step's data is not
  /// ready the newest ready step is shown instead (stats.step says which, stats.stepsSkipped
  /// counts it) and the call never waits for the background work, except on the very first
  /// frame, when nothing at all has been shown yet (for O-PBR the first frame after a change of
  /// layers, radius, Lr or seed counts as first). A step whose bricks failed to read in the
  /// background throws DataError naming it, once; the next request for it tries again. While
  /// false (paused, the default) the step is rendered with the normal APBR path (the policy, the
  /// bricks, progressive refinement), waiting for its data as before.
  bool playing = false;
  /// The steps the caller will ask for next, nearest first: a prefetch hint. While `playing` the
  /// background generator works through them (at most AdaptiveRendererSettings::prefetchSteps
  /// ahead; further entries are ignored), so a later frame for one of them finds its sets ready.
  /// Steps outside the dataset are ignored. An empty list: no prefetch.
  std::vector<std::int64_t> upcomingSteps;
  /// Preemption: asked between slices of the frame's work (the CPU back end between image
  /// tiles and particle sets, the GL back end between ensembles and between I-PBR slices of
  /// rows); once it returns true the frame stops there and returns no image (stats.cancelled).
  /// It must be cheap, callable from any of the back end's threads, and stay true once true.
  /// The accumulation restarts at the next frame, so a cancelled frame leaves nothing
  /// half-added. Empty: never cancelled.
  std::function<bool()> cancelled;
  /// Sharing one GL context among frames (issue 16): called on the frame's thread at the GL back
  /// end's slice boundaries (between ensembles and between I-PBR slices of rows, where
  /// `cancelled` is asked), with the context current. A caller that renders several frames on
  /// one context from several threads releases the context here, lets another frame issue its
  /// slice, and returns once this frame may go on, with the context current on this thread
  /// again; the back end then binds its state anew. Empty: the frame keeps the context to its
  /// end. The CPU back end calls it on the frame's thread, outside every oneTBB task, between
  /// I-PBR strips of tile rows sized to sliceSeconds and between O-PBR particle sets and their
  /// projection, so a caller can give the thread pool to one frame at a time.
  std::function<void()> betweenSlices;
  /// Sharing one GL context (issue 16): runs `work`, CPU work of the frame that needs no
  /// device (particle sets made on the CPU or read from the particle cache, which may take
  /// seconds at the seed's scale), on the frame's thread. A caller that shares the context among
  /// threads gives it up around `work`, so other frames use the device meanwhile, and has it
  /// current again when this returns (the back end then binds its state anew, as after
  /// betweenSlices). It must run `work` exactly once and pass on what it throws. Empty: `work`
  /// runs in place.
  std::function<void(const std::function<void()>& work)> withoutDevice;
  /// The image height the level of detail is chosen for (AdaptiveRendererSettings::lod); 0:
  /// render.base.height. A server whose moving frames are reduced gives the full size here, so
  /// moving and still frames draw the same level (no bricks rebuilt between them).
  int lodHeight = 0;
};

/// Why a frame's I-PBR estimator is the one it is (AdaptiveRenderer's chooseEstimator).
enum class EstimatorReason : std::uint8_t {
  Requested,           // the request's: a forced mode, the expected one asked for, or O-PBR
  Moving,              // the view changes: the request's stochastic one, the quickest noisy image
  SurfacesNotExact,    // semi-transparent surfaces: the expected one is not exact there
  ExpectedNotMeasured, // a still view: the expected one, not measured yet at this size
  ExpectedSooner,      // a still view: the expected one is predicted to reach the target sooner
  StochasticSooner,    // a still view: the stochastic one is predicted to reach the target sooner
};
const char* estimatorReasonName(EstimatorReason reason);

struct EstimatorChoice {
  IpbrEstimator estimator = IpbrEstimator::Stochastic;
  EstimatorReason reason = EstimatorReason::Requested;
};

struct AdaptiveFrameStats {
  Method method = Method::Opbr;        // what rendered this frame's image
  EstimatorChoice estimator;           // I-PBR's estimator for this frame, and why
  Backend backend = Backend::Gl;       // the back end the controller drives (Gl or Cpu)
  bool unchanged = false;              // refinement done and nothing changed: no work, same image
  bool cancelled = false;              // request.cancelled stopped the frame: no image came back
  int ensemblesThisFrame = 0;
  int ensembles = 0;                   // accumulated in the image
  bool refined = false;                // the refinement target is reached
  int level = 0;                       // of detail the image was drawn from (0: full resolution)
  int ipbrLevel = 0;                   // I-PBR's level for this view (what S_D counts)
  /// Coarse first (LevelOfDetailSettings::coarseFirst): I-PBR drew a coarser level than
  /// ipbrLevel while that one is read ahead; `refined` stays false until it is drawn.
  bool streaming = false;
  int levelCount = 1;                  // the dataset's levels of detail
  std::int64_t dataBytes = 0;          // S_D
  std::int64_t gpuBytes = 0;           // S_GPU as the policy saw it (the other method's data counts as free)
  std::int64_t budget = 0;             // the account's limit
  std::int64_t used = 0;               // charged now
  std::int64_t particleBytes = 0;
  std::int64_t particles = 0;          // in the resident sets, when O-PBR rendered
  std::int64_t brickBytes = 0;
  std::int64_t deviceFreeBytes = -1;   // -1: the driver does not say
  std::int64_t visibleBricks = 0;
  std::int64_t residentBricks = 0;     // (field, brick) slots
  std::int64_t uploadedBricks = 0;     // this frame
  std::int64_t bricksMissing = 0;      // of a pending I-PBR switch, after this frame
  std::optional<Method> preparing;     // a switch in progress
  std::int64_t switchCount = 0;
  std::optional<SwitchRecord> lastSwitch; // the newest record (pending, completed, cancelled or failed)
  /// What the policy wants this frame and why, with each method's predicted seconds to the
  /// target quality at this image size (SwitchPolicy::choice()).
  SwitchChoice choice;
  /// Why the frame did not do what the policy wanted (a refused upload, a fallback), empty if none.
  std::string fallback;
  /// Nothing fitted the budget, not even O-PBR with the bricks freed: the image returned is the
  /// previous one (or the background), not this request's; `fallback` says why.
  bool refused = false;
  BrickCacheStats cache;
  double seconds = 0.0;
  /// The step whose data made this image: the requested one, or while playing the newest ready
  /// step when the requested one was not generated in time.
  std::int64_t step = 0;
  /// Frames (over the renderer's life) that asked for a step whose data was not ready in time
  /// and showed an older one instead.
  std::int64_t stepsSkipped = 0;
  /// particleCache.memoryHits + particleCache.diskHits, and particleCache.misses.
  std::int64_t particleCacheHits = 0;
  std::int64_t particleCacheMisses = 0;
  ParticleCacheStats particleCache;
};

class ProgressiveBackend; // the back end's side (renderer/src/adaptive/progressive_backend.hpp)

/// Selects the CPU back end (CpuRenderer's kernels, oneTBB threads) for an AdaptiveRenderer.
struct CpuBackendOptions {
  int threads = 0; // worker threads, 0: all cores
};

/// The APBR controller: decides per frame (the policy, the refinement, playback) and drives a
/// back end's resident data and accumulation. Not thread-safe; its background threads (brick
/// prefetch, playback generation) touch only the BrickCache and the particle cache (thread-safe).
class AdaptiveRenderer {
public:
  /// On the GL back end: construct, call and destroy it on the thread where `context` is current.
  AdaptiveRenderer(GpuContext& context, GpuMemoryAccount& account, BrickCache& bricks,
                   const AdaptiveRendererSettings& settings = {});
  /// On the CPU back end: no GPU context; any thread, one call at a time. Its resident bricks,
  /// particle sets, meshes and accumulation are charged to `account` as on the GL back end.
  AdaptiveRenderer(const CpuBackendOptions& cpu, GpuMemoryAccount& account, BrickCache& bricks,
                   const AdaptiveRendererSettings& settings = {});
  /// On any back end that implements the progressive interface (renderer/README.md), used on
  /// the threads it requires.
  AdaptiveRenderer(std::unique_ptr<ProgressiveBackend> backend, BrickCache& bricks,
                   const AdaptiveRendererSettings& settings = {});
  ~AdaptiveRenderer();
  AdaptiveRenderer(const AdaptiveRenderer&) = delete;
  AdaptiveRenderer& operator=(const AdaptiveRenderer&) = delete;

  /// Renders (or, when refined and unchanged, returns again) the frame at time `now` (seconds,
  /// any monotonic clock, never decreasing). Always returns an image: a refused allocation falls
  /// back (O-PBR, the other method's data freed) and says so in stats.fallback; where nothing
  /// fits at all, the previous image (or the background) comes back with the reason. A frame
  /// that request.cancelled stopped returns an empty image (0 x 0) and stats.cancelled. Throws
  /// RequestError for an invalid request, DataError for unreadable bricks.
  Image frame(const AdaptiveFrameRequest& request, double now, AdaptiveFrameStats* stats = nullptr);

  /// Whether `step` could be drawn now for `request` (its layers, radius, Lr, seed) while
  /// playing without generating or reading anything: with I-PBR, once a playing frame chose it,
  /// its bricks in the host cache; else its O-PBR sets ready. What PlaybackClock::advance's
  /// `ready` asks.
  bool stepReady(const AdaptiveFrameRequest& request, std::int64_t step) const;

  const SwitchPolicy& policy() const;
  /// (field, brick) slots uploaded over the renderer's life: what the GPU brick LRU saves shows here.
  std::int64_t uploadedBricks() const;

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::renderer
