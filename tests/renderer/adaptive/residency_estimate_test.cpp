#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/errors.hpp"

#include <gtest/gtest.h>

#include <functional>
#include <vector>

using namespace apbr::renderer;

namespace {

// A dataset that only knows brick ranges, set per field by a function: S_D never reads voxels.
class RangeSource final : public BrickSource {
public:
  RangeSource(Index3 dims, std::int64_t brickSize, std::vector<FieldInfo> fields) {
    info_.grid.dims = dims;
    info_.brickSize = brickSize;
    info_.fields = std::move(fields);
  }
  const DatasetInfo& info() const override { return info_; }
  BrickData readBrick(std::size_t, std::int64_t, const Index3&) const override {
    throw DataError("S_D must not read voxels");
  }
  BrickRange brickRange(std::size_t field, std::int64_t, const Index3& b) const override {
    return range ? range(field, b) : BrickRange{100.0f, 100.0f};
  }
  std::function<BrickRange(std::size_t, const Index3&)> range;

private:
  DatasetInfo info_;
};

FieldInfo field(const char* name, ScalarType type) { return {name, type, 0, 255, std::nullopt, ""}; }

// Opaque only around 100.
TransferFunction bandAt100() {
  return TransferFunction({{0, glm::dvec3(1)}}, {{0, 0.0}, {90, 0.0}, {100, 0.8}, {110, 0.0}, {255, 0.0}}, 1.0);
}

Camera framing(const GridGeometry& grid, double aspect) {
  glm::dvec3 lo, hi;
  grid.worldBounds(lo, hi);
  return frameBox(lo, hi, aspect);
}

} // namespace

TEST(ResidencyEstimate, SlotBytesAreTheBrickEdgePlusApronInTheResidentTexelFormat) {
  const BrickGrid grid{{256, 256, 256}, 32};
  EXPECT_EQ(residentBrickBytes(field("a", ScalarType::UInt8), grid), 36 * 36 * 36);
  EXPECT_EQ(residentBrickBytes(field("a", ScalarType::UInt16), grid), 36 * 36 * 36 * 2);
  EXPECT_EQ(residentBrickBytes(field("a", ScalarType::Int16), grid), 36 * 36 * 36 * 4);
  EXPECT_EQ(residentBrickBytes(field("a", ScalarType::Float32), grid), 36 * 36 * 36 * 4);
  FieldInfo masked = field("a", ScalarType::UInt8);
  masked.missingValue = 0.0;
  EXPECT_EQ(residentBrickBytes(masked, grid), 36 * 36 * 36 * 4) << "missing voxels become NaN in R32F";
  // A grid thinner than a brick: slots are clipped to it.
  EXPECT_EQ(residentBrickBytes(field("a", ScalarType::UInt8), BrickGrid{{10, 64, 3}, 32}), 14 * 36 * 7);
  EXPECT_EQ(brickTableBytes(512, 2), 800 + 16 * 512 * 3);
}

TEST(ResidencyEstimate, FramedVolumeCountsEveryOccupiedBrickOnce) {
  RangeSource source({256, 256, 256}, 32, {field("density", ScalarType::UInt8)});
  // Two layers drawing the same field: its bricks are resident once.
  const std::vector<FieldLayer> layers{{0, bandAt100()}, {0, bandAt100()}};
  const BrickOccupancy occupancy(source, 0, layers);
  const FrustumQuery frustum(framing(source.info().grid, 1.0), 512, 512, source.info().grid);
  GpuMemoryAccount account("test", std::int64_t{1} << 30);
  const ResidencyEstimate e = estimateResidency(source.info(), layers, occupancy, frustum, account);
  EXPECT_EQ(e.bricks, 512);
  EXPECT_EQ(e.occupiedBricks, 512);
  EXPECT_EQ(e.intersectingBricks, 512);
  EXPECT_EQ(e.visibleBricks, 512);
  EXPECT_EQ(e.residentSlots, 512);
  EXPECT_EQ(e.brickBytes, 512 * 36 * 36 * 36);
  EXPECT_EQ(e.tableBytes, brickTableBytes(512, 1));
  EXPECT_EQ(e.dataBytes, e.brickBytes + e.tableBytes);
  EXPECT_EQ(e.gpuBytes, std::int64_t{1} << 30);
}

TEST(ResidencyEstimate, EmptyBricksAreNeverCounted) {
  RangeSource source({256, 256, 256}, 32, {field("density", ScalarType::UInt8)});
  // Only the half x < 128 holds 100s; the hull rule keeps one more brick column (x = 4).
  source.range = [](std::size_t, const Index3& b) { return b[0] < 4 ? BrickRange{100.0f, 100.0f} : BrickRange{0.0f, 0.0f}; };
  const std::vector<FieldLayer> layers{{0, bandAt100()}};
  const BrickOccupancy occupancy(source, 0, layers);
  const FrustumQuery frustum(framing(source.info().grid, 1.0), 512, 512, source.info().grid);
  GpuMemoryAccount account("test", std::int64_t{1} << 30);
  const ResidencyEstimate e = estimateResidency(source.info(), layers, occupancy, frustum, account);
  EXPECT_EQ(e.occupiedBricks, 5 * 64);
  EXPECT_EQ(e.visibleBricks, 5 * 64);
  EXPECT_EQ(e.brickBytes, 5 * 64 * 36 * 36 * 36);
}

