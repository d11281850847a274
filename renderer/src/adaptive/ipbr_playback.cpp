#include "adaptive/ipbr_playback.hpp"

#include "adaptive/playback_step.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/level_of_detail.hpp"
#include "apbr/renderer/playback_clock.hpp"

#include <algorithm>

namespace apbr::renderer {

std::vector<BrickKey> IpbrPlayback::keys(const AdaptiveFrameRequest& r, std::int64_t step, int level) const {
  const BrickSource& source = whole_.level(level).source();
  const GridGeometry& grid = source.info().grid;
  const BrickOccupancy occupancy(source, step, r.layers);
  const FrustumQuery frustum(r.camera, r.render.base.width, r.render.base.height, grid);
  std::vector<BrickKey> keys =
      prefetchKeys(nearestFirst(r.camera, grid, occupancy.grid(), frustum.visibleBricks(occupancy)), r.layers, step,
                   occupancy.grid());
  for (BrickKey& key : keys) key.level = level;
  return keys;
}

bool IpbrPlayback::ready(const AdaptiveFrameRequest& r, std::int64_t step, int level) const {
  return (shown_ == step && level == level_) || whole_.holdsAll(keys(r, step, level));
}

IpbrPlayback::Plan IpbrPlayback::plan(const AdaptiveFrameRequest& r, int level, std::int64_t limit) {
  if (level != level_) shown_.reset(); // the back end holds another level's bricks of it
  level_ = level;
  const std::int64_t stepCount = whole_.source().info().stepCount();
  const bool requestedReady = ready(r, r.step, level);
  // Asked before the new read-ahead: whether the one that asked for the requested step ended.
  const bool askedAndEnded = !requestedReady &&
                             std::find(lastQueued_.begin(), lastQueued_.end(), r.step) != lastQueued_.end() &&
                             prefetcher_.waitIdle(0.0, {});

  // The read-ahead: what the cache lacks of the requested step, then of the steps to come.
  std::vector<BrickKey> queue;
  lastQueued_.clear();
  const auto addMissing = [&](std::int64_t step) {
    const std::size_t before = queue.size();
    for (const BrickKey& key : keys(r, step, level))
      if (!whole_.holdsAll({key})) queue.push_back(key);
    if (queue.size() > before) lastQueued_.push_back(step);
  };
  if (!requestedReady) addMissing(r.step);
  std::vector<std::int64_t> upcoming;
  for (const std::int64_t t : r.upcomingSteps) {
    if (static_cast<std::int64_t>(upcoming.size()) >= limit) break;
    if (t >= 0 && t < stepCount && t != r.step && std::find(upcoming.begin(), upcoming.end(), t) == upcoming.end())
      upcoming.push_back(t);
  }
  for (const std::int64_t t : upcoming) addMissing(t);
  if (!queue.empty()) {
    prefetcher_.request(std::move(queue));
    queued_ = true;
  }

  if (requestedReady) return {r.step, false};
  if (!shown_ || askedAndEnded) return {r.step, true};
  // The steps after the last shown one, in play order, up to the requested one.
  std::vector<std::int64_t> passed;
  for (std::int64_t k = 1; k < std::min<std::int64_t>(stepCount, PlaybackSettings::kMaxPrefetch); ++k) {
    const std::int64_t t = (*shown_ + k) % stepCount;
    if (t == r.step) break;
    passed.push_back(t);
  }
  return {newestReadyStep(stepCount, *shown_, r.step, passed, [&](std::int64_t t) { return ready(r, t, level); }),
          false};
}

void IpbrPlayback::reset() {
  shown_.reset();
  if (queued_) prefetcher_.cancel();
  queued_ = false;
  lastQueued_.clear();
}

} // namespace apbr::renderer
