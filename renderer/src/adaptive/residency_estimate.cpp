#include "apbr/renderer/residency_estimate.hpp"

#include "apbr/renderer/errors.hpp"

#include <algorithm>

namespace apbr::renderer {

ResidentFormat residentFormatOf(const FieldInfo& field) {
  if (field.missingValue) return ResidentFormat::R32F;
  switch (field.type) {
  case ScalarType::UInt8: return ResidentFormat::R8;
  case ScalarType::UInt16: return ResidentFormat::R16;
  case ScalarType::Int16:
  case ScalarType::Float32: return ResidentFormat::R32F;
  }
  throw InvariantError("residentFormatOf: unknown scalar type");
}

std::int64_t residentFormatBytes(ResidentFormat format) {
  switch (format) {
  case ResidentFormat::R8: return 1;
  case ResidentFormat::R16: return 2;
  case ResidentFormat::R32F: return 4;
  }
  throw InvariantError("residentFormatBytes: unknown format");
}

std::int64_t residentTexelBytes(const FieldInfo& field) { return residentFormatBytes(residentFormatOf(field)); }

Index3 residentSlotExtent(const BrickGrid& grid) {
  Index3 extent{};
  for (int a = 0; a < 3; ++a) extent[a] = std::min(grid.brickSize, grid.dims[a]) + 2 * kResidentBrickApron;
  return extent;
}

std::int64_t residentBrickBytes(const FieldInfo& field, const BrickGrid& grid) {
  const Index3 extent = residentSlotExtent(grid);
  return extent[0] * extent[1] * extent[2] * residentTexelBytes(field);
}

std::int64_t brickTableBytes(std::int64_t brickCount, std::size_t residentFieldCount) {
  // sizeof(gl::BrickTableHeader): two ivec4, 8 atlas scales (vec4), 32 slot bases (uint),
  // 32 value ranges (vec4); brick_residency.hpp static_asserts the same sum.
  constexpr std::int64_t kHeaderBytes = 32 + 8 * 16 + 32 * 4 + 32 * 16;
  return kHeaderBytes + 16 * brickCount * (1 + static_cast<std::int64_t>(residentFieldCount));
}

BrickLayout BrickLayout::gl() {
  return {residentBrickBytes,
          [](const DatasetInfo& info, std::size_t residentFields) {
            return brickTableBytes(info.brickGrid().count(), residentFields);
          }};
}

std::int64_t gpuBytesForBricks(const GpuMemoryAccount& account, std::int64_t deviceFreeBytes) {
  const std::int64_t bricks = account.used(GpuMemoryUse::Bricks);
  // available() clamps at zero when this account is over its limit; what is left after the
  // bricks are freed is then limit - (used - bricks), which the clamp would overstate.
  std::int64_t bytes = std::min(account.available() + bricks, account.limit() - (account.used() - bricks));
  if (deviceFreeBytes >= 0) bytes = std::min(bytes, deviceFreeBytes + bricks);
  return std::max<std::int64_t>(0, bytes);
}

ResidencyEstimate estimateResidency(const DatasetInfo& info, const std::vector<FieldLayer>& layers,
                                    const BrickOccupancy& occupancy, const FrustumQuery& frustum,
                                    const GpuMemoryAccount& account, std::int64_t deviceFreeBytes,
                                    const BrickLayout& layout) {
  const BrickGrid& grid = occupancy.grid();
  APBR_CHECK(grid.dims == info.grid.dims && grid.brickSize == info.brickSize, "occupancy of another dataset");
  APBR_CHECK(layers.size() <= 32, "at most 32 field layers");
  std::vector<std::size_t> fields;
  for (const FieldLayer& layer : layers) {
    APBR_CHECK(layer.field < info.fields.size(), "layer names a field the dataset lacks");
    fields.push_back(layer.field);
  }
  std::sort(fields.begin(), fields.end());
  fields.erase(std::unique(fields.begin(), fields.end()), fields.end());
  // Per resident field, the layers drawing it as a bit mask over BrickOccupancy's layer bits.
  std::vector<std::uint32_t> layerMask(fields.size(), 0);
  std::vector<std::int64_t> slotBytes(fields.size(), 0);
  for (std::size_t f = 0; f < fields.size(); ++f) {
    for (std::size_t i = 0; i < layers.size(); ++i)
      if (layers[i].field == fields[f]) layerMask[f] |= 1u << i;
    slotBytes[f] = layout.slotBytes(info.fields[fields[f]], grid);
  }

  ResidencyEstimate e;
  e.bricks = grid.count();
  const std::vector<std::uint8_t> intersecting = frustum.intersectingBricks(grid);
  for (std::int64_t b = 0; b < e.bricks; ++b) {
    const Index3 brick = grid.fromLinear(b);
    const bool occupied = occupancy.occupied(brick);
    const bool inside = intersecting[static_cast<std::size_t>(b)] != 0;
    e.occupiedBricks += occupied;
    e.intersectingBricks += inside;
    if (!occupied || !inside) continue;
    ++e.visibleBricks;
    for (std::size_t f = 0; f < fields.size(); ++f) {
      bool needed = false;
      for (std::size_t i = 0; i < layers.size() && !needed; ++i)
        needed = ((layerMask[f] >> i) & 1u) && occupancy.occupied(i, brick);
      if (!needed) continue;
      ++e.residentSlots;
      e.brickBytes += slotBytes[f];
    }
  }
  e.tableBytes = layout.tableBytes(info, fields.size());
  e.dataBytes = e.brickBytes + e.tableBytes;
  e.accountAvailable = account.available();
  e.chargedBrickBytes = account.used(GpuMemoryUse::Bricks);
  e.deviceFreeBytes = deviceFreeBytes < 0 ? -1 : deviceFreeBytes;
  e.gpuBytes = gpuBytesForBricks(account, deviceFreeBytes);
  return e;
}

} // namespace apbr::renderer
