// The adaptive renderer while playing: the method a frame draws with (playback_method.hpp), and
// the step it shows: with I-PBR from the bricks the host cache holds (ipbr_playback.hpp), with
// O-PBR from the particle sets the step generator has made (AdaptiveRenderer::Impl,
// adaptive_renderer_impl.hpp).
#include "adaptive/adaptive_renderer_impl.hpp"
#include "adaptive/playback_step.hpp"
#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <string>

namespace apbr::renderer {

std::optional<AdaptiveFrameRequest> AdaptiveRenderer::Impl::playbackRequest(const AdaptiveFrameRequest& request) {
  if (!request.playing) {
    stepGenerator.cancel();
    if (playbackMethod) ipbrPlayback.reset();
    playbackMethod.reset();
    playbackChoice.reset();
    lastPlayedStep.reset();
    return std::nullopt;
  }
  const ParticleSetSpec spec = specFor(request);
  // I-PBR's level is chosen for the image drawn, not for request.lodHeight (the still frames'
  // size, so that moving and still frames of one view share their bricks): a playing frame's
  // step has its bricks made resident anew whatever the level, so the still frames' level
  // saves nothing there, and the level of the reduced image a server plays at holds an eighth
  // of the voxels. The first paused frame goes back to the still frames' level.
  AdaptiveFrameRequest played = request;
  played.lodHeight = 0;
  // The requested step's S_D at that level, as a paused view of it counts it.
  FrameViews views(bricks, played);
  const int level = ipbrLevelFor(played, views);
  AdaptiveFrameStats probe;
  measure(played, views.at(level), probe);
  PlaybackChoiceInput in;
  in.mode = request.mode;
  in.dataBytes = probe.dataBytes;
  in.gpuBytes = probe.gpuBytes;
  in.current = playbackMethod;
  in.ipbr = {ipbrPlayback.ready(played, request.step, level), playbackTimes.of(Method::Ipbr)};
  in.opbr = {ready(spec, request.step), playbackTimes.of(Method::Opbr)};
  in.margin = settings.policy.margin;
  in.costMargin = settings.policy.costMargin;
  playbackChoice = choosePlaybackMethod(in);
  const Method method = playbackChoice->method;
  if (playbackMethod == Method::Ipbr && method != Method::Ipbr) ipbrPlayback.reset();
  playbackMethod = method;
  if (method == Method::Opbr) return opbrPlaybackRequest(request, spec);
  stepGenerator.cancel(); // no particle sets are drawn: the cores go to the frames
  const IpbrPlayback::Plan plan = ipbrPlayback.plan(played, level, settings.prefetchSteps);
  played.mode = ModeRequest::Ipbr;
  played.step = plan.step;
  playedStepReady = !plan.waits;
  if (plan.step != request.step) ++stepsSkipped;
  return played;
}

AdaptiveFrameRequest AdaptiveRenderer::Impl::opbrPlaybackRequest(const AdaptiveFrameRequest& request,
                                                                 const ParticleSetSpec& spec) {
  const std::int64_t stepCount = info().stepCount();
  const bool isReady = ready(spec, request.step);
  std::vector<std::int64_t> steps =
      playbackJob(stepCount, request.step, isReady, request.upcomingSteps, settings.prefetchSteps);
  // A step the generator finished but the cache no longer holds (evicted): make it again.
  const std::vector<std::int64_t> done = stepGenerator.completed();
  const bool evicted = !isReady && std::find(done.begin(), done.end(), request.step) != done.end();
  stepGenerator.request(spec, std::move(steps), evicted);
  AdaptiveFrameRequest played = request;
  played.mode = ModeRequest::Opbr;
  playedStepReady = isReady;
  if (isReady) return played;
  if (const auto failure = stepGenerator.takeFailure(request.step))
    throw DataError("particles of step " + std::to_string(request.step) + " could not be made: " + *failure);
  if (opbrShown && opbrShown->signature == spec.signature) {
    played.step = newestReadyStep(stepCount, opbrShown->step, request.step, stepGenerator.completed(),
                                  [&](std::int64_t t) { return ready(spec, t); });
    playedStepReady = true;
    ++stepsSkipped;
  }
  return played;
}

void AdaptiveRenderer::Impl::playedFrame(const AdaptiveFrameRequest& r, const AdaptiveFrameStats& s, double seconds) {
  if (s.cancelled || s.refused) return;
  if (s.method == Method::Ipbr) ipbrPlayback.shown(r.step);
  if (playbackMethod == s.method && playedStepReady && !s.unchanged && lastPlayedStep && *lastPlayedStep != r.step)
    playbackTimes.record(s.method, seconds);
  lastPlayedStep = r.step;
}

} // namespace apbr::renderer
