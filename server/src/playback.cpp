#include "playback.hpp"

#include <cmath>

namespace apbr::server {

void SessionPlayback::start(std::int64_t stepCount, const protocol::Playback& time, Clock::time_point now) {
  renderer::PlaybackSettings settings;
  settings.stepsPerSecond = time.rate;
  settings.loop = time.loop;
  settings.prefetchSteps = kPlaybackPrefetchSteps;
  if (clock_) clockSkipped_ += clock_->skippedSteps();
  clock_.emplace(stepCount, time.step, settings);
  playStart_ = now;
}

void SessionPlayback::reset() {
  clock_.reset();
  clockSkipped_ = 0;
}

void SessionPlayback::finish() {
  if (clock_) clockSkipped_ += clock_->skippedSteps();
  clock_.reset();
}

double SessionPlayback::secondsSincePlay(Clock::time_point now) const {
  return std::chrono::duration<double>(now - playStart_).count();
}

renderer::PlaybackFrame SessionPlayback::advance(double seconds) {
  return clock_->advance(seconds, [](std::int64_t) { return true; });
}

std::int64_t SessionPlayback::stepsSkipped() const {
  return clockSkipped_ + (clock_ ? clock_->skippedSteps() : 0) + rendererSkipped_;
}

double SessionPlayback::secondsToNextStep(double secondsSincePlay, double rate) {
  const double next = (std::floor(secondsSincePlay * rate) + 1.0) / rate;
  return next - secondsSincePlay + 1e-3; // a millisecond late rather than early
}

std::vector<std::int64_t> SessionPlayback::upcomingSteps(std::int64_t step, std::int64_t stepCount, bool loop) {
  std::vector<std::int64_t> steps;
  for (std::int64_t k = 1; k <= kPlaybackPrefetchSteps; ++k) {
    const std::int64_t next = step + k;
    if (next < stepCount)
      steps.push_back(next);
    else if (loop)
      steps.push_back(next % stepCount);
  }
  return steps;
}

} // namespace apbr::server
