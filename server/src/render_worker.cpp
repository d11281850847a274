#include "render_worker.hpp"

#include "apbr/bridge/errors.hpp"
#include "apbr/bridge/render.hpp"
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/server/frame_encoding.hpp"

#include <algorithm>
#include <exception>
#include <chrono>
#include <cmath>
#include <spdlog/spdlog.h>
#include <stdexcept>

namespace apbr::server {

namespace {

double millisecondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
}

} // namespace

RenderWorker::RenderWorker(std::int64_t totalBudgetBytes, int maxSessions, renderer::BackendChoice backend,
                           renderer::GpuPreference gpu, int workers, double sliceSeconds, bool cpuTurn)
    : account_("server", totalBudgetBytes), maxSlots_(static_cast<std::size_t>(maxSessions)),
      requestedWorkers_(workers), sliceSeconds_(sliceSeconds), cpuTurn_(cpuTurn), backendChoice_(backend),
      gpuPreference_(gpu),
      thread_([this] { run(); }) {}

RenderWorker::~RenderWorker() { stop(); }

void RenderWorker::stop() {
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
    for (auto& [id, slot] : slots_)
      if (slot.cancel) slot.cancel->store(true); // frames in progress stop at their next slice
  }
  wake_.notify_all();
  if (thread_.joinable()) thread_.join();
}

std::string RenderWorker::glRenderer() const {
  std::lock_guard lock(mutex_);
  return glRenderer_;
}

std::string RenderWorker::backendName() const {
  std::lock_guard lock(mutex_);
  return backendName_;
}

std::optional<bridge::BackEnd> RenderWorker::backEnd() const {
  std::lock_guard lock(mutex_);
  if (backendName_.empty()) return std::nullopt;
  return backendName_ == "gl" ? bridge::BackEnd::Gl : bridge::BackEnd::Cpu;
}

bool RenderWorker::addSession(std::uint64_t session, std::int64_t budgetBytes, double share) {
  if (!(share > 0.0) || !std::isfinite(share)) throw std::invalid_argument("render worker: a session's share must be > 0");
  std::lock_guard lock(mutex_);
  std::size_t live = 0;
  for (const auto& [id, slot] : slots_) live += slot.removed ? 0 : 1;
  if (stopping_ || live >= maxSlots_ || slots_.count(session)) return false;
  Slot& slot = slots_[session];
  slot.budgetBytes = budgetBytes;
  slot.share = share;
  slot.pass = virtualTime_;
  slot.idleSince = std::chrono::steady_clock::now();
  return true;
}

std::optional<SessionService> RenderWorker::served(std::uint64_t session) const {
  std::lock_guard lock(mutex_);
  const auto it = slots_.find(session);
  if (it == slots_.end() || it->second.removed) return std::nullopt;
  return SessionService{it->second.share, it->second.servedSeconds};
}

SliceTimes RenderWorker::sliceTimes() const {
  std::lock_guard lock(mutex_);
  SliceTimes times = slices_;
  times.deadlineSeconds = turnShared() ? sliceSeconds_ : 0.0;
  return times;
}

void RenderWorker::addService(Slot& slot, double seconds) {
  slot.servedSeconds += seconds;
  slot.pass += seconds / slot.share;
}

void RenderWorker::removeSession(std::uint64_t session) {
  {
    std::lock_guard lock(mutex_);
    auto it = slots_.find(session);
    if (it == slots_.end()) return;
    it->second.removed = true;
    it->second.job.reset();
    it->second.done = nullptr;
    if (it->second.cancel) it->second.cancel->store(true); // its frame is answered to no one
  }
  wake_.notify_all();
}

