#pragma once
// Playback with I-PBR (playback_method.hpp chose it): the bricks each step's view reads at
// I-PBR's level of detail, which steps are ready (the host cache holds every one of them, so a
// frame draws the step without waiting on the disk), the read-ahead of the steps to come on the
// BrickPrefetcher, and the step a frame shows: as O-PBR playback does with its particle sets,
// the requested step when ready, else the newest ready one since the last shown; only the
// first frame of a playback waits (it reads what it lacks itself).
#include "adaptive/brick_prefetcher.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/brick_cache.hpp"

#include <cstdint>
#include <optional>
#include <vector>

namespace apbr::renderer {

class IpbrPlayback {
public:
  /// `whole`: the level-0 cache, whose level views the keys name.
  IpbrPlayback(BrickCache& whole, BrickPrefetcher& prefetcher) : whole_(whole), prefetcher_(prefetcher) {}

  /// The bricks `r`'s view of `step` reads at `level`: its visible occupied bricks, nearest the
  /// eye first, then their neighbours (the apron), for every field the layers draw.
  std::vector<BrickKey> keys(const AdaptiveFrameRequest& r, std::int64_t step, int level) const;
  /// Whether `step` can be drawn now at `level`: the step the back end holds (the last shown,
  /// at the level of the last plan()), or one whose bricks the host cache holds.
  bool ready(const AdaptiveFrameRequest& r, std::int64_t step, int level) const;
  /// The level of the last plan().
  int level() const { return level_; }

  struct Plan {
    std::int64_t step = 0; // to draw
    /// The requested step, not ready: the frame reads what it lacks itself. So it is on the
    /// first frame of a playback (nothing shown yet), and when the read-ahead that asked for
    /// the step ended without all of its bricks in the cache (a failed read, which the frame's
    /// own read then reports as DataError; a cache too small to hold the steps ahead).
    bool waits = false;
  };
  /// A playing frame of `r` at I-PBR's level `level`: the step to draw, and the read-ahead
  /// queued (the requested step's missing bricks first, then those of at most `limit` of
  /// r.upcomingSteps in their order; nothing queued when the cache holds them all).
  Plan plan(const AdaptiveFrameRequest& r, int level, std::int64_t limit);
  /// The step the frame drew (the back end holds its bricks now).
  void shown(std::int64_t step) { shown_ = step; }
  std::optional<std::int64_t> lastShown() const { return shown_; }
  /// Playback ended or went O-PBR: nothing shown, nothing queued by it.
  void reset();

private:
  BrickCache& whole_;
  BrickPrefetcher& prefetcher_;
  int level_ = 0;
  std::optional<std::int64_t> shown_;
  bool queued_ = false;                  // a read-ahead of this playback may be in the prefetcher's queue
  std::vector<std::int64_t> lastQueued_; // steps whose bricks the last read-ahead asked for
};

} // namespace apbr::renderer
