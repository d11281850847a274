#pragma once
// APBR's frame loop (DESIGN.md 2, APBR; issue 4): per frame the visible occupied bricks and S_D,
// S_GPU, the switch policy's decision, and one progressive-refinement step rendered with the
// method in use. Switching to I-PBR never freezes the view: O-PBR frames keep coming while the
// visible bricks stream disk -> host on a background thread (BrickPrefetcher) and host -> GPU in
// bounded chunks per frame on the GL thread. Switching back is immediate while the particle sets
// are still resident; each method's data is released only when the budget needs the room.
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_memory.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/mesh.hpp"

#include <cstdint>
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
  void validate() const; // throws RequestError naming the bad setting
};

/// One frame's request. `render` gives the image size, sample step, shading, estimator, seed and
/// particle settings; its `method` and `ensembles` are decided here (the policy and the
/// refinement), except that `render.ensembles` is Lr, the O-PBR particle sets (O-PBR refines up
/// to Lr sets, each drawn once). The accumulation restarts when the camera, size, step, method,
/// the layers' TFs or `sceneRevision` change: bump it for a mesh or setting change.
struct AdaptiveFrameRequest {
  Camera camera;
  std::int64_t step = 0;
  std::vector<FieldLayer> layers;
  std::vector<TriangleMesh> meshes;
  GpuRenderSettings render;
  ModeRequest mode = ModeRequest::Auto;
  std::uint64_t sceneRevision = 0;
};

struct AdaptiveFrameStats {
  GpuMethod method = GpuMethod::Opbr;  // what rendered this frame's image
  bool unchanged = false;              // refinement done and nothing changed: no work, same image
  int ensemblesThisFrame = 0;
  int ensembles = 0;                   // accumulated in the image
  bool refined = false;                // the refinement target is reached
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
  std::optional<GpuMethod> preparing;  // a switch in progress
  std::int64_t switchCount = 0;
  std::optional<SwitchRecord> lastSwitch; // the newest record (pending, completed, cancelled or failed)
  /// Why the frame did not do what the policy wanted (a refused upload, a fallback), empty if none.
  std::string fallback;
  BrickCacheStats cache;
  double seconds = 0.0;
};

/// Drives the GL passes: construct, call and destroy it on the thread where `context` is
/// current. Not thread-safe; its prefetch thread touches only the BrickCache (thread-safe).
class AdaptiveRenderer {
public:
  AdaptiveRenderer(GpuContext& context, GpuMemoryAccount& account, BrickCache& bricks,
                   const AdaptiveRendererSettings& settings = {});
  ~AdaptiveRenderer();
  AdaptiveRenderer(const AdaptiveRenderer&) = delete;
  AdaptiveRenderer& operator=(const AdaptiveRenderer&) = delete;

  /// Renders (or, when refined and unchanged, returns again) the frame at time `now` (seconds,
  /// any monotonic clock, never decreasing). Always returns an image: a refused allocation falls
  /// back (O-PBR, the other method's data freed) and says so in stats.fallback; where nothing
  /// fits at all, the previous image (or the background) comes back with the reason. Throws
  /// RequestError for an invalid request, DataError for unreadable bricks.
  Image frame(const AdaptiveFrameRequest& request, double now, AdaptiveFrameStats* stats = nullptr);

  const SwitchPolicy& policy() const;
  /// (field, brick) slots uploaded over the renderer's life: what the GPU brick LRU saves shows here.
  std::int64_t uploadedBricks() const;

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::renderer
