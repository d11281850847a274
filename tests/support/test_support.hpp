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

/// Whether a missing test resource (EGL/GL 4.5, ../shared/data, a tool the test runs) fails the
/// test instead of skipping it: APBR_REQUIRE_ALL=1, which CI sets (.ci/run, and deploy/test.sh
/// under CI=true). CI always has them, so a skip there would hide a broken path.
bool missingResourcesFail();
/// The sentence a skip or failure for a missing resource ends with: which of the two it is and why.
std::string missingResourceNote();

} // namespace apbr::test

/// Skips the current test, or fails it under APBR_REQUIRE_ALL=1, when `available` is false;
/// `what` names what is missing. For TEST bodies and void helpers (it returns).
#define APBR_REQUIRE_RESOURCE(available, what)                                                      \
  do {                                                                                              \
    if (!(available)) {                                                                             \
      if (::apbr::test::missingResourcesFail()) GTEST_FAIL() << what << ::apbr::test::missingResourceNote(); \
      GTEST_SKIP() << what << ::apbr::test::missingResourceNote();                                   \
    }                                                                                               \
  } while (false)

/// The shared datasets (../shared/data) must be present.
#define APBR_REQUIRE_SHARED_DATA() APBR_REQUIRE_RESOURCE(!::apbr::test::sharedData("").empty(), "../shared/data absent")
