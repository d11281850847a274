#include "store/value_range.hpp"

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>

namespace apbr::renderer::store {

void ValueRange::merge(const ValueRange& other) {
  min = std::min(min, other.min);
  max = std::max(max, other.max);
}

BrickRange ValueRange::toBrickRange() const {
  if (empty()) return {std::numeric_limits<float>::quiet_NaN(), std::numeric_limits<float>::quiet_NaN()};
  return {static_cast<float>(min), static_cast<float>(max)};
}

namespace {

template <typename T>
void accumulateTyped(const std::byte* data, std::size_t count, std::optional<double> missingValue, ValueRange& range) {
  // Accumulate in T, not double: the loop then vectorises, and every stored type converts to
  // double exactly afterwards.
  T lo = std::numeric_limits<T>::max();
  T hi = std::numeric_limits<T>::lowest();
  bool any = false;
  if constexpr (std::is_floating_point_v<T>) {
    (void)missingValue; // float fields mark missing voxels with NaN only
    for (std::size_t i = 0; i < count; ++i) {
      T v;
      std::memcpy(&v, data + i * sizeof(T), sizeof(T));
      if (std::isnan(v)) continue;
      lo = std::min(lo, v);
      hi = std::max(hi, v);
      any = true;
    }
  } else {
    // A missing value that T cannot represent never occurs in the data.
    std::optional<T> missing;
    if (missingValue && *missingValue >= static_cast<double>(std::numeric_limits<T>::lowest()) &&
        *missingValue <= static_cast<double>(std::numeric_limits<T>::max()) &&
        std::floor(*missingValue) == *missingValue)
      missing = static_cast<T>(*missingValue);
    for (std::size_t i = 0; i < count; ++i) {
      T v;
      std::memcpy(&v, data + i * sizeof(T), sizeof(T));
      if (missing && v == *missing) continue;
      lo = std::min(lo, v);
      hi = std::max(hi, v);
      any = true;
    }
  }
  if (!any) return;
  range.min = std::min(range.min, static_cast<double>(lo));
  range.max = std::max(range.max, static_cast<double>(hi));
}

} // namespace

void accumulateRange(ScalarType type, const std::byte* data, std::size_t count, std::optional<double> missingValue,
                     ValueRange& range) {
  switch (type) {
  case ScalarType::UInt8: accumulateTyped<std::uint8_t>(data, count, missingValue, range); return;
  case ScalarType::UInt16: accumulateTyped<std::uint16_t>(data, count, missingValue, range); return;
  case ScalarType::Int16: accumulateTyped<std::int16_t>(data, count, missingValue, range); return;
  case ScalarType::Float32: accumulateTyped<float>(data, count, missingValue, range); return;
  }
}

} // namespace apbr::renderer::store
