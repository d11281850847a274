#pragma once
// Voxel-value histograms of one field at one step, for the transfer-function editor: equal-width
// bins over the field's range (FieldInfo::valueMin .. valueMax, over all steps, so that the bins
// of different steps line up), valid voxels only (NaN and an integer field's missingValue are
// not counted, as everywhere in the store).
#include "apbr/renderer/brick_cache.hpp"

#include <array>
#include <cstddef>
#include <cstdint>
#include <vector>

namespace apbr::renderer {

struct FieldHistogram {
  std::vector<std::int64_t> bins;        // voxel counts, equal-width bins over range
  std::array<double, 2> range{0.0, 1.0}; // [lo, hi]; a field with one value gets [v, v + 1)
  std::int64_t voxels = 0;               // valid voxels counted (the sum of bins)
};

inline constexpr int kMaxHistogramBins = 4096;

/// Reads every brick of `field` at `step` through `bricks` (so that the render path's cache
/// serves and keeps them) and counts its valid voxels; a value v lands in bin
/// floor((v - lo) / (hi - lo) * bins), hi itself in the last bin. Throws RequestError for a
/// field or step the dataset lacks or `bins` outside 1..kMaxHistogramBins, DataError for an
/// unreadable brick.
FieldHistogram computeHistogram(BrickCache& bricks, std::size_t field, std::int64_t step, int bins);

} // namespace apbr::renderer
