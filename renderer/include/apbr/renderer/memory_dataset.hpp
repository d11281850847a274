#pragma once
// A dataset held in RAM: for tests, tools and small generated inputs. Implements BrickSource, and
// hands out SlabReaders so it can be written to a store.
#include "apbr/renderer/brick.hpp"
#include "apbr/renderer/volume_input.hpp"

#include <memory>
#include <span>
#include <vector>

namespace apbr::renderer {

class MemoryDataset final : public BrickSource {
public:
  /// Allocates every field's every step, zero-filled (field value ranges are left as given).
  explicit MemoryDataset(DatasetInfo info);

  const DatasetInfo& info() const override { return info_; }
  /// The brick, padded past the grid's end with zeros as a Zarr edge chunk is with its fill value.
  BrickData readBrick(std::size_t field, std::int64_t step, const Index3& brick) const override;
  /// Computed from the voxels on each call (NaN voxels, and integer missing values, ignored).
  BrickRange brickRange(std::size_t field, std::int64_t step, const Index3& brick) const override;

  void set(std::size_t field, std::int64_t step, const Index3& voxel, double value);
  double get(std::size_t field, std::int64_t step, const Index3& voxel) const;
  /// The raw voxels of one field's step, x fastest, in the field's type.
  std::span<std::byte> voxels(std::size_t field, std::int64_t step);
  std::span<const std::byte> voxels(std::size_t field, std::int64_t step) const;
  /// Sets each field's valueMin/valueMax from its data (all steps), as a store writer would.
  void updateValueRanges();
  /// A reader over one field's step; it refers to this dataset, which must outlive it.
  std::unique_ptr<SlabReader> slabReader(std::size_t field, std::int64_t step) const;

private:
  std::size_t offset(const Index3& voxel) const;
  DatasetInfo info_;
  std::vector<std::vector<std::byte>> data_; // [field * steps + step]
};

} // namespace apbr::renderer
