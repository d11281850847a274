#include "store_test_util.hpp"

#include "test_support.hpp"

#include <gtest/gtest.h>

namespace apbr::test {
namespace {

using renderer::ZarrStore;
using renderer::ZarrStoreWriter;

/// Entries of `dir`, for messages and emptiness checks.
std::vector<std::string> listing(const std::filesystem::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : std::filesystem::directory_iterator(dir)) names.push_back(e.path().filename().string());
  return names;
}

MemoryDataset smallData(std::int64_t steps = 2) {
  MemoryDataset data(singleFieldInfo(ScalarType::UInt8, {20, 10, 6}, 8, steps));
  fillPattern(data);
  return data;
}

TEST(StoreAtomicity, WritesUnderAPartialDirectoryUntilCommit) {
  TempDir dir;
  const MemoryDataset data = smallData(1);
  ZarrStoreWriter writer(dir / "s.zarr", data.info(), {});
  writer.writeStep(0, 0, *data.slabReader(0, 0));
  const std::vector<std::string> before = listing(dir.path());
  ASSERT_EQ(before.size(), 1u);
  EXPECT_TRUE(before[0].starts_with("s.zarr.partial-")) << before[0];
  writer.commit();
  EXPECT_EQ(listing(dir.path()), std::vector<std::string>{"s.zarr"});
}

TEST(StoreAtomicity, WriterDestroyedWithoutCommitLeavesNothing) {
  TempDir dir;
  const MemoryDataset data = smallData();
  {
    ZarrStoreWriter writer(dir / "s.zarr", data.info(), {});
    writer.writeStep(0, 0, *data.slabReader(0, 0));
    writer.writeStep(0, 1, *data.slabReader(0, 1));
  }
  EXPECT_TRUE(listing(dir.path()).empty()) << listing(dir.path()).front();
}

TEST(StoreAtomicity, ConstructorRefusesAnExistingPath) {
  TempDir dir;
  std::filesystem::create_directory(dir / "s.zarr");
  expectRequestError([&] { ZarrStoreWriter(dir / "s.zarr", smallData().info(), {}); }, "already exists");
  EXPECT_EQ(listing(dir.path()), std::vector<std::string>{"s.zarr"});
}

TEST(StoreAtomicity, CommitOntoAPathCreatedMeanwhileRefuses) {
  TempDir dir;
  const MemoryDataset data = smallData(1);
  ZarrStoreWriter writer(dir / "s.zarr", data.info(), {});
  writer.writeStep(0, 0, *data.slabReader(0, 0));
  // An empty directory is the case a plain rename() would silently replace.
  std::filesystem::create_directory(dir / "s.zarr");
  expectRequestError([&] { writer.commit(); }, "already exists");
  EXPECT_TRUE(std::filesystem::is_empty(dir / "s.zarr")) << "the existing directory is untouched";
}

TEST(StoreAtomicity, CommitOntoAnExistingStoreLeavesItIntact) {
  TempDir dir;
  const MemoryDataset winner = smallData(1);
  // The losing writer's voxels differ from the winner's everywhere (the pattern plus one, mod
  // 256), so a commit that replaced or mixed into the existing store shows in its data.
  MemoryDataset loser(winner.info());
  const Index3& d = winner.info().grid.dims;
  for (std::int64_t z = 0; z < d[2]; ++z)
    for (std::int64_t y = 0; y < d[1]; ++y)
      for (std::int64_t x = 0; x < d[0]; ++x) loser.set(0, 0, {x, y, z}, std::fmod(winner.get(0, 0, {x, y, z}) + 1.0, 256.0));
  ZarrStoreWriter writer(dir / "s.zarr", loser.info(), {});
  writer.writeStep(0, 0, *loser.slabReader(0, 0));
  writeStore(winner, dir / "s.zarr"); // another writer wins the race
  expectRequestError([&] { writer.commit(); }, "already exists");
  const ZarrStore store(dir / "s.zarr");
  EXPECT_EQ(store.info().grid.dims, d);
  EXPECT_EQ(store.info().stepCount(), 1);
  expectSameVoxels(store, winner); // every voxel of every brick is the winner's
}

TEST(StoreAtomicity, CommitWithAMissingStepRefusesAndLeavesNothing) {
  TempDir dir;
  const MemoryDataset data = smallData(3);
  {
    ZarrStoreWriter writer(dir / "s.zarr", data.info(), {});
    writer.writeStep(0, 0, *data.slabReader(0, 0));
    writer.writeStep(0, 2, *data.slabReader(0, 2));
    expectRequestError([&] { writer.commit(); }, "u8 step 1");
    EXPECT_FALSE(std::filesystem::exists(dir / "s.zarr"));
  }
  EXPECT_TRUE(listing(dir.path()).empty());
}

TEST(StoreAtomicity, CommitTwiceIsARequestError) {
  TempDir dir;
  const MemoryDataset data = smallData(1);
  ZarrStoreWriter writer(dir / "s.zarr", data.info(), {});
  writer.writeStep(0, 0, *data.slabReader(0, 0));
  writer.commit();
  expectRequestError([&] { writer.commit(); }, "already committed");
  expectRequestError([&] { writer.writeStep(0, 0, *data.slabReader(0, 0)); }, "already committed");
}

TEST(StoreAtomicity, MissingParentDirectoryIsARequestError) {
  TempDir dir;
  expectRequestError([&] { ZarrStoreWriter(dir / "no/such/s.zarr", smallData().info(), {}); }, "does not exist");
}

} // namespace
} // namespace apbr::test
