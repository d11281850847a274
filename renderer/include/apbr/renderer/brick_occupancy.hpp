#pragma once
// Which bricks of one step can contribute anything under the current TFs: the one empty-space
// rule every renderer (reference, I-PBR, O-PBR) and the adaptive controller's S_D share.
#include "apbr/renderer/brick.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <vector>

namespace apbr::renderer {

/// One field as drawn in a scene: which field of the source and its TF.
struct FieldLayer {
  std::size_t field = 0;
  TransferFunction tf;
};

/// A brick is occupied for a layer when the layer's TF has non-zero alpha anywhere on the hull
/// of the value ranges of the brick and its 26 neighbours. A sample whose lower interpolation
/// corner lies in brick b reads voxels of b and of the one-voxel margin around it (trilinear: +1;
/// central differences: -1..+2), all inside that neighbourhood, and its interpolated value lies
/// inside the hull; so in an unoccupied brick every sample's alpha is exactly zero and skipping
/// it changes nothing. (Testing the brick's own range is not enough: between a brick of 0s and a
/// brick of 200s a sample takes 100, where the TF may be opaque.)
class BrickOccupancy {
public:
  BrickOccupancy(const BrickSource& source, std::int64_t step, const std::vector<FieldLayer>& layers);

  const BrickGrid& grid() const { return grid_; }
  bool occupied(const Index3& brick) const { return occupied_[static_cast<std::size_t>(grid_.linear(brick))] != 0; }
  bool occupied(std::size_t layer, const Index3& brick) const {
    return (occupied_[static_cast<std::size_t>(grid_.linear(brick))] >> layer) & 1u;
  }
  /// Brick holding voxel (clamped into the grid) of the sample's lower interpolation corner.
  Index3 brickOfVoxel(std::int64_t x, std::int64_t y, std::int64_t z) const;
  std::int64_t occupiedCount() const { return occupiedCount_; }

private:
  BrickGrid grid_;
  std::vector<std::uint32_t> occupied_; // bit per layer (at most 32 layers)
  std::int64_t occupiedCount_ = 0;
};

} // namespace apbr::renderer
