#pragma once
// Shared helpers for the tests: temporary directories, the real datasets, running programs.
#include <filesystem>
#include <string>

namespace apbr::test {

/// A fresh directory under the system temp dir, removed (with its contents) on destruction.
class TempDir {
public:
  TempDir();
  ~TempDir();
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  const std::filesystem::path& path() const { return path_; }
  std::filesystem::path operator/(const std::string& name) const { return path_ / name; }

private:
  std::filesystem::path path_;
};

/// ../shared/data/<relative>; empty path if the shared data folder is absent.
std::filesystem::path sharedData(const std::string& relative);
std::filesystem::path sourceDir();
/// Where a test writes images worth looking at (actual, expected, difference):
/// $APBR_TEST_OUTPUT or <build>/test-output, created on demand.
std::filesystem::path testOutputDir();

struct CommandResult {
  int exitCode = -1;
  std::string output; // stdout and stderr together
};
/// Runs a shell command line, capturing its output.
CommandResult runCommand(const std::string& commandLine);
std::string python();    // Debian's python3 (has python3-zarr)
std::string apbrTool();  // the built `apbr` CLI

} // namespace apbr::test

/// Skips the current test when the shared datasets are not present.
#define APBR_REQUIRE_SHARED_DATA()                                                   \
  do {                                                                               \
    if (::apbr::test::sharedData("").empty()) GTEST_SKIP() << "../shared/data absent"; \
  } while (false)
