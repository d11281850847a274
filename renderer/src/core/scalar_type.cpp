#include "apbr/renderer/scalar_type.hpp"

#include "apbr/renderer/errors.hpp"

#include <cstdint>
#include <cstring>

namespace apbr::renderer {

std::size_t bytesPerVoxel(ScalarType type) {
  switch (type) {
  case ScalarType::UInt8: return 1;
  case ScalarType::UInt16: return 2;
  case ScalarType::Int16: return 2;
  case ScalarType::Float32: return 4;
  }
  throwInvariant("valid ScalarType", __FILE__, __LINE__, "unknown scalar type");
}

std::string_view scalarTypeName(ScalarType type) {
  switch (type) {
  case ScalarType::UInt8: return "uint8";
  case ScalarType::UInt16: return "uint16";
  case ScalarType::Int16: return "int16";
  case ScalarType::Float32: return "float32";
  }
  throwInvariant("valid ScalarType", __FILE__, __LINE__, "unknown scalar type");
}

ScalarType parseScalarTypeName(std::string_view name) {
  for (ScalarType t : {ScalarType::UInt8, ScalarType::UInt16, ScalarType::Int16, ScalarType::Float32})
    if (scalarTypeName(t) == name) return t;
  throw DataError("unknown scalar type '" + std::string(name) + "' (expected uint8, uint16, int16 or float32)");
}

std::string_view zarrDtype(ScalarType type) {
  switch (type) {
  case ScalarType::UInt8: return "|u1";
  case ScalarType::UInt16: return "<u2";
  case ScalarType::Int16: return "<i2";
  case ScalarType::Float32: return "<f4";
  }
  throwInvariant("valid ScalarType", __FILE__, __LINE__, "unknown scalar type");
}

double decodeVoxel(ScalarType type, const std::byte* p) {
  // memcpy: the byte buffers the voxels live in have no alignment guarantee for wider types.
  switch (type) {
  case ScalarType::UInt8: return static_cast<double>(std::to_integer<std::uint8_t>(*p));
  case ScalarType::UInt16: { std::uint16_t v; std::memcpy(&v, p, 2); return v; }
  case ScalarType::Int16: { std::int16_t v; std::memcpy(&v, p, 2); return v; }
  case ScalarType::Float32: { float v; std::memcpy(&v, p, 4); return v; }
  }
  throwInvariant("valid ScalarType", __FILE__, __LINE__, "unknown scalar type");
}

ScalarType parseZarrDtype(std::string_view dtype) {
  // One-byte types may be spelled with any byte-order mark.
  if (dtype == "|u1" || dtype == "<u1" || dtype == ">u1") return ScalarType::UInt8;
  if (dtype == "<u2") return ScalarType::UInt16;
  if (dtype == "<i2") return ScalarType::Int16;
  if (dtype == "<f4") return ScalarType::Float32;
  throw DataError("unsupported Zarr dtype '" + std::string(dtype) +
                  "' (supported: |u1, <u2, <i2, <f4; big-endian data must be converted)");
}

} // namespace apbr::renderer
