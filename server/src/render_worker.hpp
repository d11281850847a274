#pragma once
// The render workers (DESIGN.md 3): they own the back end (the GL one's GpuContext, or none for
// the CPU back end, chosen once at start by renderer::contextForBackend) and one AdaptiveRenderer
// per session, fed by at most one pending job per session (the newest request replaces an older
// one that has not started: the newest camera wins). The network threads only submit jobs and
// receive results through callbacks; they never wait on a render. The workers decide nothing
// about what to render: the session says which view, size, step and settings, the
// AdaptiveRenderer picks the method and the ensembles.
//
// Fairness (issue 16). A frame is cut into slices by the back end (image tiles, or with the CPU
// turn strips of tile rows, and particle sets on the CPU; ensembles and I-PBR slices of rows on
// GL); between slices the frame asks
// whether it is cancelled, so a newer request of the same session (cancel(), or a submit while
// it renders) stops the rest of the old frame at the next slice. Across sessions:
// - CPU back end, by default: several workers, each rendering one session at a time on the
//   shared oneTBB pool, so a session never waits behind another's frame while workers are free:
//   the cores are shared by the frames in progress tile by tile, equally, whatever the shares.
// - CPU back end with the CPU turn (config key cpu_turn): the same workers take turns on the
//   pool as GL frames take turns on the context (the turn below, without EGL): the frame holding
//   it has the whole pool for its slice, and at each slice boundary (between I-PBR strips of
//   tile rows sized to the slice deadline by their measured time, and between O-PBR particle
//   sets and their projection, on the frame's own thread) hands it to the waiting session with
//   the least pass, so sessions are served pool time in proportion to their shares. A slice
//   the deadline does not cut: one particle set's generation, one batch's projection. The turn
//   covers the frame's render, not its encoding, which runs beside the next holder's slice.
//   Not the default: see server/README.md (cpu_turn) and bench/RESULTS.md ("CPU turn").
//   Why workers that wait, not one that switches sessions: a frame's state lives on its call
//   stack (the controller, the back end), so pausing it needs a thread per frame.
// - GL back end: one context, shared by the workers (as many as on the CPU back end) through
//   the GL turn: a worker issues GL commands only while it holds the turn, with the context
//   current on its thread. A frame takes the turn before its first GL command and gives it up
//   at each slice boundary the renderer reports (AdaptiveFrameRequest::betweenSlices: between
//   ensembles, and between I-PBR strips of rows sized by their measured time to the slice
//   deadline, config key slice_deadline_ms) when another frame waits, and
//   at its end, before the CPU encodes its image. So a session waits at most one slice of
//   another's frame per session ahead of it, not the whole frame. The context is released by
//   the thread that gives the turn up and made current by the one that takes it; one context's
//   commands stay in the order they were issued. A slice is GL work issued, which llvmpipe
//   runs before the call returns; on a hardware GPU the commands may still run after the hand-
//   over, in order; an I-PBR strip is waited for before its boundary (IpbrPass), so there the
//   turn bounds the device's execution too (untested on a hardware GPU).
//   A frame's state stays on its worker's stack while it waits: that is why the GL back end has
//   several workers, not one that switches frames.
// Which session goes next, when sessions outnumber free workers and (GL) when several wait for
// the turn: the one with the least pass (stride scheduling: its pass grows by its frame's time,
// on GL by the time it held the turn, divided by the session's share, config key render_shares,
// default 1), so sessions are served time in proportion to their shares, and a session that asks
// for heavy frames gets its share of time, not more frames' worth of it. A session without a job
// for longer than kRejoinAfterSeconds rejoins at the current pass (time it did not use is not
// saved up); a shorter pause, between its own frames (encoding, the next request), keeps its
// pass. Waiting for the turn, GPU memory to be freed goes first, then a frame already cancelled
// (it only unwinds), then the least pass. The passes decide at the boundaries inside frames: at
// a frame's end the turn goes to whoever waits, and the session whose frame ended is not waiting
// then (it encodes, then asks again), so frames shorter than one slice take the turn in turn
// whatever the shares (on either back end); the shares hold for frames of several slices.
// On the CPU back end without the CPU turn the share orders only the sessions waiting for a
// worker: frames running at once share the cores tile by tile, equally.
//
// Failures stay with their request: a frame larger than the session's budget admits
// (bridge/image_budget.hpp) is refused with budget_exceeded before it renders, an allocation
// that fails while a job is taken answers that job with `internal`, and a worker thread that
// cannot be started leaves the others serving; no exception leaves a worker thread.
#include "apbr/bridge/image_budget.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/backend_choice.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_memory.hpp"
#include "render_service.hpp"

