#pragma once
// Time-series playback (DESIGN.md 2, time-varying): which step to show at a requested rate,
// never waiting for data. Clock-free: the seconds since play are passed in by the caller.
#include <cstdint>
#include <functional>
#include <vector>

namespace apbr::renderer {

struct PlaybackSettings {
  double stepsPerSecond = 10.0;
  /// Bound of the prefetch list: steps prepared ahead of the one shown. In [0, kMaxPrefetch].
  int prefetchSteps = 2;
  bool loop = true;
  void validate() const; // throws RequestError naming the bad setting

  static constexpr int kMaxPrefetch = 64;
};

struct PlaybackFrame {
  std::int64_t dueStep = 0;     // the step the clock is at
  /// What to display: the due step if ready, else the newest ready step the clock has passed
  /// since the last one shown, else the last one shown again; -1 while none has been ready.
  std::int64_t shownStep = -1;
  bool fresh = false;           // shownStep was not shown by the previous frame: send a frame
  bool behind = false;          // the due step is not ready
  bool finished = false;        // not looping and past the last step's time
  std::int64_t skippedSteps = 0;// so far: passed by the clock and never shown
  /// Steps to prepare now, soonest first, at most prefetchSteps: the steps not yet ready among
  /// the prefetchSteps ones starting where the clock will be when they could be ready.
  std::vector<std::int64_t> prefetch;
};

/// Which step of a time series to show at a requested rate. Never waits: when particle sets are
/// not ready in time the clock goes on, the steps it passes are skipped and counted.
class PlaybackClock {
public:
  /// Play from `firstStep` (position 0) of `stepCount` steps.
  PlaybackClock(std::int64_t stepCount, std::int64_t firstStep, const PlaybackSettings& settings = {});

  /// `secondsSincePlay` never decreases; `ready(step)` says whether a step's particle sets are
  /// ready to render; `prepareSeconds` is the caller's estimate of how long preparing one step
  /// takes (0: unknown), which moves the prefetch window to steps that can still be on time.
  PlaybackFrame advance(double secondsSincePlay, const std::function<bool(std::int64_t)>& ready,
                        double prepareSeconds = 0.0);

  std::int64_t skippedSteps() const { return skipped_; }
  std::int64_t shownSteps() const { return shown_; } // distinct steps displayed

private:
  std::int64_t positionAt(double seconds) const;
  std::int64_t stepAt(std::int64_t position) const;

  std::int64_t stepCount_;
  std::int64_t firstStep_;
  PlaybackSettings settings_;
  std::int64_t lastPosition_ = -1; // play position of the step shown last; -1: none yet
  double lastSeconds_ = 0.0;
  std::int64_t skipped_ = 0;
  std::int64_t shown_ = 0;
};

} // namespace apbr::renderer
