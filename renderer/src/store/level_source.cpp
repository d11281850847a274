// LevelSource: one level of a pyramid as a dataset of its own (level_of_detail.hpp).
#include "apbr/renderer/level_of_detail.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <cmath>
#include <string>

namespace apbr::renderer {

LevelSource::LevelSource(const BrickSource& parent, int level) : parent_(parent), level_(level), info_(parent.info()) {
  if (level < 0 || level >= parent.levelCount())
    throw RequestError("level " + std::to_string(level) + " asked of dataset '" + parent.info().name + "', which has " +
                       std::to_string(parent.levelCount()) + " levels of detail");
  info_.grid = levelGrid(parent.info().grid, level);
  if (level > 0) info_.description += (info_.description.empty() ? "" : " ") + std::string("(level ") +
                                      std::to_string(level) + ")";
}

BrickData LevelSource::readBrick(std::size_t field, std::int64_t step, const Index3& brick) const {
  return parent_.readLevelBrick(field, step, level_, brick);
}

BrickRange LevelSource::brickRange(std::size_t field, std::int64_t step, const Index3& brick) const {
  return parent_.levelBrickRange(field, step, level_, brick);
}

void LevelOfDetailSettings::validate() const {
  if (!(pixelsPerVoxel > 0.0) || !std::isfinite(pixelsPerVoxel))
    throw RequestError("level of detail: pixels per voxel must be finite and > 0");
  if (!(streamWaitSeconds >= 0.0 && streamWaitSeconds <= 10.0))
    throw RequestError("level of detail: stream wait seconds must be in [0, 10]");
}

} // namespace apbr::renderer
