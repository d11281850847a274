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

/// Counts the valid voxels of `field` at `step` (level 0): from the source's value counts where
/// it keeps them (an integer field of a store, zarr_store.hpp: no brick is read), else by reading
/// every brick through `bricks`. A source of one level keeps them in the cache (the renders that follow read the same
/// bricks); a multiscale source does not (BrickCache::getUncached): its zoomed-out views draw
/// coarse levels, and a step's level 0 may be larger than the whole cache (the seed's 2.5 GB
/// against 2 GiB), so keeping it would only evict what the renders use; a value v lands in bin
/// floor((v - lo) / (hi - lo) * bins), hi itself in the last bin. Throws RequestError for a
/// field or step the dataset lacks or `bins` outside 1..kMaxHistogramBins, DataError for an
/// unreadable brick.
FieldHistogram computeHistogram(BrickCache& bricks, std::size_t field, std::int64_t step, int bins);

} // namespace apbr::renderer
