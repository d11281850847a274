#include "render_worker.hpp"

#include "apbr/bridge/errors.hpp"
#include "apbr/bridge/render.hpp"
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/server/frame_encoding.hpp"

#include <algorithm>
#include <chrono>
#include <cmath>
#include <spdlog/spdlog.h>

namespace apbr::server {

namespace {

double millisecondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - start).count();
}

} // namespace

RenderWorker::RenderWorker(std::int64_t totalBudgetBytes, int maxSessions, renderer::BackendChoice backend,
                           renderer::GpuPreference gpu)
    : account_("server", totalBudgetBytes), maxSlots_(static_cast<std::size_t>(maxSessions)), backendChoice_(backend),
      gpuPreference_(gpu), thread_([this] { run(); }) {}

RenderWorker::~RenderWorker() { stop(); }

void RenderWorker::stop() {
  {
    std::lock_guard lock(mutex_);
    stopping_ = true;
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

bool RenderWorker::addSession(std::uint64_t session, std::int64_t budgetBytes) {
  std::lock_guard lock(mutex_);
  std::size_t live = 0;
  for (const auto& [id, slot] : slots_) live += slot.removed ? 0 : 1;
  if (stopping_ || live >= maxSlots_ || slots_.count(session)) return false;
  slots_[session].budgetBytes = budgetBytes;
  return true;
}

void RenderWorker::removeSession(std::uint64_t session) {
  {
    std::lock_guard lock(mutex_);
    auto it = slots_.find(session);
    if (it == slots_.end()) return;
    it->second.removed = true;
    it->second.job.reset();
    it->second.done = nullptr;
  }
  wake_.notify_all();
}

void RenderWorker::submit(std::uint64_t session, RenderJob job, RenderCallback done) {
  {
    std::lock_guard lock(mutex_);
    auto it = slots_.find(session);
    if (stopping_ || it == slots_.end() || it->second.removed) return;
    it->second.job = std::move(job); // replaces a job not started yet: the newest request wins
    it->second.done = std::move(done);
  }
  wake_.notify_all();
}

RenderWorker::Taken RenderWorker::take() {
  Taken taken;
  std::unique_lock lock(mutex_);
  // No timeout: every state change (job, removal, stop) notifies.
  wake_.wait(lock, [&] {
    if (stopping_) return true;
    for (const auto& [id, slot] : slots_)
      if (slot.removed || slot.job) return true;
    return false;
  });
  for (auto it = slots_.begin(); it != slots_.end();) {
    if (it->second.removed) {
      taken.removed.push_back(it->first);
      it = slots_.erase(it);
    } else {
      ++it;
    }
  }
  taken.stop = stopping_;
  if (taken.stop) return taken;
  // Round-robin: the first session after the last one served that has a job, wrapping.
  auto pick = slots_.upper_bound(lastServed_);
  for (std::size_t n = 0; n < slots_.size() && !taken.job; ++n, ++pick) {
    if (pick == slots_.end()) pick = slots_.begin();
    if (pick->second.job) {
      taken.session = pick->first;
      taken.job = std::move(pick->second.job);
      pick->second.job.reset();
      taken.done = std::move(pick->second.done);
      taken.budget = pick->second.budgetBytes;
      lastServed_ = taken.session;
    }
  }
  return taken;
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
      spdlog::info("render worker: CPU back end ({})",
                   backendChoice_ == renderer::BackendChoice::Cpu ? "asked for" : "no hardware GPU");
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
  gpu.dataset = job.dataset;
  gpu.refinement = job.refinement;
  if (context_)
    gpu.renderer = std::make_unique<renderer::AdaptiveRenderer>(*context_, *gpu.account, job.dataset->cache, settings);
  else
    gpu.renderer = std::make_unique<renderer::AdaptiveRenderer>(renderer::CpuBackendOptions{}, *gpu.account,
                                                                job.dataset->cache, settings);
}

void RenderWorker::run() {
  std::map<std::uint64_t, SessionGpu> sessions; // touched on this thread only
  try {
    resolveBackend(); // at start, so /metrics names the back end before the first frame
  } catch (const std::exception&) {
    // logged; every job fails with the reason
  }
  for (;;) {
    auto taken = take();
    // The renderer goes first (its GPU objects), then the account, which checks that nothing
    // stays charged: the session's GPU memory is back in the server's account after this.
    for (auto id : taken.removed) sessions.erase(id);
    if (taken.stop) break;
    if (!taken.job) continue;

    RenderResult result;
    try {
      resolveBackend(); // no context for the GL back end: every job fails with the reason
      auto& gpu = sessions[taken.session];
      prepare(gpu, taken.session, taken.budget, *taken.job);
      result = render(gpu, *taken.job);
    } catch (...) {
      const auto error = bridge::toProtocolError(std::current_exception());
      result.errorCode = error.code();
      result.errorMessage = error.what();
    }
    {
      // A session removed while its job ran gets no result; its GPU memory goes next round.
      std::lock_guard lock(mutex_);
      auto it = slots_.find(taken.session);
      if (it == slots_.end() || it->second.removed) continue;
    }
    try {
      taken.done(std::move(result));
    } catch (const std::exception& e) {
      spdlog::error("render worker: session {}: result callback failed: {}", taken.session, e.what());
    }
  }
  sessions.clear(); // GPU objects go while the context still exists
  context_.reset();
}

RenderResult RenderWorker::render(SessionGpu& gpu, const RenderJob& job) {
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
  request.mode = job.mode;
  request.sceneRevision = job.sceneRevision;
  request.playing = job.playing;
  request.upcomingSteps = job.upcomingSteps;

  const auto renderStart = std::chrono::steady_clock::now();
  const double now = std::chrono::duration<double>(renderStart - epoch_).count();
  const auto image = gpu.renderer->frame(request, now, &result.stats);
  result.renderMs = millisecondsSince(renderStart);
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