void RenderWorker::submit(std::uint64_t session, RenderJob job, RenderCallback done) {
  // Made before the slot changes: if it cannot be, the caller's dispatcher answers the request
  // and the slot keeps its old job whole.
  auto token = std::make_shared<std::atomic<bool>>(false);
  {
    std::lock_guard lock(mutex_);
    auto it = slots_.find(session);
    if (stopping_ || it == slots_.end() || it->second.removed) return;
    Slot& slot = it->second;
    // A session idle until now rejoins at the current pass: time it did not use is not saved up.
    // A pause between its own frames (encoding, the next request) keeps its pass: otherwise a
    // session whose next request comes after its frame ends would lose its lag at every frame,
    // and with it the part of its share beyond taking turns frame by frame.
    const auto now = std::chrono::steady_clock::now();
    if (!slot.job && !slot.busy && std::chrono::duration<double>(now - slot.idleSince).count() > kRejoinAfterSeconds)
      slot.pass = std::max(slot.pass, virtualTime_);
    slot.job = std::move(job); // replaces a job not started yet: the newest request wins
    slot.done = std::move(done);
    // The job rendering now goes on: the session says when it can no longer answer (cancel).
    slot.queuedCancel = std::move(token);
  }
  wake_.notify_all();
}

void RenderWorker::cancel(std::uint64_t session) {
  std::lock_guard lock(mutex_);
  auto it = slots_.find(session);
  if (it == slots_.end()) return;
  if (it->second.cancel) it->second.cancel->store(true);
  if (it->second.queuedCancel) it->second.queuedCancel->store(true); // answered cancelled when taken
}

RenderWorker::Taken RenderWorker::take() {
  Taken taken;
  std::unique_lock lock(mutex_);
  // No timeout: every state change (job, removal, stop, a job finished) notifies.
  wake_.wait(lock, [&] {
    if (stopping_) return true;
    for (const auto& [id, slot] : slots_)
      if (!slot.busy && (slot.removed || slot.job)) return true;
    return false;
  });
  // Allocations first (they may throw), then the changes, which cannot.
  std::size_t removals = 0;
  for (const auto& [id, slot] : slots_) removals += slot.removed && !slot.busy && slot.gpu ? 1 : 0;
  taken.removed.reserve(removals);
  for (auto it = slots_.begin(); it != slots_.end();) {
    if (it->second.removed && !it->second.busy) {
      if (it->second.gpu) taken.removed.push_back(std::move(it->second.gpu));
      it = slots_.erase(it);
    } else {
      ++it;
    }
  }
  taken.stop = stopping_;
  if (taken.stop) return taken;
  // The waiting session with the least pass; ties to the lower id, so equal ones alternate.
  Slot* pick = nullptr;
  for (auto& [id, slot] : slots_) {
    if (slot.busy || !slot.job || (pick && slot.pass >= pick->pass)) continue;
    pick = &slot;
    taken.session = id;
  }
  if (!pick) return taken;
  std::unique_ptr<SessionGpu> gpu;
  CancelToken cancel = pick->queuedCancel;
  try {
    if (!pick->gpu) gpu = std::make_unique<SessionGpu>();
    if (!cancel) cancel = std::make_shared<std::atomic<bool>>(false);
  } catch (const std::exception& e) {
    // Nothing changed yet: the job leaves its slot unrendered, answered with the reason.
    taken.failure = std::string("render worker: out of memory taking the frame: ") + e.what();
  }
  taken.job = std::move(pick->job);
  pick->job.reset();
  taken.done = std::move(pick->done);
  pick->done = nullptr;
  pick->queuedCancel.reset();
  if (taken.failure) return taken; // the slot stays free; its next job may fare better
  taken.budget = pick->budgetBytes;
  if (gpu) pick->gpu = std::move(gpu);
  taken.gpu = pick->gpu.get();
  pick->busy = true;
  pick->cancel = std::move(cancel);
  taken.cancel = pick->cancel;
  virtualTime_ = std::max(virtualTime_, pick->pass);
  return taken;
}

