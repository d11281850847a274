// The dataset catalog and the open datasets, on real stores in a temporary data root.
#include "dataset_catalog.hpp"
#include "fakes.hpp"
#include "test_support.hpp"

#include <algorithm>
#include <gtest/gtest.h>
#include <thread>

namespace apbr::server::test {
namespace {

std::vector<std::string> names(const protocol::DatasetList& list) {
  std::vector<std::string> out;
  for (const auto& d : list.list) out.push_back(d.name);
  return out;
}

TEST(DatasetCatalog, StoresAreNamedByFolderWithoutZarrAndDescribed) {
  ::apbr::test::TempDir root;
  writeTinyStore(root / "tiny.zarr", 3);
  writeTinyStore(root / "plain", 1);
  std::filesystem::create_directory(root / "not-a-store");
  DatasetCatalog catalog({root.path()}, 0.0);
  auto list = names(catalog.datasets());
  std::sort(list.begin(), list.end());
  EXPECT_EQ(list, (std::vector<std::string>{"plain", "tiny"}));
  for (const auto& d : catalog.datasets().list)
    if (d.name == "tiny") {
      EXPECT_EQ(d.steps, 3);
    }
  EXPECT_TRUE(catalog.datasetPath("tiny") == std::filesystem::canonical(root / "tiny.zarr"));
  EXPECT_FALSE(catalog.datasetPath("not-a-store"));
  EXPECT_FALSE(catalog.datasetPath("missing"));
}

TEST(DatasetCatalog, LinkOutOfTheRootsAndPartialStoresAreNotServed) {
  ::apbr::test::TempDir root, elsewhere;
  writeTinyStore(elsewhere / "outside.zarr", 1);
  std::filesystem::create_directory_symlink(elsewhere / "outside.zarr", root / "outside.zarr");
  writeTinyStore(root / "new.zarr.partial-1234", 1);
  DatasetCatalog catalog({root.path()}, 0.0);
  EXPECT_TRUE(catalog.datasets().list.empty());
  DatasetCatalog both({root.path(), elsewhere.path()}, 0.0); // a link into another root is fine
  EXPECT_EQ(names(both.datasets()), (std::vector<std::string>{"outside"}));
}

TEST(DatasetCatalog, EarlierRootWinsAName) {
  ::apbr::test::TempDir first, second;
  writeTinyStore(first / "same.zarr", 1);
  writeTinyStore(second / "same.zarr", 2);
  DatasetCatalog catalog({first.path(), second.path()}, 0.0);
  ASSERT_EQ(catalog.datasets().list.size(), 1u);
  EXPECT_EQ(catalog.datasets().list[0].steps, 1);
}

TEST(DatasetCatalog, RescanSeesAStoreAddedLaterOnlyWhenRescansAreOn) {
  ::apbr::test::TempDir root;
  DatasetCatalog never({root.path()}, 0.0);
  DatasetCatalog often({root.path()}, 1e-3);
  writeTinyStore(root / "late.zarr", 1);
  std::this_thread::sleep_for(std::chrono::milliseconds(5)); // past the 1 ms rescan interval
  EXPECT_FALSE(never.datasetPath("late"));
  EXPECT_TRUE(often.datasetPath("late"));
  EXPECT_EQ(names(often.datasets()), (std::vector<std::string>{"late"}));
}

TEST(OpenDatasets, SessionsOfOneStoreShareOneOpenDataset) {
  ::apbr::test::TempDir root;
  writeTinyStore(root / "a.zarr", 1);
  writeTinyStore(root / "b.zarr", 1);
  OpenDatasets datasets(1 << 20);
  auto a1 = datasets.open(root / "a.zarr");
  auto a2 = datasets.open(root / "a.zarr");
  auto b = datasets.open(root / "b.zarr");
  EXPECT_EQ(a1, a2);
  EXPECT_NE(a1, b);
  EXPECT_EQ(datasets.use().datasets, 2);
  a1.reset();
  a2.reset();
  EXPECT_EQ(datasets.use().datasets, 1); // nobody holds a: not counted
  EXPECT_THROW((void)datasets.open(root / "missing.zarr"), std::exception);
}

} // namespace
} // namespace apbr::server::test
