#pragma once
// The render worker (DESIGN.md 3): one thread that owns the GpuContext and one GpuRenderer per
// session, fed by at most one pending job per session (the newest request replaces an older one
// that has not started: the newest camera wins), served round-robin across sessions. The network
// threads only submit jobs and receive results through callbacks; they never wait on a render.
#include "apbr/protocol/errors.hpp"
#include "apbr/protocol/messages.hpp"
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/gpu_memory.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <atomic>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

namespace apbr::server {

/// An opened dataset: the store, its host brick cache and its meshes, shared by the session
/// that opened it and the jobs in flight (a job keeps it alive if the session opens another).
struct OpenDataset {
  OpenDataset(const std::filesystem::path& path, std::int64_t cacheBytes);
  renderer::ZarrStore store;
  renderer::BrickCache cache;
  std::vector<renderer::TriangleMesh> meshes;
};

struct RenderJob {
  std::shared_ptr<OpenDataset> dataset;
  std::int64_t step = 0;
  std::vector<renderer::FieldLayer> layers;
  renderer::Camera camera;
  renderer::GpuRenderSettings settings; // method and ensembles are set from mode, lr, ensembles
  int lr = 2;        // O-PBR particle sets
  int ensembles = 2; // I-PBR ensembles
  protocol::RenderMode mode = protocol::RenderMode::Auto;
  glm::dvec3 background{0.0};
  int jpegQuality = 75;
};

/// What the worker sends back: a JPEG frame, or the error that replaced it.
struct RenderResult {
  bool ok = false;
  protocol::ErrorCode errorCode = protocol::ErrorCode::Internal;
  std::string errorMessage;
  std::vector<unsigned char> jpeg;
  int width = 0;
  int height = 0;
  protocol::RenderMethod method = protocol::RenderMethod::Opbr;
  int ensembles = 0;
  double renderMs = 0.0;
  double encodeMs = 0.0;
  std::int64_t sessionUsedBytes = 0;     // the session's GPU memory after the render
  std::int64_t particleBytes = 0;
  std::int64_t brickBytes = 0;
  std::int64_t frustumDataBytes = 0;     // S_D as the auto rule estimated it
};

using RenderCallback = std::function<void(RenderResult)>; // called on the worker thread

/// Premultiplied float RGBA over an opaque background, to 8-bit RGB, as JPEG (turbojpeg).
/// Throws std::runtime_error with turbojpeg's message on failure.
std::vector<unsigned char> encodeJpeg(const renderer::Image& image, const glm::dvec3& background, int quality);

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

private:
  struct Slot {
    std::int64_t budgetBytes = 0;
    std::optional<RenderJob> job;
    RenderCallback done;
    bool removed = false;
  };
  struct SessionGpu {
    std::unique_ptr<renderer::GpuMemoryAccount> account;
    std::unique_ptr<renderer::GpuRenderer> renderer;
  };

  void run();
  RenderResult render(std::uint64_t session, SessionGpu& gpu, const RenderJob& job);

  renderer::GpuMemoryAccount account_; // the server's total; outlives every session account
  const std::size_t maxSlots_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::map<std::uint64_t, Slot> slots_; // at most maxSlots_, each with at most one job
  std::uint64_t lastServed_ = 0;        // round-robin: the next job comes from the next session id
  bool stopping_ = false;
  std::thread thread_;                  // last: starts after everything above exists
};

} // namespace apbr::server
