// The private whole-file helpers every store file goes through (renderer/src/store/file_io.hpp).
#include "store/file_io.hpp"

#include "store_test_util.hpp"

#include "test_support.hpp"

#include <gtest/gtest.h>

#include <fstream>

namespace apbr::test {
namespace {

namespace store = renderer::store;

TEST(StoreFileIo, FullDiskIsADataErrorNamingTheFile) {
  if (!std::filesystem::exists("/dev/full")) GTEST_SKIP() << "/dev/full absent";
  const std::vector<std::byte> bytes(1 << 16, std::byte{1});
  expectDataError([&] { store::writeFile("/dev/full", bytes, "chunk"); }, "cannot write chunk '/dev/full': No space left");
}

TEST(StoreFileIo, WriteThenReadRoundTrips) {
  TempDir dir;
  const std::vector<std::byte> bytes = {std::byte{1}, std::byte{2}, std::byte{3}};
  store::writeFile(dir / "f", bytes, "chunk");
  EXPECT_EQ(store::readFile(dir / "f", 3, "chunk"), bytes);
  std::vector<std::byte> exact(3);
  store::readFileExact(dir / "f", exact, "chunk");
  EXPECT_EQ(exact, bytes);
}

TEST(StoreFileIo, FileLongerThanItsBoundIsRefusedBeforeReading) {
  TempDir dir;
  store::writeFile(dir / "f", std::vector<std::byte>(100), "metadata file");
  expectDataError([&] { store::readFile(dir / "f", 99, "metadata file"); }, "is 100 bytes, more than the 99");
}

TEST(StoreFileIo, MissingFileSaysSo) {
  TempDir dir;
  expectDataError([&] { store::readFile(dir / "absent", 10, "chunk"); }, "absent' is missing");
}

TEST(StoreFileIo, UnwritableDirectoryIsADataError) {
  TempDir dir;
  expectDataError([&] { store::writeFile(dir / "no/such/dir/f", {}, "chunk"); }, "cannot create chunk");
}

} // namespace
} // namespace apbr::test
