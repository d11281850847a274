#pragma once
// The downsampling filter of the multiscale store (zarr_store.hpp): one coarse level built slice by
// slice from the level above it, as the 2 x 2 x 2 box mean of the level-0 voxels it covers.
//
// Each coarse voxel keeps the sum and the count of the valid level-0 voxels under it, and a level
// passes these (not its rounded values) to the next, so a voxel of any level is the mean of all
// the level-0 voxels it covers, rounded once to the stored type. At an odd edge the mean is over
// the voxels that exist. Missing voxels (NaN, FieldInfo::missingValue) count for nothing; a coarse
// voxel with none valid is missing.
#include "apbr/renderer/zarr_store.hpp"

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <vector>

namespace apbr::renderer::store {

class BoxMeanLevel {
public:
  /// A coarse level under a finer one of `fineDims` (levelDims(fineDims, 1)).
  explicit BoxMeanLevel(const Index3& fineDims);

  const Index3& dims() const { return dims_; }
  std::size_t sliceVoxels() const { return sum_.size(); }

  /// Adds fine slice `z` (the next in order; fineDims[0] * fineDims[1] voxels) given as stored
  /// values of `type` (level 0) or as the sums and counts of the level above. Returns true when
  /// it completes coarse slice z / 2 (z odd, or the last fine slice); the caller then takes it
  /// (sums(), counts(), storeSlice()) and calls clear() before the next add.
  bool addStored(std::int64_t z, std::span<const std::byte> slice, ScalarType type, std::optional<double> missingValue);
  bool addSums(std::int64_t z, std::span<const double> sums, std::span<const double> counts);

  std::span<const double> sums() const { return sum_; }
  std::span<const double> counts() const { return count_; }
  /// The completed coarse slice in `type` (sliceVoxels() values into `out`): each voxel its mean,
  /// rounded to the nearest integer for integer types, or the missing marker where nothing valid.
  void storeSlice(ScalarType type, std::optional<double> missingValue, std::span<std::byte> out) const;
  void clear();

private:
  bool completes(std::int64_t z) const { return (z & 1) == 1 || z == fineDims_[2] - 1; }

  Index3 fineDims_;
  Index3 dims_;
  std::vector<double> sum_;
  std::vector<double> count_;
};

/// The stored value of a mean: `mean` rounded to the nearest integer of `type` (or to float32). An
/// integer mean that rounds onto the missing marker moves one step toward the unrounded mean's
/// side: the inputs are integers other than the marker with the mean between them, so some
/// input lies on that side and the value stays inside their range.
double storedMean(ScalarType type, double mean, std::optional<double> missingValue);

} // namespace apbr::renderer::store
