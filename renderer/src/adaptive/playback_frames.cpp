// The adaptive renderer while playing: the step a frame shows, from the particle sets the step
// generator has made (AdaptiveRenderer::Impl, adaptive_renderer_impl.hpp).
#include "adaptive/adaptive_renderer_impl.hpp"
#include "adaptive/playback_step.hpp"
#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <string>

namespace apbr::renderer {

std::optional<AdaptiveFrameRequest> AdaptiveRenderer::Impl::playbackRequest(const AdaptiveFrameRequest& request) {
  if (!request.playing) {
    stepGenerator.cancel();
    return std::nullopt;
  }
  const std::int64_t stepCount = info().stepCount();
  const ParticleSetSpec spec = specFor(request);
  const bool isReady = ready(spec, request.step);
  std::vector<std::int64_t> steps =
      playbackJob(stepCount, request.step, isReady, request.upcomingSteps, settings.prefetchSteps);
  // A step the generator finished but the cache no longer holds (evicted): make it again.
  const std::vector<std::int64_t> done = stepGenerator.completed();
  const bool evicted = !isReady && std::find(done.begin(), done.end(), request.step) != done.end();
  stepGenerator.request(spec, std::move(steps), evicted);
  AdaptiveFrameRequest played = request;
  played.mode = ModeRequest::Opbr;
  if (isReady) return played;
  if (const auto failure = stepGenerator.takeFailure(request.step))
    throw DataError("particles of step " + std::to_string(request.step) + " could not be made: " + *failure);
  if (opbrShown && opbrShown->signature == spec.signature) {
    played.step = newestReadyStep(stepCount, opbrShown->step, request.step, stepGenerator.completed(),
                                  [&](std::int64_t t) { return ready(spec, t); });
    ++stepsSkipped;
  }
  return played;
}

} // namespace apbr::renderer