#include <atomic>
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
  /// `workers`: threads rendering at once (0: one per session up to kMaxAutomaticWorkers; config
  /// key render_workers); on the GL back end they take turns on its one context slice by slice.
  /// `sliceSeconds`: the turn's slice deadline (AdaptiveRendererSettings::sliceSeconds).
  /// `cpuTurn`: on the CPU back end, frames take turns on the thread pool slice by slice (the
  /// CPU turn) instead of sharing it at once; GL always takes turns.
  RenderWorker(std::int64_t totalBudgetBytes, int maxSessions,
               renderer::BackendChoice backend = renderer::BackendChoice::Auto,
               renderer::GpuPreference gpu = renderer::GpuPreference::Any, int workers = 0,
               double sliceSeconds = kDefaultSliceSeconds, bool cpuTurn = false);
  ~RenderWorker(); // stops the threads; every session's GPU memory is freed first

  /// Bound of the automatic worker count: each worker is a thread (mostly asleep) and a frame in
  /// progress; beyond this, sessions wait their turn (stride scheduling above).
  static constexpr int kMaxAutomaticWorkers = 8;
  /// The slice deadline's default (config slice_deadline_ms 50): a session waits about this long
  /// per session ahead of it for the turn, and the hand-overs cost a context switch each (about
  /// 0.1 ms on llvmpipe; on the CPU a strip's barrier, the pool waiting for its slowest tile), so
  /// 50 ms keeps them well under 1% while the wait stays below what a user notices as a stall.
  static constexpr double kDefaultSliceSeconds = 0.05;
  /// A session without a job for longer than this rejoins at the current pass (above).
  static constexpr double kRejoinAfterSeconds = 0.5;
  RenderWorker(const RenderWorker&) = delete;
  RenderWorker& operator=(const RenderWorker&) = delete;

  /// Registers a session with its budget (a child account of the server's) and its share of the
  /// render time (> 0). False when the slots are full.
  bool addSession(std::uint64_t session, std::int64_t budgetBytes, double share) override;
  /// The session's share and the render time it was served (on GL: the time it held the turn).
  std::optional<SessionService> served(std::uint64_t session) const override;
  /// The slices held on the turn so far (none on the CPU back end without the CPU turn).
  SliceTimes sliceTimes() const override;
  /// Drops the session's pending job and frees its GPU memory (on the worker thread, soon).
  void removeSession(std::uint64_t session) override;
  /// Replaces the pending job (a job of the session rendering now goes on).
  void submit(std::uint64_t session, RenderJob job, RenderCallback done) override;
  /// Cancels the session's job rendering now (it stops at its next slice) and the one waiting
  /// (answered `cancelled` when a worker takes it, without rendering).
  void cancel(std::uint64_t session) override;
  /// Cancels the jobs in progress and stops the threads; later calls do nothing.
  void stop();

  std::int64_t usedBytes() const override { return account_.used(); }
  std::int64_t limitBytes() const override { return account_.limit(); }
  /// The GL renderer string, once the context exists (empty before the first frame).
  std::string glRenderer() const;
  /// "gl" or "cpu" once the worker has resolved its back end, empty before (or when GL failed).
  std::string backendName() const override;
  /// The back end once resolved (none before, or when GL failed).
  std::optional<bridge::BackEnd> backEnd() const override;

