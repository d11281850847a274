#pragma once
// Element types of input files and their conversion into the stored types: byte order, scaling,
// and the marking of missing voxels.
#include "apbr/renderer/scalar_type.hpp"

#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>

namespace apbr::renderer::io {

enum class InputType : std::uint8_t { Int8, UInt8, Int16, UInt16, Int32, UInt32, Int64, UInt64, Float32, Float64 };

/// Our names (uint8, int16, float32, ...) and NRRD's spellings (uchar, short, unsigned int,
/// float, double, int16_t, ...); nullopt if unknown.
std::optional<InputType> parseInputType(std::string_view name);
std::string_view inputTypeName(InputType type);
std::size_t inputTypeBytes(InputType type);
bool isFloatInput(InputType type);
/// The stored type for an input type: the same where the store has it, else float32.
ScalarType storedTypeFor(InputType type);

/// What the decoder found, summed over everything it decoded.
struct MissingCounts {
  std::int64_t voxels = 0;       // voxels decoded
  std::int64_t notANumber = 0;   // NaN in the file
  std::int64_t infinite = 0;     // +-inf in the file, or float64 beyond float32's range
  std::int64_t fillValue = 0;    // a conventional fill value (+-1e34, +-9.96921e36)
  double firstFill = 0.0;        // one of them, for the message
  std::int64_t missingValue = 0; // the caller's missing value
  double givenMissing = 0.0;      // that value, for the message

  std::int64_t missing() const { return notANumber + infinite + fillValue + missingValue; }
  MissingCounts& operator+=(const MissingCounts& other);
};

/// Converts voxels from the file's representation to the stored one.
struct VoxelDecoder {
  InputType input = InputType::UInt8;
  bool swapBytes = false; // the file's byte order is not this machine's
  ScalarType output = ScalarType::UInt8;
  double slope = 1.0;     // output = slope * value + intercept (float32 outputs only)
  double intercept = 0.0;
  std::optional<double> missingValue; // as stored in the file

  /// The output type for `input` with this scaling: float32 when scaled.
  static ScalarType outputFor(InputType input, double slope, double intercept);
  /// Input and output have the same bytes per voxel, so decoding can run in place.
  bool sameSize() const { return inputTypeBytes(input) == bytesPerVoxel(output); }
  /// Decodes in.size() / inputTypeBytes(input) voxels into `out`; `in` and `out` may be the same
  /// memory when sameSize().
  void decode(std::span<const std::byte> in, std::span<std::byte> out, MissingCounts& counts) const;
};

} // namespace apbr::renderer::io
