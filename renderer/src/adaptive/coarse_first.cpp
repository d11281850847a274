// Coarse first: the level of detail I-PBR draws while the chosen level's bricks are read ahead,
// coarsest first and nearest the eye first (AdaptiveRenderer::Impl, adaptive_renderer_impl.hpp).
#include "adaptive/adaptive_renderer_impl.hpp"

#include <optional>
#include <vector>

namespace apbr::renderer {

std::vector<BrickKey> AdaptiveRenderer::Impl::levelKeys(const AdaptiveFrameRequest& r, FrameViews& views, int level) {
  const FrameView& view = views.at(level);
  const BrickGrid& grid = view.occupancy.grid();
  std::vector<BrickKey> keys =
      prefetchKeys(nearestFirst(r.camera, view.grid(), grid, view.visible), r.layers, r.step, grid);
  for (BrickKey& key : keys) key.level = level;
  return keys;
}

int AdaptiveRenderer::Impl::streamLevel(const AdaptiveFrameRequest& r, FrameViews& views, int chosen, bool& requested) {
  const int coarsest = bricks.levelCount() - 1;
  if (!settings.lod.enabled || !settings.lod.coarseFirst || r.playing || chosen >= coarsest) {
    streamingView.reset();
    return chosen;
  }
  const StreamView here{r.camera, r.step, layersNow, r.sceneRevision, chosen};
  if (settledView == here) return chosen; // resident since: its bricks are the back end's now
  // Each level's keys once per frame (a sort and a neighbour walk over its visible bricks).
  std::vector<std::optional<std::vector<BrickKey>>> keysOf(static_cast<std::size_t>(coarsest + 1));
  const auto keys = [&](int level) -> const std::vector<BrickKey>& {
    std::optional<std::vector<BrickKey>>& k = keysOf[static_cast<std::size_t>(level)];
    if (!k) k = levelKeys(r, views, level);
    return *k;
  };
  const std::vector<BrickKey>& wanted = keys(chosen);
  const auto settle = [&] {
    streamingView.reset();
    settledView = here;
    return chosen;
  };
  if (bricks.holdsAll(wanted)) return settle();
  if (streamingView == here) {
    const bool ended = prefetcher.waitIdle(settings.lod.streamWaitSeconds, r.cancelled);
    if (ended || bricks.holdsAll(wanted)) return settle();
  } else {
    std::vector<BrickKey> queue; // the coarsest level first, the chosen one last
    for (int level = coarsest; level >= chosen; --level)
      queue.insert(queue.end(), keys(level).begin(), keys(level).end());
    prefetcher.request(std::move(queue));
    streamingView = here;
    requested = true;
  }
  for (int level = chosen + 1; level < coarsest; ++level)
    if (bricks.holdsAll(keys(level))) return level;
  return coarsest;
}

} // namespace apbr::renderer
