#pragma once
// Helpers shared by the store tests: a deterministic voxel pattern (the same formula lives in
// zarr_interop.py, so both sides of the interop tests can recompute it), datasets built from it,
// and brute-force references.
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdint>
#include <limits>
#include <string>

namespace apbr::test {

using renderer::BrickRange;
using renderer::DatasetInfo;
using renderer::FieldInfo;
using renderer::Index3;
using renderer::MemoryDataset;
using renderer::ScalarType;

/// A 64-bit mix of a voxel's linear index (splitmix-style): every output bit depends on every
/// input bit, so the pattern exercises all bits of every stored type.
inline std::uint64_t patternBits(std::uint64_t linear, std::uint64_t salt) {
  std::uint64_t x = linear * 0x9E3779B97F4A7C15ull + salt * 0xD1B54A32D192ED03ull;
  x ^= x >> 29;
  x *= 0xBF58476D1CE4E5B9ull;
  x ^= x >> 32;
  return x;
}

/// The missing-value marker of a field as a double (NaN for float fields; nullopt: none).
inline std::optional<double> missingMarker(const FieldInfo& f) {
  if (f.type == ScalarType::Float32) return std::numeric_limits<double>::quiet_NaN();
  return f.missingValue;
}

/// Voxel (x, y, z) of field `field` at step `t`: the hashed pattern, except that at step 0 the
/// whole brick (1, 0, 0) holds the field's missing marker, so one brick is all-missing.
inline double patternValue(const DatasetInfo& info, std::size_t field, std::int64_t t, std::int64_t x, std::int64_t y,
                           std::int64_t z) {
  const FieldInfo& f = info.fields[field];
  const std::int64_t b = info.brickSize;
  if (t == 0 && x >= b && x < 2 * b && y < b && z < b)
    if (const auto m = missingMarker(f)) return *m;
  const Index3& d = info.grid.dims;
  const auto linear = static_cast<std::uint64_t>(((t * d[2] + z) * d[1] + y) * d[0] + x);
  const std::uint64_t h = patternBits(linear, field + 1);
  switch (f.type) {
  case ScalarType::UInt8: return static_cast<double>(h >> 56);
  case ScalarType::UInt16: return static_cast<double>(h >> 48);
  case ScalarType::Int16: return static_cast<double>(static_cast<std::int16_t>(static_cast<std::uint16_t>(h >> 48)));
  case ScalarType::Float32:
    if ((h & 31) == 0) return std::numeric_limits<double>::quiet_NaN();
    // 24-bit integers over 1024: exact in float32, negative and positive, with fractions.
    return (static_cast<double>(static_cast<std::int64_t>(h >> 40)) - 8388608.0) / 1024.0;
  }
  return 0.0;
}

/// The four-field dataset the interop script also builds: one field per type, two with
/// missing values.
inline DatasetInfo patternInfo(Index3 dims = {70, 33, 5}, std::int64_t brickSize = 16, std::int64_t steps = 3) {
  DatasetInfo info;
  info.name = "pattern";
  info.description = "deterministic test pattern";
  info.grid.dims = dims;
  info.grid.spacing = {0.5, 0.25, 2.0};
  info.grid.origin = {1.0, -2.0, 3.0};
  info.brickSize = brickSize;
  info.timeValues.clear();
  for (std::int64_t t = 0; t < steps; ++t) info.timeValues.push_back(0.5 * static_cast<double>(t));
  info.fields = {FieldInfo{"u8", ScalarType::UInt8, 0, 0, 7.0, ""},
                 FieldInfo{"u16", ScalarType::UInt16, 0, 0, std::nullopt, "counts"},
                 FieldInfo{"i16", ScalarType::Int16, 0, 0, -32768.0, ""},
                 FieldInfo{"f32", ScalarType::Float32, 0, 0, std::nullopt, "m/s"}};
  return info;
}

/// A one-field variant for tests that vary the type.
inline DatasetInfo singleFieldInfo(ScalarType type, Index3 dims = {70, 33, 5}, std::int64_t brickSize = 16,
                                   std::int64_t steps = 2) {
  DatasetInfo info = patternInfo(dims, brickSize, steps);
  for (const FieldInfo& f : info.fields)
    if (f.type == type) info.fields = {f};
  return info;
}

inline void fillPattern(MemoryDataset& data) {
  const DatasetInfo& info = data.info();
  const Index3& d = info.grid.dims;
  for (std::size_t f = 0; f < info.fields.size(); ++f)
    for (std::int64_t t = 0; t < info.stepCount(); ++t)
      for (std::int64_t z = 0; z < d[2]; ++z)
        for (std::int64_t y = 0; y < d[1]; ++y)
          for (std::int64_t x = 0; x < d[0]; ++x) data.set(f, t, {x, y, z}, patternValue(info, f, t, x, y, z));
}

/// Writes every field and step of `data` to a new store at `path` and commits it.
inline void writeStore(const MemoryDataset& data, const std::filesystem::path& path, renderer::StoreWriteOptions options = {}) {
  renderer::ZarrStoreWriter writer(path, data.info(), std::move(options));
  for (std::size_t f = 0; f < data.info().fields.size(); ++f)
    for (std::int64_t t = 0; t < data.info().stepCount(); ++t) writer.writeStep(f, t, *data.slabReader(f, t));
  writer.commit();
}

inline bool isMissing(const FieldInfo& f, double v) {
  return std::isnan(v) || (f.missingValue && v == *f.missingValue);
}

/// Min/max of the valid voxels of one brick, voxel by voxel through MemoryDataset::get().
inline BrickRange bruteForceRange(const MemoryDataset& data, std::size_t field, std::int64_t step, const Index3& brick) {
  const renderer::BrickGrid grid = data.info().brickGrid();
  const Index3 begin = grid.voxelBegin(brick);
  const Index3 end = grid.voxelEnd(brick);
  double lo = std::numeric_limits<double>::infinity();
  double hi = -lo;
  for (std::int64_t z = begin[2]; z < end[2]; ++z)
    for (std::int64_t y = begin[1]; y < end[1]; ++y)
      for (std::int64_t x = begin[0]; x < end[0]; ++x) {
        const double v = data.get(field, step, {x, y, z});
        if (isMissing(data.info().fields[field], v)) continue;
        lo = std::min(lo, v);
        hi = std::max(hi, v);
      }
  if (lo > hi) return {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::quiet_NaN()};
  return {static_cast<float>(lo), static_cast<float>(hi)};
}

/// Equal, or both NaN.
inline bool sameValue(double a, double b) { return (std::isnan(a) && std::isnan(b)) || a == b; }

/// Expects `call` to throw a DataError whose message contains `needle`.
template <typename Call> void expectDataError(Call&& call, const std::string& needle) {
  try {
    call();
    ADD_FAILURE() << "expected a DataError mentioning '" << needle << "', got no exception";
  } catch (const renderer::DataError& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << "message: " << e.what();
  }
}

template <typename Call> void expectRequestError(Call&& call, const std::string& needle) {
  try {
    call();
    ADD_FAILURE() << "expected a RequestError mentioning '" << needle << "', got no exception";
  } catch (const renderer::RequestError& e) {
    EXPECT_NE(std::string(e.what()).find(needle), std::string::npos) << "message: " << e.what();
  }
}

/// Every voxel of every brick of `store` equals `data` inside the grid.
inline void expectSameVoxels(const renderer::ZarrStore& store, const MemoryDataset& data) {
  const DatasetInfo& info = data.info();
  const renderer::BrickGrid grid = info.brickGrid();
  for (std::size_t f = 0; f < info.fields.size(); ++f)
    for (std::int64_t t = 0; t < info.stepCount(); ++t)
      for (std::int64_t i = 0; i < grid.count(); ++i) {
        const Index3 b = grid.fromLinear(i);
        const renderer::BrickData brick = store.readBrick(f, t, b);
        ASSERT_EQ(brick.type(), info.fields[f].type);
        ASSERT_EQ(brick.edge(), info.brickSize);
        const Index3 begin = grid.voxelBegin(b);
        const Index3 end = grid.voxelEnd(b);
        int mismatches = 0;
        for (std::int64_t z = begin[2]; z < end[2]; ++z)
          for (std::int64_t y = begin[1]; y < end[1]; ++y)
            for (std::int64_t x = begin[0]; x < end[0]; ++x) {
              const double stored = brick.value(x - begin[0], y - begin[1], z - begin[2]);
              const double expected = data.get(f, t, {x, y, z});
              if (!sameValue(stored, expected) && mismatches++ < 5)
                ADD_FAILURE() << "field " << f << " step " << t << " voxel " << x << "," << y << "," << z << ": " << stored
                              << " != " << expected;
            }
      }
}

} // namespace apbr::test
