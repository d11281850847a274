// Opening a store of 10^5 bricks: what opening costs (the metadata and the brick-range tables of
// every level; no chunk is read). A printed figure, not a timed assertion, and a benchmark run by
// hand: writing the 114,783 chunk files takes about 30 s on 2 busy cores, too long for every CI run.
//   build/release/tests/test_renderer_store --gtest_also_run_disabled_tests --gtest_filter='StoreOpenScale.*'

#include "store_test_util.hpp"

#include "test_support.hpp"

#include "apbr/renderer/volume_input.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <cstdio>
#include <cstring>

namespace apbr::test {
namespace {

/// A uint8 field of `dims` whose voxel is (x + y + z) mod 251: no dataset held in memory.
class GradientSlabs final : public renderer::SlabReader {
public:
  explicit GradientSlabs(Index3 dims) : dims_(dims) {}
  ScalarType type() const override { return ScalarType::UInt8; }
  Index3 dims() const override { return dims_; }
  void readSlab(std::int64_t z0, std::int64_t count, std::span<std::byte> out) override {
    std::size_t i = 0;
    for (std::int64_t z = z0; z < z0 + count; ++z)
      for (std::int64_t y = 0; y < dims_[1]; ++y)
        for (std::int64_t x = 0; x < dims_[0]; ++x) out[i++] = static_cast<std::byte>((x + y + z) % 251);
  }

private:
  Index3 dims_;
};

TEST(StoreOpenScale, DISABLED_AStoreOfAHundredThousandBricksOpensWithEveryLevel) {
  TempDir dir;
  DatasetInfo info;
  info.name = "scale";
  info.grid.dims = {400, 400, 40};
  info.brickSize = 4; // 100 x 100 x 10 = 10^5 bricks at level 0
  info.fields = {FieldInfo{"u8", ScalarType::UInt8, 0, 0, std::nullopt, ""}};
  renderer::StoreWriteOptions options;
  options.compressor = renderer::Compressor::None;
  options.checksums = false;
  {
    renderer::ZarrStoreWriter writer(dir / "s.zarr", info, options);
    GradientSlabs input(info.grid.dims);
    writer.writeStep(0, 0, input);
    writer.commit();
  }
  const auto start = std::chrono::steady_clock::now();
  const renderer::ZarrStore store(dir / "s.zarr");
  const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  std::int64_t bricks = 0;
  for (int level = 0; level < store.levelCount(); ++level) bricks += store.levelBrickGrid(level).count();
  std::printf("opened a store of %lld level-0 bricks (%lld in %d levels) in %.3f s\n",
              static_cast<long long>(store.info().brickGrid().count()), static_cast<long long>(bricks), store.levelCount(),
              seconds);
  EXPECT_EQ(store.info().brickGrid().count(), 100000);
  EXPECT_EQ(store.levelCount(), renderer::fullLevelCount(info.grid.dims, 4));
  // The coarsest level's one brick covers everything: its range is the whole field's.
  const int last = store.levelCount() - 1;
  EXPECT_EQ(store.levelBrickGrid(last).count(), 1);
  const BrickRange all = store.brickRange(0, 0, last, {0, 0, 0});
  EXPECT_EQ(all.min, 0.0f);
  EXPECT_EQ(all.max, 250.0f);
}

} // namespace
} // namespace apbr::test
