#include "io/voxel_decoder.hpp"

#include "apbr/renderer/errors.hpp"

#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <type_traits>
#include <utility>

namespace apbr::renderer::io {

namespace {

struct TypeName {
  std::string_view name;
  InputType type;
};

// NRRD's spellings (teem's nrrdTypeStr and its aliases) besides ours.
constexpr std::array kTypeNames{
    TypeName{"int8", InputType::Int8},           TypeName{"signed char", InputType::Int8},
    TypeName{"int8_t", InputType::Int8},         TypeName{"uint8", InputType::UInt8},
    TypeName{"uchar", InputType::UInt8},         TypeName{"unsigned char", InputType::UInt8},
    TypeName{"uint8_t", InputType::UInt8},       TypeName{"int16", InputType::Int16},
    TypeName{"short", InputType::Int16},         TypeName{"short int", InputType::Int16},
    TypeName{"signed short", InputType::Int16},  TypeName{"signed short int", InputType::Int16},
    TypeName{"int16_t", InputType::Int16},       TypeName{"uint16", InputType::UInt16},
    TypeName{"ushort", InputType::UInt16},       TypeName{"unsigned short", InputType::UInt16},
    TypeName{"unsigned short int", InputType::UInt16}, TypeName{"uint16_t", InputType::UInt16},
    TypeName{"int32", InputType::Int32},         TypeName{"int", InputType::Int32},
    TypeName{"signed int", InputType::Int32},    TypeName{"int32_t", InputType::Int32},
    TypeName{"uint32", InputType::UInt32},       TypeName{"uint", InputType::UInt32},
    TypeName{"unsigned int", InputType::UInt32}, TypeName{"uint32_t", InputType::UInt32},
    TypeName{"int64", InputType::Int64},         TypeName{"longlong", InputType::Int64},
    TypeName{"long long", InputType::Int64},     TypeName{"long long int", InputType::Int64},
    TypeName{"signed long long", InputType::Int64}, TypeName{"signed long long int", InputType::Int64},
    TypeName{"int64_t", InputType::Int64},       TypeName{"uint64", InputType::UInt64},
    TypeName{"ulonglong", InputType::UInt64},    TypeName{"unsigned long long", InputType::UInt64},
    TypeName{"unsigned long long int", InputType::UInt64}, TypeName{"uint64_t", InputType::UInt64},
    TypeName{"float32", InputType::Float32},     TypeName{"float", InputType::Float32},
    TypeName{"float64", InputType::Float64},     TypeName{"double", InputType::Float64},
};

template <typename T> T load(const std::byte* p, bool swap) {
  T value;
  if (!swap) {
    std::memcpy(&value, p, sizeof(T));
    return value;
  }
  std::array<std::byte, sizeof(T)> bytes;
  for (std::size_t i = 0; i < sizeof(T); ++i) bytes[i] = p[sizeof(T) - 1 - i];
  std::memcpy(&value, bytes.data(), sizeof(T));
  return value;
}

// Checked before the cast: converting an out-of-range double is undefined. A float input
// compares in its own precision, so -1e34 matches the float nearest to it.
template <typename T> bool holdsExactly(double value) {
  if constexpr (std::is_floating_point_v<T>) {
    return std::isfinite(value) && std::abs(value) <= static_cast<double>(std::numeric_limits<T>::max());
  } else {
    const double upper = std::ldexp(1.0, std::numeric_limits<T>::digits); // max() + 1, exact
    return std::trunc(value) == value && value >= static_cast<double>(std::numeric_limits<T>::lowest()) &&
           value < upper;
  }
}

template <typename T> void store(std::byte* p, T value) { std::memcpy(p, &value, sizeof(T)); }

template <typename Float> bool isFill(Float value) {
  // Ferret's missing value (-1e34) and netCDF's default fill (NC_FILL_FLOAT / NC_FILL_DOUBLE), in
  // the file's own precision, so a float -1e34 (really -9.99999984e33) matches.
  constexpr Float ferret = static_cast<Float>(1e34);
  constexpr Float netcdf = static_cast<Float>(9.9692099683868690e+36);
  const Float magnitude = value < 0 ? -value : value;
  return magnitude == ferret || magnitude == netcdf;
}

// Integer output of the same integer type: only the byte order can change.
template <typename T> void decodeSame(const VoxelDecoder& d, std::span<const std::byte> in, std::span<std::byte> out,
                                      MissingCounts& counts) {
  const std::size_t n = in.size() / sizeof(T);
  const bool countMissing = d.missingValue.has_value();
  const double missing = countMissing ? *d.missingValue : 0.0;
  if (!d.swapBytes && in.data() != out.data()) std::memcpy(out.data(), in.data(), n * sizeof(T));
  for (std::size_t i = 0; (d.swapBytes || countMissing) && i < n; ++i) {
    const T value = load<T>(in.data() + i * sizeof(T), d.swapBytes);
    if (d.swapBytes) store(out.data() + i * sizeof(T), value);
    if (countMissing && static_cast<double>(value) == missing) ++counts.missingValue;
  }
}

template <typename T> void decodeToFloat(const VoxelDecoder& d, std::span<const std::byte> in, std::span<std::byte> out,
                                         MissingCounts& counts) {
  const std::size_t n = in.size() / sizeof(T);
  const bool scaled = d.slope != 1.0 || d.intercept != 0.0;
  const bool hasMissing = d.missingValue.has_value();
  // A missing value the type cannot hold exactly never occurs in the file.
  const bool missingExact = hasMissing && holdsExactly<T>(*d.missingValue);
  const T missing = missingExact ? static_cast<T>(*d.missingValue) : T{};
  constexpr float nan = std::numeric_limits<float>::quiet_NaN();
  for (std::size_t i = 0; i < n; ++i) {
    const T value = load<T>(in.data() + i * sizeof(T), d.swapBytes);
    float result;
    if constexpr (std::is_floating_point_v<T>) {
      if (std::isnan(value)) {
        ++counts.notANumber;
        result = nan;
      } else if (std::isinf(value)) {
        ++counts.infinite;
        result = nan;
      } else if (missingExact && value == missing) {
        ++counts.missingValue;
        counts.givenMissing = *d.missingValue;
        result = nan;
      } else if (isFill(value)) {
        if (counts.fillValue++ == 0) counts.firstFill = static_cast<double>(value);
        result = nan;
      } else {
        const double v = scaled ? d.slope * static_cast<double>(value) + d.intercept : static_cast<double>(value);
        result = static_cast<float>(v);
        if (std::isinf(result)) { // float64 beyond float32's range
          ++counts.infinite;
          result = nan;
        }
      }
    } else {
      if (missingExact && value == missing) {
        ++counts.missingValue;
        counts.givenMissing = *d.missingValue;
        result = nan;
      } else {
        result = static_cast<float>(scaled ? d.slope * static_cast<double>(value) + d.intercept
                                           : static_cast<double>(value));
      }
    }
    store(out.data() + i * sizeof(float), result);
  }
}

template <typename T> void decodeTyped(const VoxelDecoder& d, std::span<const std::byte> in, std::span<std::byte> out,
                                       MissingCounts& counts) {
  if (d.output == ScalarType::Float32) decodeToFloat<T>(d, in, out, counts);
  else decodeSame<T>(d, in, out, counts);
}

} // namespace

MissingCounts& MissingCounts::operator+=(const MissingCounts& other) {
  if (fillValue == 0 && other.fillValue > 0) firstFill = other.firstFill;
  if (missingValue == 0 && other.missingValue > 0) givenMissing = other.givenMissing;
  voxels += other.voxels;
  notANumber += other.notANumber;
  infinite += other.infinite;
  fillValue += other.fillValue;
  missingValue += other.missingValue;
  return *this;
}

std::optional<InputType> parseInputType(std::string_view name) {
  for (const auto& entry : kTypeNames)
    if (entry.name == name) return entry.type;
  return std::nullopt;
}

std::string_view inputTypeName(InputType type) {
  switch (type) {
  case InputType::Int8: return "int8";
  case InputType::UInt8: return "uint8";
  case InputType::Int16: return "int16";
  case InputType::UInt16: return "uint16";
  case InputType::Int32: return "int32";
  case InputType::UInt32: return "uint32";
  case InputType::Int64: return "int64";
  case InputType::UInt64: return "uint64";
  case InputType::Float32: return "float32";
  case InputType::Float64: return "float64";
  }
  throwInvariant("valid InputType", __FILE__, __LINE__, "unknown input type");
}

std::size_t inputTypeBytes(InputType type) {
  switch (type) {
  case InputType::Int8:
  case InputType::UInt8: return 1;
  case InputType::Int16:
  case InputType::UInt16: return 2;
  case InputType::Int32:
  case InputType::UInt32:
  case InputType::Float32: return 4;
  case InputType::Int64:
  case InputType::UInt64:
  case InputType::Float64: return 8;
  }
  throwInvariant("valid InputType", __FILE__, __LINE__, "unknown input type");
}

bool isFloatInput(InputType type) { return type == InputType::Float32 || type == InputType::Float64; }

ScalarType storedTypeFor(InputType type) {
  switch (type) {
  case InputType::UInt8: return ScalarType::UInt8;
  case InputType::UInt16: return ScalarType::UInt16;
  case InputType::Int16: return ScalarType::Int16;
  default: return ScalarType::Float32;
  }
}

ScalarType VoxelDecoder::outputFor(InputType input, double slope, double intercept) {
  if (slope != 1.0 || intercept != 0.0) return ScalarType::Float32;
  return storedTypeFor(input);
}

void VoxelDecoder::decode(std::span<const std::byte> in, std::span<std::byte> out, MissingCounts& counts) const {
  const std::size_t n = in.size() / inputTypeBytes(input);
  APBR_CHECK(n * inputTypeBytes(input) == in.size(), "input is not a whole number of voxels");
  APBR_CHECK(out.size() == n * bytesPerVoxel(output), "output size does not match the input");
  APBR_CHECK(output == ScalarType::Float32 || storedTypeFor(input) == output, "integer output of another type");
  counts.voxels += static_cast<std::int64_t>(n);
  switch (input) {
  case InputType::Int8: decodeTyped<std::int8_t>(*this, in, out, counts); break;
  case InputType::UInt8: decodeTyped<std::uint8_t>(*this, in, out, counts); break;
  case InputType::Int16: decodeTyped<std::int16_t>(*this, in, out, counts); break;
  case InputType::UInt16: decodeTyped<std::uint16_t>(*this, in, out, counts); break;
  case InputType::Int32: decodeTyped<std::int32_t>(*this, in, out, counts); break;
  case InputType::UInt32: decodeTyped<std::uint32_t>(*this, in, out, counts); break;
  case InputType::Int64: decodeTyped<std::int64_t>(*this, in, out, counts); break;
  case InputType::UInt64: decodeTyped<std::uint64_t>(*this, in, out, counts); break;
  case InputType::Float32: decodeTyped<float>(*this, in, out, counts); break;
  case InputType::Float64: decodeTyped<double>(*this, in, out, counts); break;
  }
}

} // namespace apbr::renderer::io