bool RenderWorker::finish(const Taken& taken, double renderSeconds, std::unique_ptr<SessionGpu>& removed) {
  bool answered = false;
  {
    std::lock_guard lock(mutex_);
    auto it = slots_.find(taken.session);
    if (it != slots_.end()) {
      Slot& slot = it->second;
      slot.busy = false;
      slot.cancel.reset();
      addService(slot, renderSeconds);
      slot.idleSince = std::chrono::steady_clock::now();
      if (slot.removed) {
        // A session removed while its job ran gets no result; its GPU memory goes now.
        removed = std::move(slot.gpu);
        slots_.erase(it);
      } else {
        answered = true;
      }
    }
  }
  wake_.notify_all(); // the slot is free: its next job, or its removal, may go on
  return answered;
}

class RenderWorker::TurnScope {
public:
  TurnScope(RenderWorker& worker, std::uint64_t session, bool housekeeping)
      : worker_(worker), session_(session), housekeeping_(housekeeping) {
    worker_.acquireTurn(session_, housekeeping_);
    held_ = true;
  }
  ~TurnScope() { release(); }
  TurnScope(const TurnScope&) = delete;
  TurnScope& operator=(const TurnScope&) = delete;
  /// Gives the turn up before the scope ends (the CPU's part of a frame needs no context).
  void release() {
    if (!held_) return;
    held_ = false;
    worker_.releaseTurn(session_, housekeeping_);
  }
  /// Takes the turn again after release() (waiting as any waiter does); the seconds waited.
  double reacquire() {
    if (held_) return 0.0;
    const auto start = std::chrono::steady_clock::now();
    worker_.acquireTurn(session_, housekeeping_);
    held_ = true;
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  }

private:
  RenderWorker& worker_;
  std::uint64_t session_;
  bool housekeeping_;
  bool held_ = false;
};

const RenderWorker::TurnWaiter* RenderWorker::nextTurn() const {
  const TurnWaiter* best = nullptr;
  int bestRank = 0;
  double bestPass = 0.0;
  for (const TurnWaiter* waiter : turnWaiters_) {
    int rank = 2;
    double pass = 0.0;
    if (waiter->housekeeping) {
      rank = 0;
    } else if (auto it = slots_.find(waiter->session); it != slots_.end()) {
      const Slot& slot = it->second;
      rank = slot.cancel && slot.cancel->load() ? 1 : 2;
      pass = slot.pass;
    }
    const bool better = !best || rank < bestRank || (rank == bestRank && pass < bestPass) ||
                        (rank == bestRank && pass == bestPass && waiter->order < best->order);
    if (better) {
      best = waiter;
      bestRank = rank;
      bestPass = pass;
    }
  }
  return best;
}

void RenderWorker::chargeTurn(std::uint64_t session) {
  const auto now = std::chrono::steady_clock::now();
  const double held = std::chrono::duration<double>(now - turnCharged_).count();
  if (auto it = slots_.find(session); it != slots_.end()) addService(it->second, held);
  slices_.add(held);
  turnCharged_ = now;
}

void RenderWorker::passTurn() {
  // Chosen once, here: who is next depends on passes and cancellations that change without a
  // notification, so a waiter is woken by its grant, not by re-ranking the others.
  turnGranted_ = nextTurn();
  turnHeld_ = turnGranted_ != nullptr; // held for the grantee until it wakes
  if (turnGranted_) turnWake_.notify_all();
}

void RenderWorker::waitForTurn(std::unique_lock<std::mutex>& lock, const TurnWaiter& me) {
  if (turnHeld_) {
    // The bound of this wait is acquireTurn's (render_worker.hpp); every grant notifies.
    turnWake_.wait(lock, [&] { return turnGranted_ == &me; });
    turnGranted_ = nullptr;
  }
  // Free and not granted: no one waits (a release with waiters grants), so this one takes it.
  turnWaiters_.erase(std::find(turnWaiters_.begin(), turnWaiters_.end(), &me));
  turnHeld_ = true;
  turnCharged_ = std::chrono::steady_clock::now();
  if (auto it = slots_.find(me.session); !me.housekeeping && it != slots_.end())
    virtualTime_ = std::max(virtualTime_, it->second.pass);
}

