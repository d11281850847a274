#pragma once
// Helpers for the reader and import tests: writing small inputs, reading whole steps through the
// SlabReader interface, running Python (nibabel, numpy, zarr) as an independent reader.
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/importers.hpp"

#include "test_support.hpp"

#include <gtest/gtest.h>
#include <zlib.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <functional>
#include <limits>
#include <string>
#include <vector>

namespace apbr::test {

using renderer::DataError;
using renderer::ImportRequest;
using renderer::Index3;
using renderer::InputVolume;
using renderer::ReadOptions;
using renderer::RequestError;
using renderer::ScalarType;

inline void writeBytes(const std::filesystem::path& path, const void* data, std::size_t size) {
  std::ofstream out(path, std::ios::binary);
  out.write(static_cast<const char*>(data), static_cast<std::streamsize>(size));
  ASSERT_TRUE(out.good()) << path;
}

inline void writeText(const std::filesystem::path& path, const std::string& text) {
  writeBytes(path, text.data(), text.size());
}

template <typename T> void writeValues(const std::filesystem::path& path, const std::vector<T>& values) {
  writeBytes(path, values.data(), values.size() * sizeof(T));
}

inline std::vector<std::uint8_t> readFileBytes(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

/// gzip-compresses `data` (a gzip member, as `gzip` writes it).
inline std::vector<std::uint8_t> gzipBytes(const void* data, std::size_t size) {
  z_stream stream{};
  EXPECT_EQ(deflateInit2(&stream, 6, Z_DEFLATED, 15 + 16, 8, Z_DEFAULT_STRATEGY), Z_OK);
  std::vector<std::uint8_t> out(deflateBound(&stream, static_cast<uLong>(size)) + 64);
  stream.next_in = static_cast<Bytef*>(const_cast<void*>(data));
  stream.avail_in = static_cast<uInt>(size);
  stream.next_out = out.data();
  stream.avail_out = static_cast<uInt>(out.size());
  EXPECT_EQ(deflate(&stream, Z_FINISH), Z_STREAM_END);
  out.resize(stream.total_out);
  deflateEnd(&stream);
  return out;
}

/// Reads one step through its SlabReader in slabs of `slab` slices (an odd number, so slab
/// boundaries fall anywhere), as the store writer would.
inline std::vector<std::byte> readStep(InputVolume& volume, std::int64_t step, std::int64_t slab = 3) {
  const auto reader = volume.openStep(step);
  const Index3 d = reader->dims();
  const std::size_t slice = static_cast<std::size_t>(d[0] * d[1]) * renderer::bytesPerVoxel(reader->type());
  std::vector<std::byte> all(slice * static_cast<std::size_t>(d[2]));
  for (std::int64_t z = 0; z < d[2]; z += slab) {
    const std::int64_t n = std::min(slab, d[2] - z);
    reader->readSlab(z, n, std::span(all).subspan(slice * static_cast<std::size_t>(z), slice * static_cast<std::size_t>(n)));
  }
  return all;
}

template <typename T> std::vector<T> asValues(const std::vector<std::byte>& bytes) {
  std::vector<T> values(bytes.size() / sizeof(T));
  std::memcpy(values.data(), bytes.data(), values.size() * sizeof(T));
  return values;
}

/// Expects `call` to throw E whose message contains every one of `parts`.
template <typename E>
void expectError(const std::function<void()>& call, const std::vector<std::string>& parts) {
  try {
    call();
    ADD_FAILURE() << "no exception; expected one mentioning '" << parts.front() << "'";
  } catch (const E& e) {
    for (const auto& part : parts) EXPECT_NE(std::string(e.what()).find(part), std::string::npos) << e.what();
    EXPECT_EQ(std::string(e.what()).find('\n'), std::string::npos) << "multi-line message: " << e.what();
  }
}

/// Writes `script` to the temp dir and runs it with Debian's python3; fails the test on error.
inline std::string runPython(const TempDir& dir, const std::string& script) {
  const auto path = dir / "script.py";
  writeText(path, script);
  const CommandResult result = runCommand(python() + " " + path.string());
  EXPECT_EQ(result.exitCode, 0) << result.output;
  return result.output;
}

/// Entries of a directory (to check that nothing, not even a partial store, was left behind).
inline std::vector<std::string> listing(const std::filesystem::path& dir) {
  std::vector<std::string> names;
  for (const auto& e : std::filesystem::directory_iterator(dir)) names.push_back(e.path().filename().string());
  std::sort(names.begin(), names.end());
  return names;
}

/// prefix + n + suffix, appended piecewise: GCC 12's -Wrestrict misfires on "literal" +
/// std::string temporaries (GCC bug 105651).
inline std::string numbered(std::string_view prefix, long long n, std::string_view suffix) {
  std::string text(prefix);
  text += std::to_string(n);
  text += suffix;
  return text;
}

inline bool sameFloat(float a, float b) { return (std::isnan(a) && std::isnan(b)) || a == b; }

} // namespace apbr::test
