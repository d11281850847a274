#pragma once
// Helpers shared by the libFuzzer targets: the readers under test open files, so each input is
// written to a scratch directory private to the fuzzing process, removed when it exits.

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <string>
#include <string_view>
#include <system_error>
#include <unistd.h>

namespace apbr::fuzz {

/// The process's scratch directory, created on first use. libFuzzer ends with _Exit, so no
/// exit handler removes it: each process instead removes the directories of processes that are
/// gone (run.sh also points TMPDIR at a folder of its own and deletes it).
inline const std::filesystem::path& scratchDir() {
  static const std::filesystem::path dir = [] {
    const auto base = std::filesystem::temp_directory_path();
    const std::string prefix = "apbr-fuzz-";
    std::error_code ignored;
    for (const auto& entry : std::filesystem::directory_iterator(base, ignored)) {
      const auto name = entry.path().filename().string();
      if (name.rfind(prefix, 0) != 0) continue;
      const auto pid = name.substr(prefix.size());
      if (pid.empty() || pid.find_first_not_of("0123456789") != std::string::npos) continue;
      if (!std::filesystem::exists("/proc/" + pid)) std::filesystem::remove_all(entry.path(), ignored);
    }
    auto path = base / (prefix + std::to_string(::getpid()));
    std::filesystem::create_directories(path);
    return path;
  }();
  return dir;
}

inline void writeFile(const std::filesystem::path& file, std::string_view bytes) {
  std::ofstream out(file, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
  if (!out) std::abort(); // a full /tmp would make every later input meaningless
}

inline std::string_view asText(const std::uint8_t* data, std::size_t size) {
  return {reinterpret_cast<const char*>(data), size};
}

/// A violated property of the code under test: abort so libFuzzer records the input.
[[noreturn]] inline void fail(const char* what) {
  std::fprintf(stderr, "property violated: %s\n", what);
  std::abort();
}

} // namespace apbr::fuzz
