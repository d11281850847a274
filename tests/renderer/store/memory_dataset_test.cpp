#include "store_test_util.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <vector>

namespace apbr::test {
namespace {

using renderer::BrickData;

TEST(MemoryDataset, SetThenGetReturnsTheValueForEachType) {
  const DatasetInfo info = patternInfo({5, 4, 3}, 2, 2);
  MemoryDataset data(info);
  data.set(0, 1, {4, 3, 2}, 255);
  data.set(1, 0, {0, 0, 0}, 65535);
  data.set(2, 1, {1, 2, 1}, -32768);
  data.set(3, 0, {2, 1, 0}, -1.25);
  EXPECT_EQ(data.get(0, 1, {4, 3, 2}), 255);
  EXPECT_EQ(data.get(1, 0, {0, 0, 0}), 65535);
  EXPECT_EQ(data.get(2, 1, {1, 2, 1}), -32768);
  EXPECT_EQ(data.get(3, 0, {2, 1, 0}), -1.25);
  EXPECT_EQ(data.get(0, 0, {4, 3, 2}), 0) << "other steps stay zero";
}

TEST(MemoryDataset, SetRejectsValuesTheTypeCannotHold) {
  MemoryDataset data(patternInfo({2, 2, 2}, 2, 1));
  EXPECT_THROW(data.set(0, 0, {0, 0, 0}, 255.6), renderer::RequestError);
  EXPECT_THROW(data.set(0, 0, {0, 0, 0}, -1), renderer::RequestError);
  EXPECT_THROW(data.set(2, 0, {0, 0, 0}, std::nan("")), renderer::RequestError);
}

TEST(MemoryDataset, OutOfRangeRequestsThrowRequestError) {
  MemoryDataset data(patternInfo({3, 3, 3}, 2, 2));
  EXPECT_THROW(data.get(4, 0, {0, 0, 0}), renderer::RequestError);
  EXPECT_THROW(data.get(0, 2, {0, 0, 0}), renderer::RequestError);
  EXPECT_THROW(data.get(0, 0, {3, 0, 0}), renderer::RequestError);
  EXPECT_THROW(data.readBrick(0, 0, {2, 0, 0}), renderer::RequestError);
  EXPECT_THROW(data.brickRange(0, 0, {0, -1, 0}), renderer::RequestError);
  EXPECT_THROW(data.slabReader(9, 0), renderer::RequestError);
}

TEST(MemoryDataset, ReadBrickPadsPastTheGridWithZeros) {
  MemoryDataset data(singleFieldInfo(ScalarType::Float32, {5, 3, 3}, 4, 1));
  fillPattern(data);
  const BrickData brick = data.readBrick(0, 0, {1, 0, 0}); // covers x 4..7 of 5
  ASSERT_EQ(brick.edge(), 4);
  for (std::int64_t z = 0; z < 4; ++z)
    for (std::int64_t y = 0; y < 4; ++y)
      for (std::int64_t x = 0; x < 4; ++x) {
        const bool inside = 4 + x < 5 && y < 3 && z < 3;
        const double expected = inside ? data.get(0, 0, {4 + x, y, z}) : 0.0;
        EXPECT_TRUE(sameValue(brick.value(x, y, z), expected)) << x << "," << y << "," << z;
      }
}

TEST(MemoryDataset, BrickRangeIgnoresNaNAndMissingValues) {
  DatasetInfo info = patternInfo({4, 4, 4}, 4, 1);
  MemoryDataset data(info);
  data.set(0, 0, {0, 0, 0}, 7); // the missing value
  data.set(0, 0, {1, 0, 0}, 3);
  data.set(0, 0, {2, 0, 0}, 9);
  for (std::int64_t i = 0; i < 64; ++i) data.set(3, 0, {i % 4, (i / 4) % 4, i / 16}, std::nan(""));
  data.set(3, 0, {3, 3, 3}, -2.5);
  data.set(3, 0, {2, 3, 3}, 4.0);
  // Field 0: the zeros elsewhere count, the 7 does not.
  EXPECT_EQ(data.brickRange(0, 0, {0, 0, 0}).min, 0.0f);
  EXPECT_EQ(data.brickRange(0, 0, {0, 0, 0}).max, 9.0f);
  EXPECT_EQ(data.brickRange(3, 0, {0, 0, 0}).min, -2.5f);
  EXPECT_EQ(data.brickRange(3, 0, {0, 0, 0}).max, 4.0f);
}

TEST(MemoryDataset, AllMissingBrickHasNaNRange) {
  MemoryDataset data(singleFieldInfo(ScalarType::Float32, {40, 17, 5}, 16, 1));
  fillPattern(data); // step 0: brick (1, 0, 0) is all NaN
  EXPECT_TRUE(data.brickRange(0, 0, {1, 0, 0}).allMissing());
  EXPECT_FALSE(data.brickRange(0, 0, {0, 0, 0}).allMissing());
}

TEST(MemoryDataset, BrickRangeCoversOnlyVoxelsInsideTheGrid) {
  MemoryDataset data(singleFieldInfo(ScalarType::UInt8, {5, 1, 1}, 4, 1));
  for (std::int64_t x = 0; x < 5; ++x) data.set(0, 0, {x, 0, 0}, 100 + static_cast<double>(x));
  // The edge brick holds x = 4 only; its padding zeros are not data.
  EXPECT_EQ(data.brickRange(0, 0, {1, 0, 0}).min, 104.0f);
  EXPECT_EQ(data.brickRange(0, 0, {1, 0, 0}).max, 104.0f);
}

TEST(MemoryDataset, SlabReaderCopiesTheRequestedSlices) {
  MemoryDataset data(singleFieldInfo(ScalarType::UInt16, {3, 2, 5}, 2, 1));
  fillPattern(data);
  auto reader = data.slabReader(0, 0);
  EXPECT_EQ(reader->type(), ScalarType::UInt16);
  EXPECT_EQ(reader->dims(), (Index3{3, 2, 5}));
  std::vector<std::byte> slab(3 * 2 * 2 * 2);
  reader->readSlab(3, 2, slab);
  const auto all = data.voxels(0, 0);
  EXPECT_TRUE(std::equal(slab.begin(), slab.end(), all.begin() + 3 * 3 * 2 * 2));
  EXPECT_THROW(reader->readSlab(4, 2, slab), renderer::RequestError);
}

TEST(MemoryDataset, UpdateValueRangesCoversAllStepsAndSkipsMissing) {
  MemoryDataset data(patternInfo({3, 3, 3}, 2, 2));
  data.set(0, 0, {0, 0, 0}, 200);
  data.set(0, 1, {1, 0, 0}, 7); // missing, however large the other values are
  data.set(3, 1, {0, 0, 0}, -5.5);
  data.set(3, 0, {0, 1, 0}, std::nan(""));
  data.updateValueRanges();
  EXPECT_EQ(data.info().fields[0].valueMin, 0.0);
  EXPECT_EQ(data.info().fields[0].valueMax, 200.0);
  EXPECT_EQ(data.info().fields[3].valueMin, -5.5);
  EXPECT_EQ(data.info().fields[3].valueMax, 0.0);
}

} // namespace
} // namespace apbr::test