private:
  /// Declaration order is destruction order reversed: the renderer (its GPU objects) goes
  /// first, then the account that checks everything was released, then the dataset whose
  /// brick cache the renderer read.
  struct SessionGpu {
    /// Seconds this session's frames waited for the turn inside the renderer: taken off the
    /// renderer's work clock, so its cost model learns the frames' own time, not the others'.
    /// Only the worker rendering the session touches it; atomic as the clock may be read from
    /// the renderer's threads.
    std::atomic<double> turnWaitSeconds{0.0};
    std::shared_ptr<OpenDataset> dataset;
    RefinementKey refinement;
    std::unique_ptr<renderer::GpuMemoryAccount> account;
    std::unique_ptr<renderer::AdaptiveRenderer> renderer;
  };
  using CancelToken = std::shared_ptr<std::atomic<bool>>;
  struct Slot {
    std::int64_t budgetBytes = 0;
    double share = 1.0;
    double pass = 0.0;          // render seconds served over the share (stride scheduling)
    double servedSeconds = 0.0; // render seconds served
    std::chrono::steady_clock::time_point idleSince; // when it last had neither a job nor a frame
    std::optional<RenderJob> job;
    RenderCallback done;
    bool removed = false;
    /// A worker renders this session now: only that worker touches `gpu`, and the token is the
    /// running job's.
    bool busy = false;
    CancelToken cancel;
    CancelToken queuedCancel; // the waiting job's, which becomes `cancel` when it is taken
    std::unique_ptr<SessionGpu> gpu; // made by the first job; freed on a worker thread
  };

  /// What a worker takes from the slots in one round.
  struct Taken {
    std::uint64_t session = 0;
    std::optional<RenderJob> job;
    RenderCallback done;
    std::int64_t budget = 0;
    SessionGpu* gpu = nullptr; // the slot's, while it is busy
    CancelToken cancel;
    std::vector<std::unique_ptr<SessionGpu>> removed; // sessions whose GPU memory is to be freed
    bool stop = false;
    /// The job could not be taken (an allocation failed): answered with this, not rendered.
    std::optional<std::string> failure;
  };

  /// One request for the turn, on its worker's stack while it waits (at most one a worker).
  struct TurnWaiter {
    std::uint64_t session = 0;
    bool housekeeping = false; // freeing GPU memory, for no session's frame
    std::uint64_t order = 0;   // arrival: ties of pass go first come, first served
  };
  /// Frames take turns (the GL turn, or the CPU turn): read once the back end is resolved.
  bool turnShared() const { return context_ != nullptr || cpuTurn_; }
  /// Whether this waiter takes the turn: freeing memory needs it on GL only (the context).
  bool takesTurn(bool housekeeping) const { return context_ != nullptr || (cpuTurn_ && !housekeeping); }
  /// Takes the turn (a no-op where takesTurn says so): waits, with no timeout, until the turn is
  /// free and this waiter is the one next() picks. The bound: the holder gives it up at its next
  /// slice boundary (an I-PBR strip of about the slice deadline, an ensemble's mesh pass or
  /// O-PBR projection, on the CPU turn also an O-PBR set's generation) or its frame's end, and every holder's pass
  /// grows by the time it held the turn over its share while this waiter's does not, so it is
  /// passed over a bounded number of times (more where the others' shares outweigh its own)
  /// before its pass is the least. Then makes the context (if any) current on this thread.
  void acquireTurn(std::uint64_t session, bool housekeeping);
  /// Releases the context on this thread and gives the turn up: the time held counts into the
  /// session's pass.
  void releaseTurn(std::uint64_t session, bool housekeeping);
  /// A slice boundary of a frame holding the turn: hands it over when another waits, else keeps
  /// it. Returns the seconds this frame waited.
  double yieldTurn(std::uint64_t session);
  /// The waiter that gets the turn next (mutex_ held): housekeeping, then a cancelled frame,
  /// then the least pass, then the earliest. Null when none waits.
  const TurnWaiter* nextTurn() const;
  /// The time held since the turn was taken or last charged (one slice), into the session's pass
  /// and the slice figures (mutex_ held).
  void chargeTurn(std::uint64_t session);
  /// Render seconds served into the slot's pass and total (mutex_ held).
  static void addService(Slot& slot, double seconds);
  /// The turn given up (mutex_ held): granted to next(), or free when no one waits.
  void passTurn();
  /// Waits (mutex_ held by `lock`) until `me`, in turnWaiters_, is granted the turn, or takes it
  /// when it is free.
  void waitForTurn(std::unique_lock<std::mutex>& lock, const TurnWaiter& me);
  /// The turn held for a scope (nothing where takesTurn says so).
  class TurnScope;
  /// Runs `free` (which drops sessions' GPU objects and does not throw) with the turn held
  /// (housekeeping), or without it when the context cannot be made current; never throws.
  template <typename Free>
  void freeWithTurn(Free&& free) noexcept;

  void run();
  /// One worker's loop: take, render, answer, until stop.
  void serve();
  /// Waits for a job of a session no other worker holds, a removal or stop; the job is the
  /// waiting session's with the least pass. Every allocation comes before the slots change, so
  /// one that throws leaves them as they were; the job is then handed back with `failure`.
  Taken take();
  /// The back end's refusal of a frame larger than the session's budget admits, if it is one.
  std::optional<RenderResult> refuseOversized(const Taken& taken) const;
  /// The job is done: the slot is free again, its pass advanced; the GPU memory of a session
  /// removed meanwhile comes back to be freed. False when the session is gone (no callback).
  bool finish(const Taken& taken, double renderSeconds, std::unique_ptr<SessionGpu>& removed);
  /// Resolves the back end once (a GL context, or none for the CPU back end); throws, with the
  /// reason, when the GL back end was asked for and no context can be made.
  void resolveBackend();
  /// Makes the session's renderer when it has none or its dataset or refinement changed.
  void prepare(SessionGpu& gpu, std::uint64_t session, std::int64_t budget, const RenderJob& job);
  /// Renders with the turn held (GL, or the CPU turn) and gives it up before encoding the image.
  RenderResult render(SessionGpu& gpu, std::uint64_t session, const RenderJob& job, const CancelToken& cancel,
                      TurnScope& turn);

  renderer::GpuMemoryAccount account_; // the server's total; outlives every session account
  const std::size_t maxSlots_;
  const std::chrono::steady_clock::time_point epoch_ = std::chrono::steady_clock::now();
  const int requestedWorkers_;
  const double sliceSeconds_;
  const bool cpuTurn_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::map<std::uint64_t, Slot> slots_; // at most maxSlots_, each with at most one job
  double virtualTime_ = 0.0;            // the pass of the job taken last: where idle sessions rejoin
  // The turn (GL or CPU): held by at most one worker; waiters on their workers' stacks (at most one each).
  std::condition_variable turnWake_;
  bool turnHeld_ = false;                 // held, or granted to turnGranted_ which has not woken yet
  const TurnWaiter* turnGranted_ = nullptr; // the waiter passTurn() chose, until it wakes
  std::chrono::steady_clock::time_point turnCharged_; // when the holder's time was last charged
  std::vector<const TurnWaiter*> turnWaiters_;
  std::uint64_t turnArrivals_ = 0;
  SliceTimes slices_; // the slices held on the turn, charged by chargeTurn
  bool stopping_ = false;
  std::string glRenderer_;
  std::string backendName_;
  const renderer::BackendChoice backendChoice_;
  const renderer::GpuPreference gpuPreference_;
  // Set by the first worker before the others start: the context (after the sessions'
  // renderers, which it outlives), null on the CPU back end; used under the GL turn only.
  bool backendResolved_ = false;
  std::unique_ptr<renderer::GpuContext> context_;
  std::string contextError_;
  std::vector<std::thread> helpers_; // the workers after the first, started by run()
  std::thread thread_;               // last: starts after everything above exists
};

} // namespace apbr::server
