#include "apbr/renderer/brick.hpp"

#include "apbr/renderer/errors.hpp"

#include <cstdint>
#include <cstring>
#include <string>

namespace apbr::renderer {

BrickData::BrickData(ScalarType type, std::int64_t edge)
    : type_(type), edge_(edge), bytes_(static_cast<std::size_t>(edge * edge * edge) * bytesPerVoxel(type)) {
  APBR_CHECK(edge > 0, "brick edge must be positive");
}

double BrickData::valueAt(std::size_t index) const {
  return decodeVoxel(type_, bytes_.data() + index * bytesPerVoxel(type_));
}

namespace {

void checkOnlyLevel(const BrickSource& source, int level) {
  if (level != 0)
    throw RequestError("level " + std::to_string(level) + " asked of dataset '" + source.info().name +
                       "', which has one level of detail (level 0)");
}

} // namespace

BrickData BrickSource::readLevelBrick(std::size_t field, std::int64_t step, int level, const Index3& brick) const {
  checkOnlyLevel(*this, level);
  return readBrick(field, step, brick);
}

BrickRange BrickSource::levelBrickRange(std::size_t field, std::int64_t step, int level, const Index3& brick) const {
  checkOnlyLevel(*this, level);
  return brickRange(field, step, brick);
}

} // namespace apbr::renderer
