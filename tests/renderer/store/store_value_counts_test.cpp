// The store's per-step value counts (zarr_store.hpp, value_counts/<field>/): written for every
// integer field in the writer's one pass, they give the histogram of a step of any binning
// without reading a brick, equal to the one counted from the voxels; a store without them (an
// older one, or a float field) counts the voxels; damaged counts are a DataError.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/histogram.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/zarr_store.hpp"
#include "store_test_util.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <filesystem>
#include <fstream>
#include <numeric>

namespace apbr::renderer {
namespace {

struct PatternStore {
  PatternStore() : data(test::patternInfo({40, 24, 20}, 8, 2)) {
    test::fillPattern(data);
    data.updateValueRanges(); // the ranges the store records: both histograms have the same bins
    test::writeStore(data, path());
  }
  std::filesystem::path path() const { return dir / "pattern.zarr"; }
  test::TempDir dir;
  MemoryDataset data;
};

/// A store whose brick reads are counted.
class CountingSource final : public BrickSource {
public:
  explicit CountingSource(const ZarrStore& store) : store_(store) {}
  const DatasetInfo& info() const override { return store_.info(); }
  BrickData readBrick(std::size_t field, std::int64_t step, const Index3& brick) const override {
    ++reads;
    return store_.readBrick(field, step, brick);
  }
  BrickRange brickRange(std::size_t field, std::int64_t step, const Index3& brick) const override {
    return store_.brickRange(field, step, brick);
  }
  int levelCount() const override { return store_.levelCount(); }
  BrickData readLevelBrick(std::size_t field, std::int64_t step, int level, const Index3& brick) const override {
    ++reads;
    return store_.readLevelBrick(field, step, level, brick);
  }
  BrickRange levelBrickRange(std::size_t field, std::int64_t step, int level, const Index3& brick) const override {
    return store_.levelBrickRange(field, step, level, brick);
  }
  std::vector<std::int64_t> valueCounts(std::size_t field, std::int64_t step) const override {
    return store_.valueCounts(field, step);
  }
  mutable std::atomic<int> reads{0};

private:
  const ZarrStore& store_;
};

TEST(StoreValueCounts, EveryIntegerFieldsCountsAreItsVoxelsAndFloatFieldsHaveNone) {
  const PatternStore s;
  const ZarrStore store(s.path());
  const std::int64_t voxels = s.data.info().grid.voxelCount();
  for (std::size_t f = 0; f < store.info().fields.size(); ++f)
    for (std::int64_t t = 0; t < store.info().stepCount(); ++t) {
      const std::vector<std::int64_t> counts = store.valueCounts(f, t);
      if (store.info().fields[f].type == ScalarType::Float32) {
        EXPECT_TRUE(counts.empty());
        continue;
      }
      ASSERT_EQ(counts.size(), store.info().fields[f].type == ScalarType::UInt8 ? 256u : 65536u);
      EXPECT_EQ(std::accumulate(counts.begin(), counts.end(), std::int64_t{0}), voxels) << "missing values included";
    }
  EXPECT_THROW((void)store.valueCounts(0, 2), RequestError);
  EXPECT_THROW((void)store.valueCounts(9, 0), RequestError);
}

TEST(StoreValueCounts, HistogramsFromTheCountsEqualTheVoxelCountReadingNoBrick) {
  const PatternStore s;
  const ZarrStore store(s.path());
  for (const int bins : {1, 7, 64, 4096})
    for (std::size_t f = 0; f < store.info().fields.size(); ++f)
      for (std::int64_t t = 0; t < store.info().stepCount(); ++t) {
        const CountingSource counted(store);
        BrickCache storeCache(counted, std::int64_t{64} << 20), memoryCache(s.data, std::int64_t{64} << 20);
        const FieldHistogram fromStore = computeHistogram(storeCache, f, t, bins);
        const FieldHistogram fromVoxels = computeHistogram(memoryCache, f, t, bins);
        SCOPED_TRACE(store.info().fields[f].name + " step " + std::to_string(t) + ", " + std::to_string(bins) + " bins");
        EXPECT_EQ(fromStore.bins, fromVoxels.bins);
        EXPECT_EQ(fromStore.voxels, fromVoxels.voxels);
        EXPECT_EQ(fromStore.range, fromVoxels.range);
        EXPECT_GT(fromStore.voxels, 0);
        if (store.info().fields[f].type == ScalarType::Float32)
          EXPECT_GT(counted.reads.load(), 0) << "float32 has no counts: its bricks are read";
        else
          EXPECT_EQ(counted.reads.load(), 0) << "no brick read";
      }
}

TEST(StoreValueCounts, AStoreWithoutCountsCountsTheVoxels) {
  const PatternStore s;
  std::filesystem::remove_all(s.path() / "value_counts");
  const ZarrStore store(s.path());
  BrickCache storeCache(store, std::int64_t{64} << 20), memoryCache(s.data, std::int64_t{64} << 20);
  EXPECT_TRUE(store.valueCounts(0, 0).empty());
  EXPECT_EQ(computeHistogram(storeCache, 0, 0, 64).bins, computeHistogram(memoryCache, 0, 0, 64).bins);
  EXPECT_EQ(computeHistogram(storeCache, 2, 1, 300).bins, computeHistogram(memoryCache, 2, 1, 300).bins);
}

TEST(StoreValueCounts, WithoutCountsADamagedBrickIsADataErrorAndWithThemTheHistogramNeedsNone) {
  const PatternStore s;
  const std::filesystem::path brick = s.path() / "u8" / "0" / "1.0.0.0";
  ASSERT_TRUE(std::filesystem::exists(brick));
  std::filesystem::resize_file(brick, std::filesystem::file_size(brick) / 2);
  {
    const ZarrStore store(s.path());
    BrickCache cache(store, std::int64_t{64} << 20), memoryCache(s.data, std::int64_t{64} << 20);
    EXPECT_EQ(computeHistogram(cache, 0, 1, 16).bins, computeHistogram(memoryCache, 0, 1, 16).bins);
  }
  std::filesystem::remove_all(s.path() / "value_counts");
  const ZarrStore store(s.path());
  BrickCache cache(store, std::int64_t{64} << 20);
  EXPECT_THROW((void)computeHistogram(cache, 0, 1, 16), DataError);
}

TEST(StoreValueCounts, DamagedCountsAreADataErrorNamingTheChunk) {
  const PatternStore s;
  const std::filesystem::path chunk = s.path() / "value_counts" / "u8" / "1.0";
  ASSERT_TRUE(std::filesystem::exists(chunk));
  {
    std::fstream file(chunk, std::ios::in | std::ios::out | std::ios::binary);
    const std::int64_t negative = -5;
    file.write(reinterpret_cast<const char*>(&negative), sizeof negative);
  }
  const ZarrStore store(s.path());
  EXPECT_NO_THROW((void)store.valueCounts(0, 0));
  try {
    (void)store.valueCounts(0, 1);
    FAIL() << "damaged counts were read";
  } catch (const DataError& e) {
    EXPECT_NE(std::string(e.what()).find("1.0"), std::string::npos) << e.what();
  }
  BrickCache cache(store, std::int64_t{64} << 20);
  EXPECT_THROW((void)computeHistogram(cache, 0, 1, 16), DataError);
  // A truncated chunk too.
  std::filesystem::resize_file(chunk, 100);
  EXPECT_THROW((void)store.valueCounts(0, 1), DataError);
}

} // namespace
} // namespace apbr::renderer
