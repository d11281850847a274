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
  return decodeVoxel(type_, bytes_.data() + index * bytesPerVoxel(type_));
}

} // namespace apbr::renderer
