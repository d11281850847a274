#pragma once
// Min/max over valid voxels, shared by the store writer and MemoryDataset so both agree on what
// "valid" means: NaN is never valid, and in integer fields FieldInfo::missingValue is not either.
#include "apbr/renderer/dataset.hpp"

#include <cstddef>
#include <limits>
#include <optional>

namespace apbr::renderer::store {

struct ValueRange {
  double min = std::numeric_limits<double>::infinity();
  double max = -std::numeric_limits<double>::infinity();

  bool empty() const { return min > max; }
  void merge(const ValueRange& other);
  /// NaN, NaN when empty (the BrickRange spelling of "all missing").
  BrickRange toBrickRange() const;
};

/// Extends `range` by `count` voxels of `type` starting at `data` (unaligned is fine).
void accumulateRange(ScalarType type, const std::byte* data, std::size_t count, std::optional<double> missingValue,
                     ValueRange& range);

} // namespace apbr::renderer::store
