#include "store/box_mean.hpp"

#include <cmath>
#include <cstring>
#include <limits>
#include <type_traits>

namespace apbr::renderer::store {

BoxMeanLevel::BoxMeanLevel(const Index3& fineDims) : fineDims_(fineDims), dims_(levelDims(fineDims, 1)) {
  const auto voxels = static_cast<std::size_t>(dims_[0] * dims_[1]);
  sum_.assign(voxels, 0.0);
  count_.assign(voxels, 0.0);
}

void BoxMeanLevel::clear() {
  std::fill(sum_.begin(), sum_.end(), 0.0);
  std::fill(count_.begin(), count_.end(), 0.0);
}

namespace {

/// Adds one fine slice to the coarse sums: `get(i)` gives fine voxel i's (sum, count).
template <typename Get>
void accumulateSlice(const Index3& fine, const Index3& coarse, std::vector<double>& sum, std::vector<double>& count,
                     Get&& get) {
  for (std::int64_t y = 0; y < fine[1]; ++y) {
    double* sumRow = sum.data() + (y / 2) * coarse[0];
    double* countRow = count.data() + (y / 2) * coarse[0];
    const std::int64_t row = y * fine[0];
    for (std::int64_t x = 0; x < fine[0]; ++x) {
      const auto [s, c] = get(static_cast<std::size_t>(row + x));
      sumRow[x / 2] += s;
      countRow[x / 2] += c;
    }
  }
}

template <typename T>
void accumulateTyped(const Index3& fine, const Index3& coarse, const std::byte* data, std::optional<double> missingValue,
                     std::vector<double>& sum, std::vector<double>& count) {
  if constexpr (std::is_floating_point_v<T>) {
    (void)missingValue; // float fields mark missing voxels with NaN only
    accumulateSlice(fine, coarse, sum, count, [data](std::size_t i) {
      T v;
      std::memcpy(&v, data + i * sizeof(T), sizeof(T));
      return std::isnan(v) ? std::pair{0.0, 0.0} : std::pair{static_cast<double>(v), 1.0};
    });
  } else {
    const bool hasMissing = missingValue.has_value();
    const double missing = missingValue.value_or(0.0);
    accumulateSlice(fine, coarse, sum, count, [data, hasMissing, missing](std::size_t i) {
      T v;
      std::memcpy(&v, data + i * sizeof(T), sizeof(T));
      const auto d = static_cast<double>(v);
      return hasMissing && d == missing ? std::pair{0.0, 0.0} : std::pair{d, 1.0};
    });
  }
}

template <typename T> void storeTyped(double value, std::byte* out) {
  const T v = static_cast<T>(value);
  std::memcpy(out, &v, sizeof(T));
}

} // namespace

bool BoxMeanLevel::addStored(std::int64_t z, std::span<const std::byte> slice, ScalarType type,
                             std::optional<double> missingValue) {
  const std::byte* data = slice.data();
  switch (type) {
  case ScalarType::UInt8: accumulateTyped<std::uint8_t>(fineDims_, dims_, data, missingValue, sum_, count_); break;
  case ScalarType::UInt16: accumulateTyped<std::uint16_t>(fineDims_, dims_, data, missingValue, sum_, count_); break;
  case ScalarType::Int16: accumulateTyped<std::int16_t>(fineDims_, dims_, data, missingValue, sum_, count_); break;
  case ScalarType::Float32: accumulateTyped<float>(fineDims_, dims_, data, missingValue, sum_, count_); break;
  }
  return completes(z);
}

bool BoxMeanLevel::addSums(std::int64_t z, std::span<const double> sums, std::span<const double> counts) {
  accumulateSlice(fineDims_, dims_, sum_, count_, [&](std::size_t i) { return std::pair{sums[i], counts[i]}; });
  return completes(z);
}

double storedMean(ScalarType type, double mean, std::optional<double> missingValue) {
  if (type == ScalarType::Float32) return static_cast<double>(static_cast<float>(mean));
  // Means of integers lie inside the type's range, so rounding cannot overflow it.
  const double rounded = std::round(mean);
  if (missingValue && rounded == *missingValue) return mean > rounded ? rounded + 1.0 : rounded - 1.0;
  return rounded;
}

void BoxMeanLevel::storeSlice(ScalarType type, std::optional<double> missingValue, std::span<std::byte> out) const {
  const std::size_t bpv = bytesPerVoxel(type);
  const double marker = type == ScalarType::Float32 ? std::numeric_limits<double>::quiet_NaN() : missingValue.value_or(0.0);
  for (std::size_t i = 0; i < sum_.size(); ++i) {
    // Without valid voxels: the marker. An integer field without a missing value has none such
    // inside the grid, since every one of its voxels is valid.
    const double value = count_[i] > 0.0 ? storedMean(type, sum_[i] / count_[i], missingValue) : marker;
    std::byte* at = out.data() + i * bpv;
    switch (type) {
    case ScalarType::UInt8: storeTyped<std::uint8_t>(value, at); break;
    case ScalarType::UInt16: storeTyped<std::uint16_t>(value, at); break;
    case ScalarType::Int16: storeTyped<std::int16_t>(value, at); break;
    case ScalarType::Float32: storeTyped<float>(value, at); break;
    }
  }
}

} // namespace apbr::renderer::store
