#include "apbr/renderer/brick_occupancy.hpp"

#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <cmath>

namespace apbr::renderer {

BrickOccupancy::BrickOccupancy(const BrickSource& source, std::int64_t step, const std::vector<FieldLayer>& layers)
    : grid_(source.info().brickGrid()) {
  APBR_CHECK(layers.size() <= 32, "at most 32 field layers");
  const Index3 counts = grid_.counts();
  const auto n = static_cast<std::size_t>(grid_.count());
  occupied_.assign(n, 0);
  std::vector<BrickRange> ranges(n);
  for (std::size_t layer = 0; layer < layers.size(); ++layer) {
    for (std::size_t b = 0; b < n; ++b)
      ranges[b] = source.brickRange(layers[layer].field, step, grid_.fromLinear(static_cast<std::int64_t>(b)));
    for (std::size_t b = 0; b < n; ++b) {
      const Index3 c = grid_.fromLinear(static_cast<std::int64_t>(b));
      double lo = INFINITY, hi = -INFINITY;
      for (std::int64_t dz = -1; dz <= 1; ++dz)
        for (std::int64_t dy = -1; dy <= 1; ++dy)
          for (std::int64_t dx = -1; dx <= 1; ++dx) {
            const Index3 nb{c[0] + dx, c[1] + dy, c[2] + dz};
            if (nb[0] < 0 || nb[1] < 0 || nb[2] < 0 || nb[0] >= counts[0] || nb[1] >= counts[1] || nb[2] >= counts[2])
              continue;
            const BrickRange& r = ranges[static_cast<std::size_t>(grid_.linear(nb))];
            if (r.allMissing()) continue;
            lo = std::min(lo, double(r.min));
            hi = std::max(hi, double(r.max));
          }
      if (lo <= hi && layers[layer].tf.maxAlpha(lo, hi) > 0.0) occupied_[b] |= 1u << layer;
    }
  }
  occupiedCount_ = std::count_if(occupied_.begin(), occupied_.end(), [](std::uint32_t v) { return v != 0; });
}

Index3 BrickOccupancy::brickOfVoxel(std::int64_t x, std::int64_t y, std::int64_t z) const {
  const Index3 v{x, y, z};
  Index3 b{};
  for (int a = 0; a < 3; ++a) b[a] = std::clamp<std::int64_t>(v[a], 0, grid_.dims[a] - 1) / grid_.brickSize;
  return b;
}

} // namespace apbr::renderer
