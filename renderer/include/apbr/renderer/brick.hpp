#pragma once
// A brick of voxels in its stored element type, and the read-only interface every bricked
// data source (the Zarr store, an in-memory dataset in tests) implements.
#include "apbr/renderer/dataset.hpp"

#include <cstddef>
#include <cstring>
#include <memory>
#include <vector>

namespace apbr::renderer {

/// One brick of one field at one step. Always brickSize^3 voxels (x fastest, then y, then z), as
/// Zarr stores edge chunks: voxels past the grid's end hold the fill value and are never read.
class BrickData {
public:
  BrickData() = default;
  BrickData(ScalarType type, std::int64_t edge);

  ScalarType type() const { return type_; }
  std::int64_t edge() const { return edge_; }
  std::size_t voxelCount() const { return static_cast<std::size_t>(edge_ * edge_ * edge_); }
  std::size_t byteSize() const { return bytes_.size(); }
  std::byte* data() { return bytes_.data(); }
  const std::byte* data() const { return bytes_.data(); }

  /// Voxel (x, y, z) of the brick as a double (NaN stays NaN; integer missing values are the
  /// caller's to recognise through FieldInfo::missingValue).
  double value(std::int64_t x, std::int64_t y, std::int64_t z) const { return valueAt(linear(x, y, z)); }
  double valueAt(std::size_t index) const;
  std::size_t linear(std::int64_t x, std::int64_t y, std::int64_t z) const {
    return static_cast<std::size_t>((z * edge_ + y) * edge_ + x);
  }

private:
  ScalarType type_ = ScalarType::UInt8;
  std::int64_t edge_ = 0;
  std::vector<std::byte> bytes_;
};

/// Read-only access to a bricked, time-varying dataset. Implementations are safe to call from
/// several threads at once.
class BrickSource {
public:
  virtual ~BrickSource() = default;
  virtual const DatasetInfo& info() const = 0;
  /// Reads one brick; throws DataError if it is missing or corrupt.
  virtual BrickData readBrick(std::size_t field, std::int64_t step, const Index3& brick) const = 0;
  /// Min/max of one brick's valid voxels, from the store's metadata (no voxel read).
  virtual BrickRange brickRange(std::size_t field, std::int64_t step, const Index3& brick) const = 0;

  // Levels of detail (zarr_store.hpp: level l + 1 is the 2 x 2 x 2 box mean of level l, its
  // grid levelGrid(info().grid, l), bricks of brickSize^3 voxels at every level). A source
  // without a pyramid has one level, level 0, which is readBrick() / brickRange().
  virtual int levelCount() const { return 1; }
  /// One brick of level `level`; throws RequestError for a level the source does not have.
  virtual BrickData readLevelBrick(std::size_t field, std::int64_t step, int level, const Index3& brick) const;
  /// Min/max of every level-0 voxel the brick of `level` covers (so a brick skipped by it hides
  /// no finer voxel); throws RequestError for a level the source does not have.
  virtual BrickRange levelBrickRange(std::size_t field, std::int64_t step, int level, const Index3& brick) const;
  /// Which level of a pyramid this source presents: 0 for a dataset itself, l for the view of
  /// level l (level_of_detail.hpp's LevelSource).
  virtual int presentedLevel() const { return 0; }
  /// How many level-0 voxels of `field` at `step` hold each stored code of an integer field
  /// (code c is the value c, int16's c - 32768), missing values included, where the source keeps
  /// them (a store's value_counts); empty where it does not. A histogram reads them instead of
  /// every brick of the step.
  virtual std::vector<std::int64_t> valueCounts(std::size_t /*field*/, std::int64_t /*step*/) const { return {}; }
};

} // namespace apbr::renderer
