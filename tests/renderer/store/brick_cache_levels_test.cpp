// Levels of detail through the brick cache (BrickCache::level, LevelSource): a level view reads
// its own level's bricks and ranges, presents the level's grid, and shares the whole cache's
// bricks, byte limit and statistics.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/histogram.hpp"
#include "apbr/renderer/level_of_detail.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/zarr_store.hpp"
#include "store_test_util.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <cstring>
#include <filesystem>

namespace apbr::renderer {
namespace {

/// Three levels; every voxel of a level-l brick holds 10 * l + 1, its range [l, l + 100].
class ThreeLevels final : public BrickSource {
public:
  ThreeLevels() {
    info_.name = "three";
    info_.grid.dims = {64, 32, 32};
    info_.brickSize = 16;
    info_.fields.push_back({"f", ScalarType::UInt8, 0.0, 255.0, std::nullopt, ""});
  }
  const DatasetInfo& info() const override { return info_; }
  BrickData readBrick(std::size_t field, std::int64_t step, const Index3& brick) const override {
    return readLevelBrick(field, step, 0, brick);
  }
  BrickRange brickRange(std::size_t field, std::int64_t step, const Index3& brick) const override {
    return levelBrickRange(field, step, 0, brick);
  }
  int levelCount() const override { return 3; }
  BrickData readLevelBrick(std::size_t, std::int64_t, int level, const Index3&) const override {
    ++reads;
    BrickData b(ScalarType::UInt8, info_.brickSize);
    std::memset(b.data(), 10 * level + 1, b.byteSize());
    return b;
  }
  BrickRange levelBrickRange(std::size_t, std::int64_t, int level, const Index3&) const override {
    return {static_cast<float>(level), static_cast<float>(level + 100)};
  }
  mutable std::atomic<int> reads{0};

private:
  DatasetInfo info_;
};

TEST(BrickCacheLevels, AViewReadsItsLevelAndPresentsItsGrid) {
  const ThreeLevels source;
  BrickCache cache(source, std::int64_t{1} << 20);
  ASSERT_EQ(cache.levelCount(), 3);
  for (int l = 0; l < 3; ++l) {
    BrickCache& view = cache.level(l);
    EXPECT_EQ(view.presentedLevel(), l);
    EXPECT_EQ(view.source().presentedLevel(), l);
    EXPECT_EQ(view.get({0, 0, {0, 0, 0}})->value(3, 2, 1), 10.0 * l + 1.0);
    EXPECT_EQ(view.source().brickRange(0, 0, {0, 0, 0}).min, static_cast<float>(l));
    EXPECT_EQ(view.source().info().grid.dims, levelDims(source.info().grid.dims, l));
    EXPECT_EQ(view.source().info().grid.spacing, levelGrid(source.info().grid, l).spacing);
    EXPECT_EQ(&view.level(0), &cache); // every view knows the whole
  }
  EXPECT_EQ(&cache.level(0).source(), &source);
  EXPECT_NE(cache.level(1).source().info().description, cache.level(2).source().info().description);
  EXPECT_THROW(cache.level(3), RequestError);
  EXPECT_THROW(cache.level(-1), RequestError);
}

TEST(BrickCacheLevels, LevelsShareOneCacheAndOneLimitButNotBricks) {
  const ThreeLevels source;
  const std::int64_t brick = 16 * 16 * 16;
  BrickCache cache(source, 3 * brick);
  (void)cache.level(0).get({0, 0, {1, 0, 0}});
  (void)cache.level(1).get({0, 0, {1, 0, 0}}); // the same index at another level: another brick
  (void)cache.level(2).get({0, 0, {1, 0, 0}});
  EXPECT_EQ(source.reads.load(), 3);
  EXPECT_EQ(cache.stats().bytes, 3 * brick);
  // The whole cache finds a view's brick by its level, and a view its own again.
  EXPECT_EQ(cache.get({0, 0, {1, 0, 0}, 2})->value(0, 0, 0), 21.0);
  EXPECT_EQ(cache.level(1).get({0, 0, {1, 0, 0}, 0})->value(0, 0, 0), 11.0); // a view reads its level
  EXPECT_EQ(source.reads.load(), 3);
  EXPECT_EQ(cache.stats().hits, 2);
  // One limit over all levels: a fourth brick evicts the oldest.
  (void)cache.level(2).get({0, 0, {0, 1, 0}});
  EXPECT_EQ(cache.stats().evictions, 1);
  EXPECT_EQ(cache.stats().bytes, 3 * brick);
}

TEST(BrickCacheLevels, HoldsAllSaysWhatIsResidentPerLevelWithoutReadingOrCounting) {
  const ThreeLevels source;
  const std::int64_t brick = 16 * 16 * 16;
  BrickCache cache(source, 2 * brick);
  const BrickKey a{0, 0, {1, 0, 0}, 1}, b{0, 0, {0, 1, 0}, 1};
  EXPECT_TRUE(cache.holdsAll({}));
  EXPECT_FALSE(cache.holdsAll({a}));
  (void)cache.get(a);
  EXPECT_TRUE(cache.holdsAll({a}));
  EXPECT_FALSE(cache.holdsAll({a, b}));
  EXPECT_FALSE(cache.holdsAll({BrickKey{0, 0, {1, 0, 0}, 0}})); // the same index at level 0
  // A view asks for its own level whatever the key says.
  EXPECT_TRUE(cache.level(1).holdsAll({BrickKey{0, 0, {1, 0, 0}, 0}}));
  EXPECT_FALSE(cache.level(2).holdsAll({a}));
  EXPECT_EQ(source.reads.load(), 1);
  EXPECT_EQ(cache.stats().hits, 0);
  EXPECT_EQ(cache.stats().misses, 1);
  // Nor does it touch the recency: `a` is still the oldest and goes first.
  (void)cache.get(b);
  (void)cache.holdsAll({a});
  (void)cache.get(BrickKey{0, 0, {0, 0, 1}, 1});
  EXPECT_FALSE(cache.holdsAll({a}));
  EXPECT_TRUE(cache.holdsAll({b}));
}

TEST(BrickCacheLevels, GetUncachedServesWhatIsResidentAndReadsTheRestWithoutKeepingIt) {
  const ThreeLevels source;
  BrickCache cache(source, std::int64_t{1} << 20);
  const BrickKey a{0, 0, {1, 0, 0}, 1};
  EXPECT_EQ(cache.getUncached(a)->value(0, 0, 0), 11.0);
  EXPECT_EQ(cache.level(2).getUncached(BrickKey{0, 0, {1, 0, 0}})->value(0, 0, 0), 21.0); // a view's level
  EXPECT_EQ(source.reads.load(), 2);
  EXPECT_FALSE(cache.holdsAll({a}));
  EXPECT_EQ(cache.stats().bytes, 0);
  (void)cache.get(a);
  EXPECT_EQ(cache.getUncached(a)->value(0, 0, 0), 11.0);
  EXPECT_EQ(source.reads.load(), 3); // the resident one is served, not read again
  EXPECT_EQ(cache.stats().hits, 1);
}

TEST(BrickCacheLevels, AHistogramOfAMultiscaleStoreCountsTheSameAndLeavesTheCacheToTheRenders) {
  DatasetInfo info;
  info.name = "histogram";
  info.grid.dims = {40, 24, 20};
  info.brickSize = 8;
  info.fields.push_back({"u", ScalarType::UInt16, 0.0, 65535.0, std::nullopt, ""});
  MemoryDataset data(info);
  test::fillPattern(data);
  data.updateValueRanges(); // the range the store records, so both histograms have the same bins
  const test::TempDir dir;
  test::writeStore(data, dir / "s.zarr");
  const ZarrStore store(dir / "s.zarr");
  ASSERT_GT(store.levelCount(), 1);
  ASSERT_EQ(store.info().fields[0].valueMin, data.info().fields[0].valueMin);
  ASSERT_EQ(store.info().fields[0].valueMax, data.info().fields[0].valueMax);
  BrickCache storeCache(store, std::int64_t{64} << 20), memoryCache(data, std::int64_t{64} << 20);
  const FieldHistogram fromStore = computeHistogram(storeCache, 0, 0, 64);
  const FieldHistogram fromMemory = computeHistogram(memoryCache, 0, 0, 64);
  EXPECT_EQ(fromStore.voxels, 40 * 24 * 20);
  EXPECT_EQ(fromStore.bins, fromMemory.bins);
  EXPECT_EQ(storeCache.stats().bytes, 0);  // level 0 of a multiscale store is not kept
  EXPECT_GT(memoryCache.stats().bytes, 0); // one level: the renders read the same bricks
}

TEST(BrickCacheLevels, ASourceWithoutLevelsHasOneAndRefusesOthers) {
  DatasetInfo info;
  info.name = "flat";
  info.grid.dims = {8, 8, 8};
  info.brickSize = 8;
  info.fields.push_back({"f", ScalarType::UInt8, 0.0, 255.0, std::nullopt, ""});
  MemoryDataset data(info);
  BrickCache cache(data, 1 << 20);
  EXPECT_EQ(cache.levelCount(), 1);
  EXPECT_EQ(&cache.level(0), &cache);
  EXPECT_THROW(cache.level(1), RequestError);
  EXPECT_THROW((void)cache.get({0, 0, {0, 0, 0}, 1}), RequestError);
  EXPECT_THROW(LevelSource(data, 1), RequestError);
}

TEST(BrickCacheLevels, AStoresLevelViewReadsWhatTheStoreHoldsAtThatLevel) {
  DatasetInfo info;
  info.name = "levels";
  info.grid.dims = {40, 24, 20};
  info.grid.spacing = {1.0, 2.0, 0.5};
  info.brickSize = 8;
  info.fields.push_back({"u", ScalarType::UInt16, 0.0, 65535.0, std::nullopt, ""});
  MemoryDataset data(info);
  test::fillPattern(data);
  const test::TempDir dir;
  test::writeStore(data, dir / "s.zarr");
  const ZarrStore store(dir / "s.zarr");
  ASSERT_GT(store.levelCount(), 2);
  BrickCache cache(store, std::int64_t{64} << 20);
  for (int l = 0; l < store.levelCount(); ++l) {
    const BrickSource& view = cache.level(l).source();
    const BrickGrid grid = view.info().brickGrid();
    EXPECT_EQ(grid.dims, store.levelBrickGrid(l).dims);
    for (std::int64_t b = 0; b < grid.count(); ++b) {
      const Index3 brick = grid.fromLinear(b);
      const BrickData direct = store.readBrick(0, 0, l, brick);
      const std::shared_ptr<const BrickData> cached = cache.level(l).get({0, 0, brick});
      ASSERT_EQ(cached->byteSize(), direct.byteSize());
      EXPECT_EQ(std::memcmp(cached->data(), direct.data(), direct.byteSize()), 0) << "level " << l << " brick " << b;
      EXPECT_EQ(view.brickRange(0, 0, brick).max, store.brickRange(0, 0, l, brick).max);
    }
  }
}

} // namespace
} // namespace apbr::renderer
