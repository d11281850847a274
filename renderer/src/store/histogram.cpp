#include "apbr/renderer/histogram.hpp"

#include "apbr/renderer/errors.hpp"
#include "store/store_layout.hpp"

#include <algorithm>
#include <cmath>
#include <string>

namespace apbr::renderer {

FieldHistogram computeHistogram(BrickCache& bricks, std::size_t field, std::int64_t step, int bins) {
  const DatasetInfo& info = bricks.source().info();
  if (field >= info.fields.size()) throw RequestError("histogram: the dataset has no field " + std::to_string(field));
  if (step < 0 || step >= info.stepCount())
    throw RequestError("histogram: step " + std::to_string(step) + " is outside 0.." +
                       std::to_string(info.stepCount() - 1));
  if (bins < 1 || bins > kMaxHistogramBins)
    throw RequestError("histogram: bins must be in 1.." + std::to_string(kMaxHistogramBins));
  const FieldInfo& fieldInfo = info.fields[field];
  FieldHistogram histogram;
  histogram.bins.assign(static_cast<std::size_t>(bins), 0);
  double lo = fieldInfo.valueMin, hi = fieldInfo.valueMax;
  if (!std::isfinite(lo) || !std::isfinite(hi) || hi < lo) {
    // A field without data: every bin empty over a nominal range.
    histogram.range = {0.0, 1.0};
    return histogram;
  }
  // A constant field still needs a bin width; [v, v + 1) keeps v in the first bin.
  if (hi == lo) hi = lo + 1.0;
  histogram.range = {lo, hi};
  const double scale = double(bins) / (hi - lo);
  auto count = [&](double v, std::int64_t voxels) {
    // Values outside the recorded range (a store written by another tool) go to the nearest
    // end bin rather than being lost.
    const auto bin = static_cast<std::int64_t>(std::floor((v - lo) * scale));
    histogram.bins[static_cast<std::size_t>(std::clamp<std::int64_t>(bin, 0, bins - 1))] += voxels;
    histogram.voxels += voxels;
  };
  // The store's value counts of the step, where it keeps them, make the same histogram without
  // a brick read.
  if (const std::vector<std::int64_t> codes = bricks.source().valueCounts(field, step); !codes.empty()) {
    for (std::size_t c = 0; c < codes.size(); ++c) {
      const double v = store::codeValue(fieldInfo.type, static_cast<std::int64_t>(c));
      if (codes[c] > 0 && !(fieldInfo.missingValue && v == *fieldInfo.missingValue)) count(v, codes[c]);
    }
    return histogram;
  }
  const BrickGrid grid = info.brickGrid();
  const bool keep = bricks.levelCount() == 1;
  for (std::int64_t b = 0; b < grid.count(); ++b) {
    const Index3 brick = grid.fromLinear(b);
    // The store's per-brick range says, without a read, that a brick holds no valid voxel.
    if (bricks.source().brickRange(field, step, brick).allMissing()) continue;
    const BrickKey key{field, step, brick};
    const auto data = keep ? bricks.get(key) : bricks.getUncached(key);
    const Index3 begin = grid.voxelBegin(brick), end = grid.voxelEnd(brick);
    for (std::int64_t z = 0; z < end[2] - begin[2]; ++z)
      for (std::int64_t y = 0; y < end[1] - begin[1]; ++y)
        for (std::int64_t x = 0; x < end[0] - begin[0]; ++x) {
          const double v = data->value(x, y, z);
          if (std::isnan(v) || (fieldInfo.missingValue && v == *fieldInfo.missingValue)) continue;
          count(v, 1);
        }
  }
  return histogram;
}

} // namespace apbr::renderer
