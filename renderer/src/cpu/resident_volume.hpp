#pragma once
// The CPU back end's copy of the voxels it samples: one block per occupied brick and field, in
// the field's stored type, holding the brick and a margin of kBlockMargin voxels on every side
// (clamped to the grid's edge, so reads past a face repeat the edge voxel as the reference's
// clamp-to-edge does). Every sample whose lower interpolation corner lies in the brick, with
// its central differences, reads only this block: no brick boundary test in the inner loop.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/gpu_memory.hpp"

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <vector>

namespace apbr::renderer::cpu {

/// Below a brick a sample's lower corner may sit at -1 (the box starts at -0.5) and its central
/// difference reads one further; above, trilinear reads +1 and the difference +2.
inline constexpr std::int64_t kBlockMargin = 2;

/// Empty space inside a brick is skipped by cells of this many voxels a side (or the largest of
/// 4, 2 dividing the brick size; the whole brick if none does): an 8^3 cell of a 64^3 brick
/// skips the air around a head that its brick, which also holds skin, cannot.
std::int64_t skipCellSize(std::int64_t brickSize);

struct VoxelBlock {
  ScalarType type = ScalarType::UInt8;
  std::int64_t edge = 0;            // brick size + 2 margins
  std::array<std::int64_t, 3> origin{}; // grid voxel of block voxel (0, 0, 0)
  /// The block holds a voxel the fast path cannot take: NaN, +-Inf, or the field's missing value.
  bool special = false;
  /// Per skip cell (x fastest, skipCellSize voxels a side): the range of every voxel the
  /// trilinear value of a sample whose lower corner lies in the cell reads, so a TF that is zero
  /// on it makes every such sample's alpha zero. Empty for special blocks.
  std::vector<float> cellLow, cellHigh;
  std::vector<std::byte> bytes;
  const void* data() const { return bytes.data(); }
};

/// Bytes one block of a field of `type` is charged: its voxels in the stored type, brick edge +
/// 2 margins a side, and its skip cells' ranges (two floats a cell; a special block has none,
/// but is charged the same, so the charge is known before the block is built).
std::int64_t blockBytes(ScalarType type, std::int64_t brickSize);
/// Bytes of the block table: a pointer per brick and dataset field, charged with the first
/// blocks and released with the last (clear()).
std::int64_t blockTableBytes(const DatasetInfo& info);

/// The blocks of one source and step: per field, per brick (BrickGrid::linear), or null.
class ResidentVolume {
public:
  ResidentVolume(GpuMemoryAccount& account, const BrickSource* source, std::int64_t step);
  ~ResidentVolume(); // releases every charge
  ResidentVolume(const ResidentVolume&) = delete;
  ResidentVolume& operator=(const ResidentVolume&) = delete;

  bool matches(const BrickSource* source, std::int64_t step) const { return source == source_ && step == step_; }
  /// Makes exactly the blocks `needed` resident (per field: a flag per brick), reading bricks
  /// through `cache`, building the missing ones on `threads` threads and freeing the others.
  /// Throws GpuBudgetExceeded (after freeing every block: nothing stays charged) when the
  /// account cannot hold them.
  void update(BrickCache& cache, const std::vector<std::vector<std::uint8_t>>& needed);
  const VoxelBlock* block(std::size_t field, std::int64_t brick) const {
    return blocks_[field][static_cast<std::size_t>(brick)].get();
  }
  std::int64_t residentBlocks() const { return count_; }
  /// Charged now: the blocks (blockBytes each) and the table.
  std::int64_t bytes() const { return bytes_ + tableBytes_; }
  void clear(); // frees every block and releases the table

private:
  std::unique_ptr<VoxelBlock> build(BrickCache& cache, std::size_t field, const Index3& brick) const;

  GpuMemoryAccount& account_;
  const BrickSource* source_;
  std::int64_t step_;
  std::vector<std::vector<std::unique_ptr<VoxelBlock>>> blocks_;
  std::int64_t count_ = 0;
  std::int64_t bytes_ = 0;      // the blocks
  std::int64_t tableBytes_ = 0; // blocks_ itself
};

} // namespace apbr::renderer::cpu
