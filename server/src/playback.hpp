#pragma once
// A session's playback (README 5.5): the renderer's PlaybackClock on the server's steady clock,
// and the steps skipped, by the clocks and by the renderer.
#include "apbr/protocol/messages.hpp"
#include "apbr/renderer/adaptive.hpp"

#include <chrono>
#include <cstdint>
#include <optional>
#include <vector>

namespace apbr::server {

/// Steps named to the renderer as coming next while playing (its read-ahead hint); the renderer
/// bounds what it prepares by its own prefetchSteps.
inline constexpr std::int64_t kPlaybackPrefetchSteps = 4;

class SessionPlayback {
public:
  using Clock = std::chrono::steady_clock;

  /// A new clock from `time.step` at `time.rate`; what an earlier clock skipped is kept.
  void start(std::int64_t stepCount, const protocol::Playback& time, Clock::time_point now);
  /// Paused: the clock goes.
  void pause() { clock_.reset(); }
  /// Another dataset: no clock, nothing skipped by clocks.
  void reset();
  /// Not looping and past the last step: the clock goes, what it skipped is kept.
  void finish();
  bool running() const { return clock_.has_value(); }

  double secondsSincePlay(Clock::time_point now) const;
  /// The clock at `seconds`, every step taken as ready (the renderer shows the newest ready one).
  renderer::PlaybackFrame advance(double seconds);

  /// The renderer's own count of steps it had not ready and replaced.
  void setRendererSkipped(std::int64_t steps) { rendererSkipped_ = steps; }
  std::int64_t stepsSkipped() const;

  /// Seconds from `secondsSincePlay` until the clock reaches its next step (1 / rate apart).
  static double secondsToNextStep(double secondsSincePlay, double rate);
  /// The kPlaybackPrefetchSteps steps after `step`, wrapping when looping.
  static std::vector<std::int64_t> upcomingSteps(std::int64_t step, std::int64_t stepCount, bool loop);

private:
  std::optional<renderer::PlaybackClock> clock_; // while playing
  Clock::time_point playStart_;
  std::int64_t clockSkipped_ = 0;    // skipped by earlier clocks since open
  std::int64_t rendererSkipped_ = 0; // steps the renderer had not ready and replaced
};

} // namespace apbr::server
