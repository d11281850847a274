#pragma once
// The render worker (DESIGN.md 3): one thread that owns the GpuContext and one AdaptiveRenderer
// per session, fed by at most one pending job per session (the newest request replaces an older
// one that has not started: the newest camera wins), served round-robin across sessions. The
// network threads only submit jobs and receive results through callbacks; they never wait on a
// render. The worker decides nothing about what to render: the session says which view, size,
// step and settings, the AdaptiveRenderer picks the method and the ensembles.
#include "apbr/protocol/errors.hpp"
#include "apbr/protocol/messages.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_memory.hpp"
#include "apbr/renderer/histogram.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <list>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

namespace apbr::server {

/// The histograms already computed from one open dataset, by field, step and bins: an LRU of
/// at most kMaxEntries (each at most kMaxHistogramBins counts, 32 KiB), so at most 8 MiB.
/// Thread-safe; a histogram is computed outside the lock, so a slow one blocks no reader.
class HistogramCache {
public:
  static constexpr std::size_t kMaxEntries = 256;
  struct Key {
    std::size_t field = 0;
    std::int64_t step = 0;
    int bins = 0;
    auto operator<=>(const Key&) const = default;
  };
  /// The cached histogram, or `compute()`'s (kept); `cached` says which.
  renderer::FieldHistogram get(const Key& key, const std::function<renderer::FieldHistogram()>& compute, bool& cached);

private:
  std::mutex mutex_;
  std::list<std::pair<Key, renderer::FieldHistogram>> entries_; // most recently used first
  std::map<Key, decltype(entries_)::iterator> index_;
};

/// An opened dataset: the store, its host brick cache and its meshes, shared by the session
/// that opened it and the jobs in flight (a job keeps it alive if the session opens another).
struct OpenDataset {
  OpenDataset(const std::filesystem::path& path, std::int64_t cacheBytes);
  renderer::ZarrStore store;
  renderer::BrickCache cache;
  std::vector<renderer::TriangleMesh> meshes;
  HistogramCache histograms;
};

/// How the session's AdaptiveRenderer refines; a change makes a new renderer (the old one's GPU
/// memory is freed first), which render messages do rarely.
struct RefinementKey {
  int movingEnsembles = 2; // I-PBR ensembles per frame while the view changes
  int targetEnsembles = 256;
  double targetRmse = 0.0; // 0: the ensemble target alone
  std::int64_t particleCacheBytes = 0;
  bool operator==(const RefinementKey&) const = default;
};

struct RenderJob {
  std::shared_ptr<OpenDataset> dataset;
  std::int64_t step = 0;
  std::vector<renderer::FieldLayer> layers;
  renderer::Camera camera;
  int width = 1; // of this frame: reduced while moving
  int height = 1;
  int fullWidth = 1;  // the session's full size: the O-PBR particle radius follows it, so
  int fullHeight = 1; // that moving and still frames share one particle set
  renderer::IpbrEstimator estimator = renderer::IpbrEstimator::Stochastic;
  int lr = 2; // O-PBR particle sets
  RefinementKey refinement;
  renderer::ModeRequest mode = renderer::ModeRequest::Auto;
  std::uint64_t sceneRevision = 0; // bumped by the session for render-setting changes
  std::uint32_t frameKey = 0;      // part of the RNG key, so successive frames differ
  bool playing = false;
  std::vector<std::int64_t> upcomingSteps;
  protocol::Codec codec = protocol::Codec::Jpeg;
  int jpegQuality = 75;
};

/// What the worker sends back: an encoded frame, "unchanged" (refined and nothing changed: no
/// image), or the error that replaced it.
struct RenderResult {
  bool ok = false;
  protocol::ErrorCode errorCode = protocol::ErrorCode::Internal;
  std::string errorMessage;
  bool unchanged = false;
  std::vector<unsigned char> image; // JPEG or PNG bytes, as `codec`
  protocol::Codec codec = protocol::Codec::Jpeg;
  int width = 0;
  int height = 0;
  protocol::RenderMethod method = protocol::RenderMethod::Opbr;
  renderer::AdaptiveFrameStats stats;
  double renderMs = 0.0;
  double encodeMs = 0.0;
};

using RenderCallback = std::function<void(RenderResult)>; // called on the worker thread

class RenderWorker {
public:
  /// `totalBudgetBytes` is the server account's limit; `maxSessions` bounds the job slots.
  RenderWorker(std::int64_t totalBudgetBytes, int maxSessions);
  ~RenderWorker(); // stops the thread; every session's GPU memory is freed first
  RenderWorker(const RenderWorker&) = delete;
  RenderWorker& operator=(const RenderWorker&) = delete;

  /// Registers a session with its budget (a child account of the server's). False when the
  /// slots are full.
  bool addSession(std::uint64_t session, std::int64_t budgetBytes);
  /// Drops the session's pending job and frees its GPU memory (on the worker thread, soon).
  void removeSession(std::uint64_t session);
  /// Replaces the session's pending job; `done` is called once for the job that runs, and never
  /// for one that was replaced or whose session was removed.
  void submit(std::uint64_t session, RenderJob job, RenderCallback done);
  /// Stops the thread after the job in progress; later calls do nothing.
  void stop();

  std::int64_t usedBytes() const { return account_.used(); }
  std::int64_t limitBytes() const { return account_.limit(); }
  /// The GL renderer string, once the context exists (empty before the first frame).
  std::string glRenderer() const;

private:
  struct Slot {
    std::int64_t budgetBytes = 0;
    std::optional<RenderJob> job;
    RenderCallback done;
    bool removed = false;
  };
  /// Declaration order is destruction order reversed: the renderer (its GPU objects) goes
  /// first, then the account that checks everything was released, then the dataset whose
  /// brick cache the renderer read.
  struct SessionGpu {
    std::shared_ptr<OpenDataset> dataset;
    RefinementKey refinement;
    std::unique_ptr<renderer::GpuMemoryAccount> account;
    std::unique_ptr<renderer::AdaptiveRenderer> renderer;
  };

  void run();
  RenderResult render(SessionGpu& gpu, const RenderJob& job);

  renderer::GpuMemoryAccount account_; // the server's total; outlives every session account
  const std::size_t maxSlots_;
  const std::chrono::steady_clock::time_point epoch_ = std::chrono::steady_clock::now();
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::map<std::uint64_t, Slot> slots_; // at most maxSlots_, each with at most one job
  std::uint64_t lastServed_ = 0;        // round-robin: the next job comes from the next session id
  bool stopping_ = false;
  std::string glRenderer_;
  std::thread thread_; // last: starts after everything above exists
};

} // namespace apbr::server
