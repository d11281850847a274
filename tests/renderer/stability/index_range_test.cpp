// Stress: logical sizes whose voxel and brick indices pass 2^32, checked without allocating them:
// the grid and brick index maths, brick occupancy, the frustum's brick list and the I-PBR byte
// estimates of a grid described by metadata alone (a BrickSource that has ranges, no voxels).
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/particles.hpp"
#include "stress_scene.hpp"

namespace apbr::renderer::stress {
namespace {

constexpr std::int64_t k2to32 = std::int64_t{1} << 32;

TEST(IndexStress, GridVoxelCountPastTwoToTheFiftyIsExact) {
  GridGeometry grid;
  grid.dims = {std::int64_t{1} << 20, std::int64_t{1} << 20, std::int64_t{1} << 10};
  EXPECT_EQ(grid.voxelCount(), std::int64_t{1} << 50);
  glm::dvec3 lo, hi;
  grid.worldBounds(lo, hi);
  EXPECT_EQ(hi.x - lo.x, double(std::int64_t{1} << 20));
}

TEST(IndexStress, BrickIndicesPastTwoToTheThirtyTwoRoundTrip) {
  // 2^14 x 2^14 x 2^5 bricks of 64: 2^33 bricks, linear indices up to 2^33 - 1.
  BrickGrid grid{{std::int64_t{1} << 20, std::int64_t{1} << 20, std::int64_t{1} << 11}, 64};
  EXPECT_EQ(grid.count(), std::int64_t{1} << 33);
  const Index3 counts = grid.counts();
  const Index3 last{counts[0] - 1, counts[1] - 1, counts[2] - 1};
  EXPECT_EQ(grid.linear(last), grid.count() - 1);
  for (const std::int64_t linear : {k2to32 - 1, k2to32, k2to32 + 1, 3 * k2to32 / 2 + 12345, grid.count() - 1}) {
    const Index3 b = grid.fromLinear(linear);
    EXPECT_EQ(grid.linear(b), linear);
    for (int a = 0; a < 3; ++a) EXPECT_TRUE(b[a] >= 0 && b[a] < counts[a]) << linear;
  }
  EXPECT_EQ(grid.voxelEnd(last), grid.dims);
  EXPECT_EQ(grid.voxelBegin(last)[2], (std::int64_t{1} << 11) - 64);
}

TEST(IndexStress, ClippedEdgeBricksOfAHugeGrid) {
  BrickGrid grid{{(std::int64_t{1} << 32) + 3, 5, 7}, 64};
  EXPECT_EQ(grid.counts()[0], (std::int64_t{1} << 26) + 1);
  const Index3 last{grid.counts()[0] - 1, 0, 0};
  EXPECT_EQ(grid.voxelBegin(last)[0], std::int64_t{1} << 32);
  EXPECT_EQ(grid.voxelEnd(last)[0], (std::int64_t{1} << 32) + 3);
}

/// Metadata without voxels: every brick's range is [lo, hi] except where `empty` says.
class RangesOnly final : public BrickSource {
public:
  RangesOnly(Index3 dims, std::int64_t brickSize, std::function<bool(const Index3&)> occupied)
      : occupied_(std::move(occupied)) {
    info_.name = "ranges-only";
    info_.grid.dims = dims;
    info_.brickSize = brickSize;
    info_.fields.push_back({"f", ScalarType::Float32, 0.0, 1.0, {}, ""});
  }
  const DatasetInfo& info() const override { return info_; }
  BrickData readBrick(std::size_t, std::int64_t, const Index3&) const override {
    throw DataError("ranges-only source: no voxels (the test must not read any)");
  }
  BrickRange brickRange(std::size_t, std::int64_t, const Index3& brick) const override {
    return occupied_(brick) ? BrickRange{0.0f, 1.0f} : BrickRange{0.0f, 0.0f};
  }

private:
  DatasetInfo info_;
  std::function<bool(const Index3&)> occupied_;
};

TEST(IndexStress, OccupancyAndFrustumOfATwoToTheThirtyThreeVoxelGrid) {
  // 2048^3 voxels (2^33) in 32^3 bricks of 64; only the far corner brick holds data.
  const std::int64_t edge = 2048;
  RangesOnly source({edge, edge, edge}, 64, [](const Index3& b) { return b[0] == 31 && b[1] == 31 && b[2] == 31; });
  const std::vector<FieldLayer> layers{{0, StressScene::rampTf(0.5, 1.0)}};
  const BrickOccupancy occupancy(source, 0, layers);
  // The corner brick and its 7 neighbours inside the grid (the 26-neighbour hull rule).
  EXPECT_EQ(occupancy.occupiedCount(), 8);
  EXPECT_EQ(occupancy.brickOfVoxel(edge - 1, edge - 1, edge - 1), (Index3{31, 31, 31}));
  EXPECT_EQ(occupancy.brickOfVoxel(edge + 5, -7, edge * 4), (Index3{31, 0, 31})); // clamped
  // A camera looking at the far corner from outside sees it; one looking away sees nothing.
  Camera toward;
  toward.eye = glm::dvec3(3000.0);
  toward.target = glm::dvec3(2000.0);
  toward.farPlane = 1e5;
  const FrustumQuery view(toward, 64, 64, source.info().grid);
  EXPECT_FALSE(view.visibleBricks(occupancy).empty());
  Camera away = toward;
  away.target = glm::dvec3(4000.0);
  const FrustumQuery none(away, 64, 64, source.info().grid);
  EXPECT_TRUE(none.visibleBricks(occupancy).empty());
  EXPECT_EQ(view.intersectingBricks(occupancy.grid()).size(), std::size_t(32 * 32 * 32));
}

TEST(IndexStress, ResidencyBytesOfAllBricksPassTwoToTheThirtyTwo) {
  // Every one of 32^3 bricks of 64 (float, 68^3 texels with the apron): 32768 * 1257728 bytes,
  // about 4.1e10, where 32-bit arithmetic would wrap.
  const std::int64_t edge = 2048;
  RangesOnly source({edge, edge, edge}, 64, [](const Index3&) { return true; });
  const std::vector<FieldLayer> layers{{0, StressScene::rampTf(0.5, 1.0)}};
  const BrickOccupancy occupancy(source, 0, layers);
  ASSERT_EQ(occupancy.occupiedCount(), 32768);
  Camera camera;
  camera.eye = glm::dvec3(1024.0, 1024.0, 1e5);
  camera.target = glm::dvec3(1024.0);
  camera.farPlane = 1e6;
  const FrustumQuery frustum(camera, 64, 64, source.info().grid);
  GpuMemoryAccount account("stress", std::int64_t{1} << 40);
  const ResidencyEstimate e = estimateResidency(source.info(), layers, occupancy, frustum, account);
  const std::int64_t slot = residentBrickBytes(source.info().fields[0], source.info().brickGrid());
  EXPECT_EQ(slot, std::int64_t{68} * 68 * 68 * 4);
  EXPECT_EQ(e.visibleBricks, 32768);
  EXPECT_EQ(e.brickBytes, 32768 * slot);
  EXPECT_GT(e.brickBytes, k2to32);
  EXPECT_EQ(e.dataBytes, e.brickBytes + brickTableBytes(32768, 1));
  // 16 bytes per brick for the layer masks and 16 per resident field.
  EXPECT_EQ(brickTableBytes(k2to32, 1), 800 + 32 * k2to32);
}

TEST(IndexStress, ParticleQuantisationOfAHugeGridReadsNoVoxel) {
  RangesOnly source({4096, 4096, 4096}, 256, [](const Index3& b) { return b[2] == 3; });
  const FieldLayer layer{0, StressScene::rampTf(0.5, 1.0)};
  const ScalarQuantisation q = particleScalarQuantisation(source, 0, layer); // readBrick would throw
  EXPECT_EQ(q.low, 0.0f);
  EXPECT_GT(q.scale, 0.0f);
}

} // namespace
} // namespace apbr::renderer::stress
