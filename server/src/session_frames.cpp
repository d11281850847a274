// Frame scheduling of a session (server/README.md "Frames"): which frame to render next, the
// job for it, what its result changes, the frame and stats messages, playback.
#include "apbr/bridge/render.hpp"
#include "apbr/protocol/frame.hpp"
#include "session_controller.hpp"

#include <algorithm>
#include <cmath>
#include <span>
#include <utility>

namespace apbr::server {

void SessionController::requestFrame(const protocol::RequestId& id) {
  // The state is read when the job is submitted, so changes that arrive meanwhile coalesce
  // into one frame (the newest camera wins; the replaced state counts as dropped).
  if (view_.change(id, Clock::now())) {
    ++framesDropped_;
    state_.metrics().framesDropped.fetch_add(1);
  }
  // The rest of a frame that can no longer answer is cut short (issue 16), so a heavy frame of
  // an old size does not hold the renderer: a refinement of the view just replaced (it would be
  // dropped when it came back), or any frame of another size than the session has now (but a
  // script's, which is never dropped: protocol/README.md 8). A moving frame of the same size
  // goes on: cancelling every one of them would show nothing while the camera moves faster than
  // frames come.
  if (view_.inFlight) {
    const InFlight& flight = *view_.inFlight;
    const bool resized = flight.fullWidth != width_ || flight.fullHeight != height_;
    if (flight.kind == FrameKind::Still || (resized && !flight.scriptCommand)) state_.render().cancel(id_);
  }
  submitIfReady();
}

void SessionController::unchangedRequest() {
  // With the view refined, nothing is rendered or sent.
  if (view_.settled() && !time_.play) state_.metrics().framesUnchanged.fetch_add(1);
}

void SessionController::submitIfReady() {
  if (view_.inFlight || !dataset_ || transport_.closing()) return;
  if (framesSent_ - lastAcked_ >= state_.limits().maxUnackedFrames) return; // README 8: wait for an ack
  const auto kind = view_.nextFrame(time_.play);
  if (!kind) return;
  RenderJob job;
  if (*kind == FrameKind::Playing && !preparePlayingFrame(job)) return;
  submit(*kind, std::move(job));
}

bool SessionController::preparePlayingFrame(RenderJob& job) {
  if (!playback_.running()) startClock();
  const double t = playback_.secondsSincePlay(Clock::now());
  const auto frame = playback_.advance(t);
  const auto steps = dataset_->store.info().stepCount();
  if (frame.finished) {
    // Not looping and past the last step: stop there and refine it (README 5.5).
    time_.play = false;
    playback_.finish();
    time_.step = steps - 1;
    view_.on(ViewEvent::Change);
    submitIfReady();
    return false;
  }
  if (!frame.fresh && view_.phase != ViewPhase::Changed) {
    armPlayTimer(t);
    return false;
  }
  time_.step = frame.shownStep >= 0 ? frame.shownStep : frame.dueStep;
  job.upcomingSteps = SessionPlayback::upcomingSteps(time_.step, steps, time_.loop);
  job.playing = true;
  return true;
}

void SessionController::submit(FrameKind kind, RenderJob job) {
  const bool reduced = kind != FrameKind::Still && render_.resolutionScaleMoving < 1.0;
  const double scale = reduced ? render_.resolutionScaleMoving : 1.0;
  const auto settings = bridge::toRenderer(render_);
  job.dataset = dataset_;
  job.step = time_.step;
  job.layers = layers_;
  job.camera = camera_;
  job.width = std::max(1, int(std::lround(width_ * scale)));
  job.height = std::max(1, int(std::lround(height_ * scale)));
  job.fullWidth = width_;
  job.fullHeight = height_;
  job.estimator = settings.estimator;
  job.lr = settings.lr;
  job.refinement.movingEnsembles = settings.movingEnsembles;
  job.refinement.targetEnsembles = settings.targetEnsembles;
  job.refinement.targetRmse = settings.targetRmse;
  job.refinement.particleCacheBytes = state_.config().particleCacheMb << 20;
  job.refinement.lod = state_.config().lod;
  job.mode = settings.mode;
  job.sceneRevision = sceneRevision_;
  job.frameKey = static_cast<std::uint32_t>(framesSent_ + 1);
  job.codec = render_.codec;
  job.jpegQuality = static_cast<int>(kind == FrameKind::Still ? render_.jpegQualityStill : render_.jpegQualityMoving);
  job.jpegQualityFinal = static_cast<int>(render_.jpegQualityStill);
  job.mayBeFinal = kind != FrameKind::Playing && !reduced;

  InFlight flight;
  flight.kind = kind;
  flight.requestId = view_.requestId;
  flight.viewSerial = view_.serial;
  flight.step = time_.step;
  flight.reduced = reduced;
  flight.mode = job.mode;
  flight.changedAt = view_.changedAt;
  flight.fullWidth = width_;
  flight.fullHeight = height_;
  if (script_) flight.scriptCommand = script_->current;
  view_.inFlight = flight;
  view_.on(ViewEvent::Submit);
  submittedAt_ = Clock::now();
  if (!owedSince_) owedSince_ = submittedAt_;
  state_.render().submit(id_, std::move(job), [post = transport_.post(), this](RenderResult result) {
    // Back onto the session's strand: the renderer's thread touches nothing of the session.
    post([this, result = std::move(result)]() mutable { onRendered(std::move(result)); });
  });
}

void SessionController::onRendered(RenderResult result) {
  const auto flight = std::exchange(view_.inFlight, std::nullopt);
  if (transport_.closing() || !flight) return;
  const InFlight& job = *flight;
  if (result.cancelled) {
    // Cut short by a newer request (requestFrame): the frame for that one answers instead.
    ++framesDropped_;
    state_.metrics().framesDropped.fetch_add(1);
    return submitIfReady();
  }
  if (!result.ok) return onFailed(job, result);
  frameRefusalSent_ = false;
  const auto& stats = result.stats;
  playback_.setRendererSkipped(stats.stepsSkipped);
  // README 5.7: forced I-PBR beyond the budget is answered once with budget_exceeded, and
  // O-PBR renders until the bricks fit.
  if (job.mode == renderer::ModeRequest::Ipbr && result.method == protocol::RenderMethod::Opbr &&
      !stats.fallback.empty() && !budgetErrorSent_) {
    budgetErrorSent_ = true;
    replyError(protocol::ErrorCode::BudgetExceeded,
               "render.mode: ipbr needs " + std::to_string(stats.dataBytes) + " bytes of bricks, the session has " +
                   std::to_string(stats.gpuBytes) + ": rendering O-PBR instead (" + stats.fallback + ")",
               job.requestId);
  }
  lastStats_ = stats; // its figures, for stats
  if (result.unchanged) return onUnchanged(job, stats);
  if (job.kind == FrameKind::Still && job.viewSerial != view_.serial) {
    // A refinement of a view that has changed since: stale, dropped on purpose.
    ++framesDropped_;
    state_.metrics().framesDropped.fetch_add(1);
    return submitIfReady();
  }
  // A frame is the last of its view when its target is reached at the full size.
  // A pending switch is not still: the other method's frames are yet to come.
  const bool still = job.kind != FrameKind::Playing && !job.reduced && reachesTarget(stats);
  if (job.kind != FrameKind::Playing && job.viewSerial == view_.serial)
    view_.on(still ? ViewEvent::TargetReached : ViewEvent::BelowTarget);
  sendFrame(job, result, still);
  submitIfReady();
}

void SessionController::onFailed(const InFlight& job, const RenderResult& result) {
  view_.on(ViewEvent::Fail);
  owedSince_.reset(); // no frame owed until the next change
  // A frame nothing fits is refused again on every step while playing: said once, until a
  // frame renders again.
  const bool budget = result.errorCode == protocol::ErrorCode::BudgetExceeded;
  const bool refusedAgain = budget && frameRefusalSent_;
  if (budget) frameRefusalSent_ = true;
  if (!refusedAgain) replyError(result.errorCode, result.errorMessage, job.requestId);
  if (script_ && script_->waitFrame && job.viewSerial >= *script_->waitFrame) {
    script_->waitFrame.reset();
    finishScript(protocol::ScriptStatus::Failed);
  }
  submitIfReady();
}

void SessionController::onUnchanged(const InFlight& job, const renderer::AdaptiveFrameStats& stats) {
  // Refined and nothing changed: nothing is sent. While a switch is being prepared the frames
  // go on (each uploads its share of bricks) until the new method renders; so do they while a
  // coarser level of detail stands in for the view's (coarse first: each waits a bounded time
  // for the read-ahead, renderer/README.md). A reduced frame the
  // renderer had already made (the last playing frame, shown again on pause) still owes the
  // full-size refinement.
  const bool owesFullSize = job.reduced && job.kind != FrameKind::Playing;
  const bool owesMore = stats.preparing.has_value() || stats.streaming || owesFullSize;
  if (job.viewSerial == view_.serial) view_.on(owesMore ? ViewEvent::BelowTarget : ViewEvent::TargetReached);
  if (!owesMore) {
    owedSince_.reset(); // the view is at its target: nothing owed until the next change
    state_.metrics().framesUnchanged.fetch_add(1);
    continueScriptIfStill();
  }
  submitIfReady();
}

void SessionController::sendFrame(const InFlight& job, const RenderResult& result, bool still) {
  const auto& stats = result.stats;
  protocol::FrameHeader header;
  header.frame = ++framesSent_;
  header.requestId = job.scriptCommand && script_ ? script_->id : job.requestId;
  header.step = job.kind == FrameKind::Playing ? stats.step : job.step;
  header.renderer = result.method;
  header.ensembles = std::clamp<std::int64_t>(stats.ensembles, 1, protocol::kMaxEnsembles);
  header.width = result.width;
  header.height = result.height;
  header.codec = result.codec;
  header.renderMs = result.renderMs;
  header.encodeMs = result.encodeMs;
  header.still = still;
  header.scriptCommand = script_ ? job.scriptCommand : std::nullopt;
  const auto bytes = protocol::encodeFrame(
      header, std::span(reinterpret_cast<const std::byte*>(result.image.data()), result.image.size()));
  lastStep_ = header.step;
  lastStill_ = still;
  if (stats.switchCount != switchCount_) {
    switchCount_ = stats.switchCount;
    switchFrame_ = header.frame;
  }
  const auto now = Clock::now();
  std::optional<double> latencySeconds;
  if (job.viewSerial > view_.shownSerial) {
    // The first frame showing the newest change (README 6.4 latency_ms).
    latencyMs_ = std::chrono::duration<double, std::milli>(now - job.changedAt).count();
    latencySeconds = *latencyMs_ / 1000.0;
  }
  state_.metrics().addFrame(static_cast<std::int64_t>(bytes.size()), result.renderMs / 1000.0, result.encodeMs / 1000.0,
                            latencySeconds);
  // The wait from submitting this frame's render to sending it: time behind other sessions'
  // frames included, time waiting for the client's acks not (nothing is submitted then).
  const double waitSeconds = submittedAt_ ? std::chrono::duration<double>(now - *submittedAt_).count() : 0.0;
  // The gap: from the first render asked after the previous frame to this one, over cancelled
  // and dropped renders in between; waits for the client's acks are not in it.
  const double gapSeconds = owedSince_ ? std::chrono::duration<double>(now - *owedSince_).count() : waitSeconds;
  owedSince_.reset();
  state_.sessionFrame(id_, latencySeconds, waitSeconds, gapSeconds);
  view_.shownSerial = std::max(view_.shownSerial, job.viewSerial);
  if (lastFrameTime_) {
    const double interval = std::chrono::duration<double>(now - *lastFrameTime_).count();
    // An exponential average over about 8 frames: steady enough to read, quick to follow.
    if (interval > 0.0) fps_ = fps_ == 0.0 ? 1.0 / interval : 0.875 * fps_ + 0.125 / interval;
  }
  lastFrameTime_ = now;
  transport_.send(true, std::string(reinterpret_cast<const char*>(bytes.data()), bytes.size()));
  if (!lastStatsTime_ || now - *lastStatsTime_ >= kStatsInterval) sendStats({});
  scriptFrameSent(job.viewSerial, header.scriptCommand.has_value());
}

void SessionController::sendStats(const protocol::RequestId& id) {
  protocol::Stats stats;
  if (lastStats_) bridge::fillStats(*lastStats_, switchFrame_, stats);
  stats.mode = render_.mode;
  stats.budgetBytes = budget_.value_or(0);
  if (!lastStats_) stats.availableGpuBytes = stats.budgetBytes; // nothing rendered, nothing charged
  stats.fps = fps_;
  stats.latencyMs = latencyMs_;
  stats.step = lastStep_;
  stats.still = lastStill_ && view_.phase == ViewPhase::Still;
  stats.framesSent = framesSent_;
  stats.framesDropped = framesDropped_;
  stats.stepsSkipped = playback_.stepsSkipped();
  lastStatsTime_ = Clock::now();
  sendMessage(id, stats);
}

void SessionController::startClock() { playback_.start(dataset_->store.info().stepCount(), time_, Clock::now()); }

void SessionController::armPlayTimer(double secondsSincePlay) {
  // Wakes the session when the clock reaches the next step.
  transport_.startTimer(SessionTimer::Playback, SessionPlayback::secondsToNextStep(secondsSincePlay, time_.rate),
                        [this] { submitIfReady(); });
}

} // namespace apbr::server
