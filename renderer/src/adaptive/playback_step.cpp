#include "adaptive/playback_step.hpp"

#include <algorithm>

namespace apbr::renderer {

std::vector<std::int64_t> playbackJob(std::int64_t stepCount, std::int64_t requested, bool requestedReady,
                                      const std::vector<std::int64_t>& upcoming, std::int64_t limit) {
  std::vector<std::int64_t> steps;
  auto add = [&](std::int64_t t) {
    if (t >= 0 && t < stepCount && std::find(steps.begin(), steps.end(), t) == steps.end()) steps.push_back(t);
  };
  if (!requestedReady) add(requested);
  for (std::size_t i = 0; i < upcoming.size() && static_cast<std::int64_t>(i) < limit; ++i) add(upcoming[i]);
  return steps;
}

std::int64_t newestReadyStep(std::int64_t stepCount, std::int64_t lastShown, std::int64_t requested,
                             const std::vector<std::int64_t>& completed,
                             const std::function<bool(std::int64_t)>& ready) {
  const std::int64_t n = stepCount;
  auto forward = [n, lastShown](std::int64_t t) { return ((t - lastShown) % n + n) % n; };
  std::int64_t newest = lastShown;
  std::int64_t best = 0;
  for (std::int64_t t : completed)
    if (forward(t) > best && forward(t) < forward(requested) && ready(t)) {
      best = forward(t);
      newest = t;
    }
  return newest;
}

} // namespace apbr::renderer