TEST(ResidencyEstimate, EachFieldIsCountedWhereALayerDrawingItIsOccupied) {
  // uint8 "a" occupied everywhere; float "b" only in the brick column x = 0 (and, by the hull,
  // x = 1): b's slots are four bytes a texel and exist only there.
  RangeSource source({64, 32, 32}, 16, {field("a", ScalarType::UInt8), field("b", ScalarType::Float32)});
  source.range = [](std::size_t f, const Index3& b) {
    return f == 0 || b[0] == 0 ? BrickRange{100.0f, 100.0f} : BrickRange{0.0f, 0.0f};
  };
  const std::vector<FieldLayer> layers{{1, bandAt100()}, {0, bandAt100()}};
  const BrickOccupancy occupancy(source, 0, layers);
  const FrustumQuery frustum(framing(source.info().grid, 1.0), 256, 256, source.info().grid);
  GpuMemoryAccount account("test", std::int64_t{1} << 30);
  const ResidencyEstimate e = estimateResidency(source.info(), layers, occupancy, frustum, account);
  const BrickGrid grid = source.info().brickGrid(); // 4 x 2 x 2 bricks
  EXPECT_EQ(e.visibleBricks, 16);
  EXPECT_EQ(e.residentSlots, 16 + 8);
  EXPECT_EQ(e.brickBytes, 16 * 20 * 20 * 20 + 8 * 20 * 20 * 20 * 4);
  EXPECT_EQ(e.tableBytes, brickTableBytes(grid.count(), 2));
}

TEST(ResidencyEstimate, ZoomingInOnALargeVolumeShrinksSd) {
  RangeSource source({256, 256, 256}, 32, {field("density", ScalarType::UInt8)});
  const std::vector<FieldLayer> layers{{0, bandAt100()}};
  const BrickOccupancy occupancy(source, 0, layers);
  const GridGeometry& grid = source.info().grid;
  GpuMemoryAccount account("test", std::int64_t{1} << 30);
  // From the framing camera, walk towards the volume's centre: ever fewer bricks in view.
  const Camera framed = framing(grid, 1.0);
  std::vector<ResidencyEstimate> path;
  for (double f : {0.0, 0.4, 0.7, 0.85, 0.95}) {
    Camera camera = framed;
    camera.eye = framed.eye + f * (framed.target - framed.eye);
    camera.nearPlane = 0.5;
    const FrustumQuery frustum(camera, 512, 512, grid);
    path.push_back(estimateResidency(source.info(), layers, occupancy, frustum, account));
  }
  for (std::size_t i = 1; i < path.size(); ++i) {
    EXPECT_LE(path[i].dataBytes, path[i - 1].dataBytes) << "step " << i;
  }
  const std::int64_t first = path.front().visibleBricks, last = path.back().visibleBricks;
  EXPECT_EQ(first, 512);
  EXPECT_LT(last, 512 / 4) << "close to the centre only a fraction of the volume is in view";
}

TEST(ResidencyEstimate, SGpuIsWhatANewResidencyMayTake) {
  GpuMemoryAccount account("session", 1000);
  EXPECT_EQ(gpuBytesForBricks(account), 1000);
  account.charge(GpuMemoryUse::Bricks, 300);
  account.charge(GpuMemoryUse::Particles, 200);
  EXPECT_EQ(account.available(), 500);
  EXPECT_EQ(gpuBytesForBricks(account), 800) << "the resident bricks are replaced, not added to";
  EXPECT_EQ(gpuBytesForBricks(account, 100), 400) << "the driver's free memory, where known, also bounds it";
  EXPECT_EQ(gpuBytesForBricks(account, 10000), 800);
  account.setLimit(400); // below what is used: available() is 0
  EXPECT_EQ(gpuBytesForBricks(account), 200);
  account.release(GpuMemoryUse::Bricks, 300);
  account.release(GpuMemoryUse::Particles, 200);

  GpuMemoryAccount server("server", 600);
  GpuMemoryAccount other("other", 1000, &server);
  GpuMemoryAccount mine("mine", 1000, &server);
  other.charge(GpuMemoryUse::Particles, 250);
  mine.charge(GpuMemoryUse::Bricks, 100);
  EXPECT_EQ(gpuBytesForBricks(mine), 350) << "the parent's limit counts";
  mine.release(GpuMemoryUse::Bricks, 100);
  other.release(GpuMemoryUse::Particles, 250);
}

TEST(ResidencyEstimate, ReportsTheAccountAndTheDevice) {
  RangeSource source({64, 64, 64}, 32, {field("density", ScalarType::UInt8)});
  const std::vector<FieldLayer> layers{{0, bandAt100()}};
  const BrickOccupancy occupancy(source, 0, layers);
  const FrustumQuery frustum(framing(source.info().grid, 1.0), 64, 64, source.info().grid);
  GpuMemoryAccount account("test", 1 << 20);
  account.charge(GpuMemoryUse::Bricks, 1000);
  const ResidencyEstimate e = estimateResidency(source.info(), layers, occupancy, frustum, account, 5000);
  EXPECT_EQ(e.accountAvailable, (1 << 20) - 1000);
  EXPECT_EQ(e.chargedBrickBytes, 1000);
  EXPECT_EQ(e.deviceFreeBytes, 5000);
  EXPECT_EQ(e.gpuBytes, 6000);
  account.release(GpuMemoryUse::Bricks, 1000);
  const ResidencyEstimate unknown = estimateResidency(source.info(), layers, occupancy, frustum, account, -7);
  EXPECT_EQ(unknown.deviceFreeBytes, -1);
  EXPECT_EQ(unknown.gpuBytes, 1 << 20);
}
