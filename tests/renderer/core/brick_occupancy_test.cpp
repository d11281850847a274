#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/errors.hpp"

#include <gtest/gtest.h>

#include <map>

using namespace apbr::renderer;

namespace {

// A source that only knows brick ranges: occupancy never reads voxels.
class RangeSource final : public BrickSource {
public:
  explicit RangeSource(Index3 dims) {
    info_.grid.dims = dims;
    info_.brickSize = 8;
    info_.fields = {{"f", ScalarType::UInt8, 0, 255, std::nullopt, ""}};
  }
  const DatasetInfo& info() const override { return info_; }
  BrickData readBrick(std::size_t, std::int64_t, const Index3&) const override { throw DataError("not used"); }
  BrickRange brickRange(std::size_t, std::int64_t, const Index3& b) const override {
    auto it = ranges_.find(b);
    return it == ranges_.end() ? BrickRange{0.0f, 0.0f} : it->second;
  }
  std::map<Index3, BrickRange> ranges_;

private:
  DatasetInfo info_;
};

// Opaque only around 100: bricks of 0s and of 200s are each empty on their own.
TransferFunction bandAt100() {
  return TransferFunction({{0, glm::dvec3(1)}}, {{0, 0.0}, {90, 0.0}, {100, 0.8}, {110, 0.0}, {255, 0.0}}, 1.0);
}

} // namespace

TEST(BrickOccupancy, ABrickIsOccupiedWhenItsNeighbourhoodHullMeetsTheTf) {
  RangeSource source({32, 8, 8}); // 4 bricks along x
  source.ranges_[{2, 0, 0}] = {200.0f, 200.0f};
  const BrickOccupancy occupancy(source, 0, {{0, bandAt100()}});
  // Samples between brick 1 (0s) and brick 2 (200s) take 100: both must be kept.
  EXPECT_TRUE(occupancy.occupied({1, 0, 0}));
  EXPECT_TRUE(occupancy.occupied({2, 0, 0}));
  EXPECT_TRUE(occupancy.occupied({3, 0, 0}));
  EXPECT_FALSE(occupancy.occupied({0, 0, 0})) << "brick 0 only borders 0s";
  EXPECT_EQ(occupancy.occupiedCount(), 3);
}

TEST(BrickOccupancy, AllMissingBricksAndZeroAlphaAreEmpty) {
  RangeSource source({16, 16, 16});
  for (std::int64_t z = 0; z < 2; ++z)
    for (std::int64_t y = 0; y < 2; ++y)
      for (std::int64_t x = 0; x < 2; ++x) source.ranges_[{x, y, z}] = {NAN, NAN};
  const BrickOccupancy missing(source, 0, {{0, TransferFunction({{0, glm::dvec3(1)}}, {{0, 1.0}}, 1.0)}});
  EXPECT_EQ(missing.occupiedCount(), 0);
  RangeSource zeros({16, 16, 16});
  const BrickOccupancy transparent(zeros, 0, {{0, TransferFunction({{0, glm::dvec3(1)}}, {{0, 0.0}}, 1.0)}});
  EXPECT_EQ(transparent.occupiedCount(), 0);
}

TEST(BrickOccupancy, LayersAreTrackedSeparately) {
  RangeSource source({16, 8, 8});
  source.ranges_[{1, 0, 0}] = {100.0f, 100.0f};
  const TransferFunction none({{0, glm::dvec3(1)}}, {{0, 0.0}}, 1.0);
  const BrickOccupancy occupancy(source, 0, {{0, none}, {0, bandAt100()}});
  EXPECT_FALSE(occupancy.occupied(0, {1, 0, 0}));
  EXPECT_TRUE(occupancy.occupied(1, {1, 0, 0}));
  EXPECT_TRUE(occupancy.occupied({1, 0, 0}));
  EXPECT_EQ(occupancy.brickOfVoxel(-3, 7, 100), (Index3{0, 0, 0})) << "voxels clamp into the grid";
}
