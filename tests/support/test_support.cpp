#include "test_support.hpp"

#include <array>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <string_view>
#include <sys/wait.h>

namespace apbr::test {

TempDir::TempDir() {
  std::random_device rd;
  for (int attempt = 0; attempt < 100; ++attempt) {
    auto candidate = std::filesystem::temp_directory_path() / ("apbr-test-" + std::to_string(rd()));
    if (std::filesystem::create_directory(candidate)) {
      path_ = candidate;
      return;
    }
  }
  throw std::runtime_error("cannot create a temporary directory");
}

TempDir::~TempDir() {
  std::error_code ignored;
  std::filesystem::remove_all(path_, ignored);
}

std::filesystem::path sharedData(const std::string& relative) {
  std::filesystem::path root = APBR_SHARED_DATA;
  if (!std::filesystem::exists(root / "README.md")) return {};
  return relative.empty() ? root : root / relative;
}

bool missingResourcesFail() {
  const char* value = std::getenv("APBR_REQUIRE_ALL");
  return value != nullptr && std::string_view(value) == "1";
}

std::string missingResourceNote() {
  return missingResourcesFail() ? " (a failure: APBR_REQUIRE_ALL=1 requires every test resource)"
                                : " (skipped; APBR_REQUIRE_ALL=1 makes this a failure, as in CI)";
}

std::filesystem::path sourceDir() { return APBR_SOURCE_DIR; }

std::filesystem::path testOutputDir() {
  const char* env = std::getenv("APBR_TEST_OUTPUT");
  std::filesystem::path dir = env ? std::filesystem::path(env) : std::filesystem::current_path() / "test-output";
  std::filesystem::create_directories(dir);
  return dir;
}

CommandResult runCommand(const std::string& commandLine) {
  CommandResult result;
  std::string full = commandLine + " 2>&1";
  FILE* pipe = popen(full.c_str(), "r");
  if (!pipe) return result;
  std::array<char, 4096> buffer{};
  size_t n = 0;
  while ((n = fread(buffer.data(), 1, buffer.size(), pipe)) > 0) result.output.append(buffer.data(), n);
  int status = pclose(pipe);
  result.exitCode = WIFEXITED(status) ? WEXITSTATUS(status) : -1;
  return result;
}

std::string python() { return APBR_PYTHON; }
std::string apbrTool() { return APBR_TOOL_APBR; }

} // namespace apbr::test
