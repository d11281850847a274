#pragma once
// The playback step choice of the adaptive controller (AdaptiveFrameRequest::playing): which
// steps the background generator works on, and which ready step a frame shows when its own is
// not ready yet. Pure functions of the steps' readiness, so the rule reads in one place.
#include <cstdint>
#include <functional>
#include <vector>

namespace apbr::renderer {

/// The generator's job for a playing frame: the requested step if it is not ready, then the
/// first `limit` upcoming steps, each once, leaving out steps outside [0, stepCount).
std::vector<std::int64_t> playbackJob(std::int64_t stepCount, std::int64_t requested, bool requestedReady,
                                      const std::vector<std::int64_t>& upcoming, std::int64_t limit);

/// The step to show instead of `requested` (not ready): the newest ready one of `completed`
/// between `lastShown` and `requested` in play order (forward, wrapping for a loop), else
/// `lastShown` again. Playback never goes back, nor ahead of the request.
std::int64_t newestReadyStep(std::int64_t stepCount, std::int64_t lastShown, std::int64_t requested,
                             const std::vector<std::int64_t>& completed,
                             const std::function<bool(std::int64_t)>& ready);

} // namespace apbr::renderer
