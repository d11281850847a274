#pragma once
// Element types a field can be stored as, and their Zarr spellings.
#include <cstddef>
#include <cstdint>
#include <string>
#include <string_view>

namespace apbr::renderer {

enum class ScalarType : std::uint8_t { UInt8, UInt16, Int16, Float32 };

std::size_t bytesPerVoxel(ScalarType type);
std::string_view scalarTypeName(ScalarType type);            // "uint8", "uint16", "int16", "float32"
ScalarType parseScalarTypeName(std::string_view name);       // throws DataError on an unknown name
std::string_view zarrDtype(ScalarType type);                 // little-endian: "|u1", "<u2", "<i2", "<f4"
ScalarType parseZarrDtype(std::string_view dtype);           // throws DataError if unsupported
/// One stored (little-endian) voxel as a double; `p` needs no alignment.
double decodeVoxel(ScalarType type, const std::byte* p);

} // namespace apbr::renderer
