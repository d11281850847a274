#include "apbr/renderer/playback_clock.hpp"

#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <cmath>
#include <string>

namespace apbr::renderer {

namespace {

// Positions stay below 2^53, where doubles still count whole steps exactly (at 1000 steps a
// second that is 285,000 years of playing).
constexpr double kMaxPosition = 9007199254740992.0;

} // namespace

void PlaybackSettings::validate() const {
  if (!(stepsPerSecond > 0.0 && std::isfinite(stepsPerSecond)))
    throw RequestError("playback: steps per second must be positive and finite");
  if (prefetchSteps < 0 || prefetchSteps > kMaxPrefetch)
    throw RequestError("playback: prefetch steps must be in [0, " + std::to_string(kMaxPrefetch) + "], got " +
                       std::to_string(prefetchSteps));
}

PlaybackClock::PlaybackClock(std::int64_t stepCount, std::int64_t firstStep, const PlaybackSettings& settings)
    : stepCount_(stepCount), firstStep_(firstStep), settings_(settings) {
  settings_.validate();
  if (stepCount < 1) throw RequestError("playback: the dataset has no steps");
  if (firstStep < 0 || firstStep >= stepCount)
    throw RequestError("playback: step " + std::to_string(firstStep) + " is not in [0, " + std::to_string(stepCount) + ")");
}

std::int64_t PlaybackClock::positionAt(double seconds) const {
  return static_cast<std::int64_t>(std::min(kMaxPosition, std::floor(seconds * settings_.stepsPerSecond)));
}

std::int64_t PlaybackClock::stepAt(std::int64_t position) const {
  return settings_.loop ? (firstStep_ + position) % stepCount_ : std::min(firstStep_ + position, stepCount_ - 1);
}

PlaybackFrame PlaybackClock::advance(double secondsSincePlay, const std::function<bool(std::int64_t)>& ready,
                                     double prepareSeconds) {
  APBR_CHECK(std::isfinite(secondsSincePlay) && secondsSincePlay >= lastSeconds_, "playback: time must not go back");
  APBR_CHECK(std::isfinite(prepareSeconds) && prepareSeconds >= 0.0, "playback: prepare time must be finite and >= 0");
  lastSeconds_ = secondsSincePlay;
  // Without looping the play positions end at the last step.
  const std::int64_t length = stepCount_ - firstStep_;
  const std::int64_t raw = positionAt(secondsSincePlay);
  const std::int64_t position = settings_.loop ? raw : std::min(raw, length - 1);

  PlaybackFrame frame;
  frame.finished = !settings_.loop && raw >= length;
  frame.dueStep = stepAt(position);
  frame.behind = !ready(frame.dueStep);
  // The newest ready position since the last shown one. Looking back further than stepCount_
  // positions would only revisit the same steps, so that bounds the search.
  for (std::int64_t p = position; p > lastPosition_ && p > position - stepCount_; --p) {
    if (p == position ? frame.behind : !ready(stepAt(p))) continue;
    skipped_ += p - lastPosition_ - 1;
    lastPosition_ = p;
    ++shown_;
    frame.fresh = true;
    break;
  }
  frame.shownStep = lastPosition_ >= 0 ? stepAt(lastPosition_) : -1;
  frame.skippedSteps = skipped_;

  // Preparing a step started now pays off only for positions the clock reaches after it is done.
  const std::int64_t start = std::max(raw, positionAt(secondsSincePlay + prepareSeconds));
  for (std::int64_t i = 0; i < settings_.prefetchSteps; ++i) {
    const std::int64_t p = start + i;
    if (settings_.loop ? i >= stepCount_ : p >= length) break;
    const std::int64_t step = stepAt(p);
    if (!ready(step)) frame.prefetch.push_back(step);
  }
  return frame;
}

} // namespace apbr::renderer
