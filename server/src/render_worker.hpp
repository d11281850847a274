#pragma once
// The render worker (DESIGN.md 3): one thread that owns the back end (the GL one's GpuContext, or
// none for the CPU back end, chosen once at start by renderer::contextForBackend) and one AdaptiveRenderer
// per session, fed by at most one pending job per session (the newest request replaces an older
// one that has not started: the newest camera wins), served round-robin across sessions. The
// network threads only submit jobs and receive results through callbacks; they never wait on a
// render. The worker decides nothing about what to render: the session says which view, size,
// step and settings, the AdaptiveRenderer picks the method and the ensembles.
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/backend_choice.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_memory.hpp"
#include "render_service.hpp"

#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <vector>

namespace apbr::server {

class RenderWorker final : public RenderService {
public:
  /// `totalBudgetBytes` is the server account's limit; `maxSessions` bounds the job slots.
  /// `backend` and `gpu` pick the back end (renderer/backend_choice.hpp), resolved on the worker
  /// thread when it starts: the CPU back end needs no GL context at all.
  RenderWorker(std::int64_t totalBudgetBytes, int maxSessions,
               renderer::BackendChoice backend = renderer::BackendChoice::Auto,
               renderer::GpuPreference gpu = renderer::GpuPreference::Any);
  ~RenderWorker(); // stops the thread; every session's GPU memory is freed first
  RenderWorker(const RenderWorker&) = delete;
  RenderWorker& operator=(const RenderWorker&) = delete;

  /// Registers a session with its budget (a child account of the server's). False when the
  /// slots are full.
  bool addSession(std::uint64_t session, std::int64_t budgetBytes) override;
  /// Drops the session's pending job and frees its GPU memory (on the worker thread, soon).
  void removeSession(std::uint64_t session) override;
  void submit(std::uint64_t session, RenderJob job, RenderCallback done) override;
  /// Stops the thread after the job in progress; later calls do nothing.
  void stop();

  std::int64_t usedBytes() const override { return account_.used(); }
  std::int64_t limitBytes() const override { return account_.limit(); }
  /// The GL renderer string, once the context exists (empty before the first frame).
  std::string glRenderer() const;
  /// "gl" or "cpu" once the worker has resolved its back end, empty before (or when GL failed).
  std::string backendName() const override;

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

  /// What the worker takes from the slots in one round.
  struct Taken {
    std::uint64_t session = 0;
    std::optional<RenderJob> job;
    RenderCallback done;
    std::int64_t budget = 0;
    std::vector<std::uint64_t> removed; // sessions whose GPU memory is to be freed
    bool stop = false;
  };

  void run();
  /// Waits for a job, a removal or stop; the job is the next session's after the last served.
  Taken take();
  /// Resolves the back end once (a GL context, or none for the CPU back end); throws, with the
  /// reason, when the GL back end was asked for and no context can be made.
  void resolveBackend();
  /// Makes the session's renderer when it has none or its dataset or refinement changed.
  void prepare(SessionGpu& gpu, std::uint64_t session, std::int64_t budget, const RenderJob& job);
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
  std::string backendName_;
  const renderer::BackendChoice backendChoice_;
  const renderer::GpuPreference gpuPreference_;
  // The worker thread's only: the context (after the sessions' renderers, which it outlives),
  // null on the CPU back end.
  bool backendResolved_ = false;
  std::unique_ptr<renderer::GpuContext> context_;
  std::string contextError_;
  std::thread thread_; // last: starts after everything above exists
};

} // namespace apbr::server