void RenderWorker::acquireTurn(std::uint64_t session, bool housekeeping) {
  if (!takesTurn(housekeeping)) return;
  {
    std::unique_lock lock(mutex_);
    const TurnWaiter me{session, housekeeping, turnArrivals_++};
    turnWaiters_.push_back(&me); // reserved by run() for every worker: cannot throw
    waitForTurn(lock, me);
  }
  try {
    if (context_) context_->makeCurrent();
  } catch (...) {
    // No scope holds the turn yet: pass it on here, or no one ever gets it again.
    std::lock_guard lock(mutex_);
    passTurn();
    throw;
  }
}

void RenderWorker::releaseTurn(std::uint64_t session, bool housekeeping) {
  if (!takesTurn(housekeeping)) return;
  if (context_) context_->releaseCurrent(); // flushes: the next holder's commands come after these
  std::lock_guard lock(mutex_);
  if (!housekeeping) chargeTurn(session);
  passTurn();
}

double RenderWorker::yieldTurn(std::uint64_t session) {
  if (!takesTurn(false)) return 0.0;
  std::unique_lock lock(mutex_);
  if (turnWaiters_.empty()) {
    chargeTurn(session);
    return 0.0; // no one waits: no hand-over, no context switch
  }
  // Another waits: the slice's commands run on the device before the slice is charged and
  // handed over, so on a GPU that queues them the turn bounds execution, not only issue (an
  // I-PBR strip has been waited for already; untested on a hardware GPU). The CPU's slice has
  // run when the back end calls this: its parallel loop has returned.
  if (context_) {
    lock.unlock();
    context_->finish();
    lock.lock();
  }
  chargeTurn(session);
  const TurnWaiter me{session, false, turnArrivals_++};
  turnWaiters_.push_back(&me);
  if (nextTurn() == &me) {
    // Still the least pass: this frame goes on with the turn it holds.
    turnWaiters_.pop_back();
    return 0.0;
  }
  const auto start = std::chrono::steady_clock::now();
  if (context_) {
    lock.unlock();
    context_->releaseCurrent(); // still held: no one takes it before it is released here
    lock.lock();
  }
  passTurn(); // to another waiter, or back to this one if it has become the next meanwhile
  waitForTurn(lock, me);
  lock.unlock();
  if (context_) context_->makeCurrent(); // if it throws, the frame's scope still holds the turn and passes it on
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

void RenderWorker::resolveBackend() {
  if (!backendResolved_) {
    backendResolved_ = true;
    try {
      context_ = renderer::contextForBackend(backendChoice_, gpuPreference_);
      std::lock_guard lock(mutex_);
      if (context_) {
        glRenderer_ = context_->info().renderer;
        backendName_ = "gl";
      } else {
        backendName_ = "cpu";
      }
    } catch (const std::exception& e) {
      contextError_ = e.what();
    }
    if (!contextError_.empty())
      spdlog::error("render worker: back end '{}' (gpu '{}'): no GPU context: {}",
                    renderer::backendChoiceName(backendChoice_), renderer::gpuPreferenceName(gpuPreference_),
                    contextError_);
    else if (context_)
      spdlog::info("render worker: GL back end on {}{}", context_->info().renderer,
                   context_->info().software ? " (software rasteriser)" : "");
    else
      spdlog::info("render worker: CPU back end ({}; {})",
                   backendChoice_ == renderer::BackendChoice::Cpu ? "asked for" : "no hardware GPU",
                   cpuTurn_ ? "frames take turns on the thread pool" : "frames share the thread pool at once");
  }
  if (!contextError_.empty()) throw std::runtime_error("no GPU context: " + contextError_);
}

void RenderWorker::prepare(SessionGpu& gpu, std::uint64_t session, std::int64_t budget, const RenderJob& job) {
  if (gpu.renderer && gpu.dataset == job.dataset && gpu.refinement == job.refinement) return;
  gpu.renderer.reset(); // free the old renderer's GPU memory before the new one charges
  if (!gpu.account)
    gpu.account = std::make_unique<renderer::GpuMemoryAccount>("session " + std::to_string(session), budget, &account_);
  renderer::AdaptiveRendererSettings settings;
  settings.refinement.movingEnsembles = job.refinement.movingEnsembles;
  settings.refinement.targetEnsembles = job.refinement.targetEnsembles;
  settings.refinement.targetRmse = job.refinement.targetRmse;
  settings.refinement.stillEnsemblesPerFrame =
      std::max(settings.refinement.stillEnsemblesPerFrame, job.refinement.movingEnsembles);
  settings.particleCacheBytes = job.refinement.particleCacheBytes;
  settings.lod.enabled = job.refinement.lod;
  settings.sliceSeconds = sliceSeconds_; // the I-PBR strips the turn hands over between
  // The frame's own time: the seconds it waited for the turn are not its cost.
  settings.workClock = [waited = &gpu.turnWaitSeconds] {
    return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count() - waited->load();
  };
  gpu.dataset = job.dataset;
  gpu.refinement = job.refinement;
  if (context_)
    gpu.renderer = std::make_unique<renderer::AdaptiveRenderer>(*context_, *gpu.account, job.dataset->cache, settings);
  else
    gpu.renderer = std::make_unique<renderer::AdaptiveRenderer>(renderer::CpuBackendOptions{}, *gpu.account,
                                                                job.dataset->cache, settings);
}

void RenderWorker::run() {
  try {
    resolveBackend(); // at start, so /metrics names the back end before the first frame
  } catch (const std::exception&) {
    // logged; every job fails with the reason
  }
  // The GL context is current on the worker holding the turn only (acquireTurn).
  if (context_) context_->releaseCurrent();
  int workers = 1;
  if (contextError_.empty()) {
    workers = requestedWorkers_ > 0 ? requestedWorkers_ : std::min(static_cast<int>(maxSlots_), kMaxAutomaticWorkers);
    workers = std::max(workers, 1);
  }
  {
    // One waiter a worker at most (plus the one a yield adds before it leaves): no allocation
    // while waiting for the turn.
    std::lock_guard lock(mutex_);
    turnWaiters_.reserve(static_cast<std::size_t>(workers) + 1);
  }
  // A thread that cannot be started (the system's limit, memory) leaves fewer workers, not a
  // server that terminates: this thread serves whatever happens.
  for (int i = 1; i < workers; ++i) {
    try {
      helpers_.emplace_back([this] { serve(); });
    } catch (const std::exception& e) {
      spdlog::error("render worker: {} of {} render threads started: {}", helpers_.size() + 1, workers, e.what());
      break;
    }
  }
  spdlog::info("render worker: {} render thread{}", helpers_.size() + 1, helpers_.empty() ? "" : "s");
  serve();
  for (auto& helper : helpers_) helper.join();
  if (context_) {
    try {
      context_->makeCurrent(); // every worker has ended: the turn is this thread's
    } catch (const std::exception& e) {
      spdlog::error("render worker: freeing the GPU memory without a current context: {}", e.what());
    }
  }
  {
    // GPU objects go while the context still exists, on this (the context's) thread.
    std::map<std::uint64_t, Slot> slots;
    {
      std::lock_guard lock(mutex_);
      slots.swap(slots_);
    }
  }
  context_.reset();
}

std::optional<RenderResult> RenderWorker::refuseOversized(const Taken& taken) const {
  if (!backendResolved_ || !contextError_.empty()) return std::nullopt; // the render says why
  const RenderJob& job = *taken.job;
  const auto backEnd = context_ ? bridge::BackEnd::Gl : bridge::BackEnd::Cpu;
  const std::int64_t largest = bridge::largestImagePixels(taken.budget, backEnd);
  const std::int64_t pixels = std::int64_t{job.width} * job.height;
  if (pixels <= largest) return std::nullopt;
  RenderResult result;
  result.errorCode = protocol::ErrorCode::BudgetExceeded;
  result.errorMessage = "frame: " + std::to_string(job.width) + "x" + std::to_string(job.height) + " = " +
                        std::to_string(pixels) + " pixels are over the " + std::to_string(largest) +
                        " the session's GPU budget of " + std::to_string(taken.budget) +
                        " bytes admits (opened.max_image_pixels)";
  return result;
}

namespace {

/// The error a failed job is answered with; never throws (the worker thread must not end).
void failWith(RenderResult& result, std::exception_ptr error) noexcept {
  result = RenderResult{};
  result.errorCode = protocol::ErrorCode::Internal;
  try {
    const auto protocolError = bridge::toProtocolError(error);
    result.errorCode = protocolError.code();
    result.errorMessage = protocolError.what();
  } catch (...) {
    result.errorMessage.clear(); // the code alone: there was not even room for the reason
  }
}

} // namespace

template <typename Free>
void RenderWorker::freeWithTurn(Free&& free) noexcept {
  try {
    TurnScope turn(*this, 0, true);
    free();
    return;
  } catch (const std::exception& e) {
    spdlog::error("render worker: freeing GPU memory: {}", e.what());
  } catch (...) {
    spdlog::error("render worker: freeing GPU memory failed");
  }
  free(); // the context could not be made current: what GL still holds goes with the context
}

void RenderWorker::serve() {
  for (;;) {
    Taken taken;
    try {
      taken = take();
    } catch (const std::exception& e) {
      // Nothing was taken (take() changes the slots only once nothing can throw): try again
      // after a pause, so that a shortage of memory is not met with a busy loop.
      spdlog::error("render worker: taking a job failed: {}", e.what());
      std::this_thread::sleep_for(std::chrono::milliseconds(10));
      continue;
    }
    // The renderer goes first (its GPU objects), then the account, which checks that nothing
    // stays charged: the session's GPU memory is back in the server's account after this.
    if (!taken.removed.empty()) freeWithTurn([&] { taken.removed.clear(); });
    if (taken.stop) break;
    if (!taken.job) continue;

    RenderResult result;
    const auto start = std::chrono::steady_clock::now();
    if (taken.failure) {
      result.errorCode = protocol::ErrorCode::Internal;
      result.errorMessage = std::move(*taken.failure);
    } else {
      try {
        if (taken.cancel->load()) {
          result.cancelled = true; // cancelled while it waited: a newer request answers instead
        } else {
          resolveBackend(); // no context for the GL back end: every job fails with the reason
          if (auto refused = refuseOversized(taken)) {
            result = std::move(*refused);
          } else {
            TurnScope turn(*this, taken.session, false);
            if (taken.cancel->load()) {
              result.cancelled = true; // cancelled while it waited for the turn
            } else {
              prepare(*taken.gpu, taken.session, taken.budget, *taken.job);
              result = render(*taken.gpu, taken.session, *taken.job, taken.cancel, turn);
            }
          }
        }
      } catch (...) {
        failWith(result, std::current_exception());
      }
    }
    std::unique_ptr<SessionGpu> removed;
    // With a turn the pass grew by the time the frame held it, slice by slice.
    const double served = turnShared() ? 0.0 : millisecondsSince(start) / 1000.0;
    const bool answer = taken.failure.has_value() || finish(taken, served, removed);
    if (removed) freeWithTurn([&] { removed.reset(); });
    if (!answer) continue;
    try {
      taken.done(std::move(result));
    } catch (const std::exception& e) {
      spdlog::error("render worker: session {}: result callback failed: {}", taken.session, e.what());
    } catch (...) {
      spdlog::error("render worker: session {}: result callback failed", taken.session);
    }
  }
}

RenderResult RenderWorker::render(SessionGpu& gpu, std::uint64_t session, const RenderJob& job,
                                  const CancelToken& cancel, TurnScope& turn) {
  RenderResult result;
  renderer::AdaptiveFrameRequest request;
  request.camera = job.camera;
  request.step = job.step;
  request.layers = job.layers;
  request.meshes = job.dataset->meshes;
  request.render.base.width = job.width;
  request.render.base.height = job.height;
  request.render.ensembles = job.lr; // AdaptiveFrameRequest: render.ensembles is Lr
  request.render.estimator = job.estimator;
  request.render.frame = job.frameKey;
  // The full size's radius, bucketed as the renderer does for radius 0: moving (reduced) and
  // still frames share one particle set, and zooming back finds the sets made before.
  request.render.particles.radius = renderer::bucketParticleRadius(
      renderer::defaultParticleRadius(job.camera, job.fullWidth, job.fullHeight, job.dataset->store.info().grid));
  request.lodHeight = job.fullHeight; // moving frames draw the level still ones do
  request.mode = job.mode;
  request.sceneRevision = job.sceneRevision;
  request.playing = job.playing;
  request.upcomingSteps = job.upcomingSteps;
  request.cancelled = [cancel] { return cancel->load(std::memory_order_relaxed); };
  if (turnShared()) {
    request.betweenSlices = [this, session, waited = &gpu.turnWaitSeconds] {
      waited->store(waited->load() + yieldTurn(session));
    };
  }
  if (context_) {
    // CPU particle sets (made, or read from the particle cache) need no context: the turn goes
    // to the other frames meanwhile, and the wait to take it back is not this frame's cost.
    request.withoutDevice = [&turn, waited = &gpu.turnWaitSeconds](const std::function<void()>& work) {
      turn.release();
      try {
        work();
      } catch (...) {
        waited->store(waited->load() + turn.reacquire());
        throw;
      }
      waited->store(waited->load() + turn.reacquire());
    };
  }

  const auto renderStart = std::chrono::steady_clock::now();
  const double now = std::chrono::duration<double>(renderStart - epoch_).count();
  const auto image = gpu.renderer->frame(request, now, &result.stats);
  result.renderMs = millisecondsSince(renderStart);
  turn.release(); // what follows is the CPU's: composite and encode
  if (result.stats.cancelled) {
    result.cancelled = true; // a newer request of the session answers instead
    return result;
  }
  result.ok = true;
  result.method = bridge::toProtocol(result.stats.method);
  result.width = image.width;
  result.height = image.height;
  if (result.stats.refused) {
    // Nothing fitted: the renderer handed back its previous image (another size, an older view)
    // or the background. Sent as a frame it would pass for the answer to this request, so the
    // session is told instead (protocol/README.md 10) and keeps the last frame it was sent.
    result.ok = false;
    result.errorCode = protocol::ErrorCode::BudgetExceeded;
    result.errorMessage = "frame: " + std::to_string(job.width) + "x" + std::to_string(job.height) +
                          " pixels do not fit the session's GPU budget of " + std::to_string(result.stats.budget) +
                          " bytes (" + result.stats.fallback + ")";
    return result;
  }
  if (result.stats.unchanged) {
    result.unchanged = true; // nothing rendered: nothing to encode or send
    return result;
  }
  const auto encodeStart = std::chrono::steady_clock::now();
  const auto rgb = compositeRgb8(image, {kFrameBackground[0], kFrameBackground[1], kFrameBackground[2]});
  result.codec = job.codec;
  const int quality = job.mayBeFinal && reachesTarget(result.stats) ? job.jpegQualityFinal : job.jpegQuality;
  result.image = job.codec == protocol::Codec::Png ? encodePng(rgb) : encodeJpeg(rgb, quality);
  result.encodeMs = millisecondsSince(encodeStart);
  return result;
}

} // namespace apbr::server
