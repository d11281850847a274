#include "store_test_util.hpp"

#include "test_support.hpp"

#include <gtest/gtest.h>

#include <malloc.h>

#include <cstring>

namespace apbr::test {
namespace {

using renderer::ZarrStore;
using renderer::ZarrStoreWriter;

/// Bytes the process has allocated through malloc right now (heap plus mmapped blocks).
std::int64_t heapInUse() {
  const struct mallinfo2 m = mallinfo2();
  return static_cast<std::int64_t>(m.uordblks + m.hblkhd);
}

/// Generates one uint8 field's step of the pattern slab by slab, holding none of it, and records
/// how it was asked and how much the process had allocated at each request.
class GeneratedSlabReader final : public renderer::SlabReader {
public:
  GeneratedSlabReader(const DatasetInfo& info, std::int64_t step) : info_(info), step_(step) {}
  ScalarType type() const override { return ScalarType::UInt8; }
  Index3 dims() const override { return info_.grid.dims; }
  void readSlab(std::int64_t z0, std::int64_t count, std::span<std::byte> out) override {
    EXPECT_EQ(z0, nextZ) << "slabs come in order, without gaps";
    maxSlices = std::max(maxSlices, count);
    nextZ = z0 + count;
    ++calls;
    peakHeap = std::max(peakHeap, heapInUse());
    const Index3& d = info_.grid.dims;
    ASSERT_EQ(out.size(), static_cast<std::size_t>(d[0] * d[1] * count));
    std::size_t i = 0;
    for (std::int64_t z = z0; z < z0 + count; ++z)
      for (std::int64_t y = 0; y < d[1]; ++y)
        for (std::int64_t x = 0; x < d[0]; ++x)
          out[i++] = static_cast<std::byte>(patternValue(info_, 0, step_, x, y, z));
  }

  std::int64_t nextZ = 0;
  std::int64_t maxSlices = 0;
  int calls = 0;
  std::int64_t peakHeap = 0;

private:
  const DatasetInfo& info_;
  std::int64_t step_;
};

DatasetInfo streamedInfo() {
  DatasetInfo info = singleFieldInfo(ScalarType::UInt8, {256, 256, 200}, 32, 1);
  info.fields[0].missingValue.reset();
  return info;
}

TEST(StoreStreaming, WriterAsksForSlabsOfAtMostBrickSizeSlices) {
  TempDir dir;
  const DatasetInfo info = streamedInfo();
  ZarrStoreWriter writer(dir / "s.zarr", info, {});
  GeneratedSlabReader input(info, 0);
  writer.writeStep(0, 0, input);
  EXPECT_EQ(input.maxSlices, 32);
  EXPECT_EQ(input.calls, 7); // 200 slices: six of 32 and one of 8
  EXPECT_EQ(input.nextZ, 200);
  writer.commit();
  const ZarrStore store(dir / "s.zarr");
  const auto brick = store.readBrick(0, 0, {7, 3, 6});
  EXPECT_EQ(brick.value(31, 0, 7), patternValue(info, 0, 0, 255, 96, 199));
}

/// Peak heap growth of writing one step of streamedInfo() with `levels` levels of detail (unused
/// under ASan, whose allocator the heap figure does not see).
[[maybe_unused]] std::int64_t writerHeapGrowth(const std::filesystem::path& path, int levels) {
  const DatasetInfo info = streamedInfo(); // a step is 12.5 MiB
  renderer::StoreWriteOptions options;
  options.threads = 2;
  options.levels = levels;
  const std::int64_t before = heapInUse();
  ZarrStoreWriter writer(path, info, options);
  GeneratedSlabReader input(info, 0);
  writer.writeStep(0, 0, input);
  return input.peakHeap - before;
}

TEST(StoreStreaming, WriterHeapStaysFarBelowOneStep) {
#if defined(__SANITIZE_ADDRESS__)
  GTEST_SKIP() << "mallinfo2 does not see AddressSanitizer's allocator";
#else
  TempDir dir;
  // Level 0 only: one slab (256 x 256 x 32 = 2 MiB) plus two workers' brick buffers (64 KiB
  // each) plus small things; a writer holding the step would need 12.5 MiB.
  const std::int64_t used = writerHeapGrowth(dir / "s.zarr", 1);
  EXPECT_LT(used, 3 << 20) << "peak heap growth " << used << " bytes";
  EXPECT_GT(used, 2 << 20) << "the slab itself must show, or this measures nothing";
#endif
}

TEST(StoreStreaming, WriterHeapWithThePyramidAddsOnlyTheCoarseSlabsAndSums) {
#if defined(__SANITIZE_ADDRESS__)
  GTEST_SKIP() << "mallinfo2 does not see AddressSanitizer's allocator";
#else
  TempDir dir;
  // Levels 1-3 are 128^2, 64^2, 32^2 voxels a slice: their slabs (32, 32, 25 slices) hold
  // 512 + 128 + 25 KiB, and one slice of sums and counts (16 bytes a voxel) 344 KiB; with the
  // 3 MiB of level 0 above that is under 4 MiB, where a copy of level 1 alone would be 1.6 MiB more.
  const std::int64_t used = writerHeapGrowth(dir / "s.zarr", 0);
  EXPECT_LT(used, 4 << 20) << "peak heap growth " << used << " bytes";
  EXPECT_GT(used, (2 << 20) + (512 << 10)) << "level 1's slab must show, or this measures nothing";
#endif
}

} // namespace
} // namespace apbr::test
