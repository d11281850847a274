#include "apbr/renderer/brick.hpp"

#include "apbr/renderer/errors.hpp"

#include <cstdint>
#include <cstring>

namespace apbr::renderer {

BrickData::BrickData(ScalarType type, std::int64_t edge)
    : type_(type), edge_(edge), bytes_(static_cast<std::size_t>(edge * edge * edge) * bytesPerVoxel(type)) {
  APBR_CHECK(edge > 0, "brick edge must be positive");
}

double BrickData::valueAt(std::size_t index) const {
  // memcpy: the byte buffer has no alignment guarantee for wider types.
  const std::byte* p = bytes_.data() + index * bytesPerVoxel(type_);
  switch (type_) {
  case ScalarType::UInt8: return static_cast<double>(std::to_integer<std::uint8_t>(*p));
  case ScalarType::UInt16: { std::uint16_t v; std::memcpy(&v, p, 2); return v; }
  case ScalarType::Int16: { std::int16_t v; std::memcpy(&v, p, 2); return v; }
  case ScalarType::Float32: { float v; std::memcpy(&v, p, 4); return v; }
  }
  return 0.0;
}

} // namespace apbr::renderer
