#include "gl/brick_residency.hpp"

#include "apbr/renderer/errors.hpp"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <array>
#include <bit>
#include <cmath>
#include <cstring>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <type_traits>

namespace apbr::renderer::gl {

AtlasFormat atlasFormatOf(const FieldInfo& field) {
  if (field.missingValue) return AtlasFormat::R32F;
  switch (field.type) {
  case ScalarType::UInt8: return AtlasFormat::R8;
  case ScalarType::UInt16: return AtlasFormat::R16;
  case ScalarType::Int16:
  case ScalarType::Float32: return AtlasFormat::R32F;
  }
  throw InvariantError("atlasFormatOf: unknown scalar type");
}

namespace {

constexpr int kFormatCount = 3;

GLenum internalFormatOf(AtlasFormat f) {
  switch (f) {
  case AtlasFormat::R8: return GL_R8;
  case AtlasFormat::R16: return GL_R16;
  case AtlasFormat::R32F: return GL_R32F;
  }
  return GL_R32F;
}

GLenum pixelTypeOf(AtlasFormat f) {
  switch (f) {
  case AtlasFormat::R8: return GL_UNSIGNED_BYTE;
  case AtlasFormat::R16: return GL_UNSIGNED_SHORT;
  case AtlasFormat::R32F: return GL_FLOAT;
  }
  return GL_FLOAT;
}

/// What a normalised texel of 1.0 stands for: the shader multiplies by it to get the voxel value.
float valueScaleOf(AtlasFormat f) {
  switch (f) {
  case AtlasFormat::R8: return 255.0f;
  case AtlasFormat::R16: return 65535.0f;
  case AtlasFormat::R32F: return 1.0f;
  }
  return 1.0f;
}

std::int64_t ceilDiv(std::int64_t a, std::int64_t b) { return (a + b - 1) / b; }

/// One atlas of a format group: its slot grid and the slots it holds.
struct AtlasPlan {
  AtlasFormat format = AtlasFormat::R8;
  glm::ivec3 slots{1};
  std::int64_t count = 0;
};

/// Slots along x, y, z for `count` slots with at most `maxSlots` per axis: z layers first, then
/// the fewest rows, then the fewest columns, so at most one partial row and column are wasted.
glm::ivec3 slotGrid(std::int64_t count, const glm::ivec3& maxSlots) {
  const std::int64_t nz = ceilDiv(count, std::int64_t{maxSlots.x} * maxSlots.y);
  const std::int64_t ny = ceilDiv(count, std::int64_t{maxSlots.x} * nz);
  const std::int64_t nx = ceilDiv(count, ny * nz);
  return {static_cast<int>(nx), static_cast<int>(ny), static_cast<int>(nz)};
}

template <typename T> T load(const std::byte* p, std::size_t index) {
  T v; // memcpy: the brick's byte buffer promises no alignment for wider types
  std::memcpy(&v, p + index * sizeof(T), sizeof(T));
  return v;
}

/// Fills one slot (extent E, x fastest) of staging with the voxels of brick `b` and its apron,
/// read from the brick and its 26 neighbours; voxel indices clamp to the grid as the reference's
/// interpolation clamps, so the apron at a grid face repeats the face voxels.
template <typename Src, typename Dst>
void fillSlot(BrickCache& cache, std::size_t field, std::int64_t step, const Index3& b, const BrickGrid& grid,
              const glm::ivec3& extent, std::optional<double> missing, ScalarType type, std::vector<std::byte>& staging) {
  const std::int64_t size = grid.brickSize;
  std::array<std::shared_ptr<const BrickData>, 27> neighbours;
  auto brickData = [&](int rx, int ry, int rz) -> const std::byte* {
    auto& slot = neighbours[static_cast<std::size_t>(rx + 3 * ry + 9 * rz)];
    if (!slot) {
      const Index3 nb{b[0] + rx - 1, b[1] + ry - 1, b[2] + rz - 1};
      slot = cache.get(BrickKey{field, step, nb});
      if (!slot || slot->edge() != size || slot->type() != type)
        throw DataError("brick (" + std::to_string(nb[0]) + ", " + std::to_string(nb[1]) + ", " + std::to_string(nb[2]) +
                        ") of field " + std::to_string(field) + " has the wrong size or type");
    }
    return slot->data();
  };
  // Per axis and slot texel: which neighbour (0, 1, 2 for b - 1, b, b + 1) and which voxel in it.
  std::array<std::vector<int>, 3> rel, offset;
  for (int a = 0; a < 3; ++a) {
    rel[a].resize(static_cast<std::size_t>(extent[a]));
    offset[a].resize(static_cast<std::size_t>(extent[a]));
    const std::int64_t first = b[a] * size - kBrickApron;
    for (int l = 0; l < extent[a]; ++l) {
      const std::int64_t g = std::clamp<std::int64_t>(first + l, 0, grid.dims[a] - 1);
      rel[a][static_cast<std::size_t>(l)] = static_cast<int>(g / size - b[a] + 1);
      offset[a][static_cast<std::size_t>(l)] = static_cast<int>(g % size);
    }
  }
  staging.resize(static_cast<std::size_t>(extent.x) * extent.y * extent.z * sizeof(Dst));
  auto* out = reinterpret_cast<Dst*>(staging.data()); // std::vector<std::byte> storage is suitably aligned
  const float nan = std::numeric_limits<float>::quiet_NaN();
  std::size_t o = 0;
  for (int lz = 0; lz < extent.z; ++lz)
    for (int ly = 0; ly < extent.y; ++ly) {
      const int rz = rel[2][static_cast<std::size_t>(lz)], ry = rel[1][static_cast<std::size_t>(ly)];
      const std::size_t rowBase =
          static_cast<std::size_t>((offset[2][static_cast<std::size_t>(lz)] * size + offset[1][static_cast<std::size_t>(ly)]) * size);
      std::array<const std::byte*, 3> rows{};
      for (int lx = 0; lx < extent.x; ++lx) {
        const int rx = rel[0][static_cast<std::size_t>(lx)];
        if (!rows[static_cast<std::size_t>(rx)]) rows[static_cast<std::size_t>(rx)] = brickData(rx, ry, rz);
        const Src v = load<Src>(rows[static_cast<std::size_t>(rx)], rowBase + static_cast<std::size_t>(offset[0][static_cast<std::size_t>(lx)]));
        if constexpr (std::is_same_v<Dst, float>)
          out[o++] = missing && static_cast<double>(v) == *missing ? nan : static_cast<float>(v);
        else
          out[o++] = static_cast<Dst>(v);
      }
    }
}

} // namespace

BrickResidency::BrickResidency(GpuMemoryAccount& account, std::int64_t maxAtlasBytes)
    : account_(account), maxAtlasBytes_(maxAtlasBytes > 0 ? maxAtlasBytes : kMaxAtlasBytes) {}

std::int64_t BrickResidency::bytes() const {
  std::int64_t total = tableBuffer_.bytes();
  for (const Texture& t : atlases_) total += t.bytes();
  return total;
}

void BrickResidency::release() {
  atlases_.clear();
  tableBuffer_ = Buffer();
  slotRuns_.clear();
  table_.clear();
  key_ = Key{};
  resident_ = false;
  residentBricks_ = 0;
}

void BrickResidency::update(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                            const BrickOccupancy& occupancy) {
  APBR_CHECK(layers.size() <= 32, "at most 32 field layers");
  const BrickGrid& grid = occupancy.grid();
  const std::int64_t brickCount = grid.count();
  Key key;
  key.source = &bricks.source();
  key.description = nlohmann::json(bricks.source().info()).dump();
  key.step = step;
  for (const FieldLayer& layer : layers) key.fields.push_back(layer.field);
  std::sort(key.fields.begin(), key.fields.end());
  key.fields.erase(std::unique(key.fields.begin(), key.fields.end()), key.fields.end());
  // A field's brick is needed where any layer drawing that field is occupied.
  key.resident.assign(key.fields.size(), std::vector<bool>(static_cast<std::size_t>(brickCount), false));
  for (std::size_t i = 0; i < layers.size(); ++i) {
    const auto f = static_cast<std::size_t>(std::lower_bound(key.fields.begin(), key.fields.end(), layers[i].field) - key.fields.begin());
    for (std::int64_t b = 0; b < brickCount; ++b)
      if (occupancy.occupied(i, grid.fromLinear(b))) key.resident[f][static_cast<std::size_t>(b)] = true;
  }
  for (std::size_t f = 0; f < key.fields.size(); ++f)
    for (std::int64_t b = 0; b < brickCount; ++b) {
      const BrickRange r = bricks.source().brickRange(key.fields[f], step, grid.fromLinear(b));
      key.ranges.push_back(std::bit_cast<std::uint32_t>(r.min));
      key.ranges.push_back(std::bit_cast<std::uint32_t>(r.max));
    }
  if (!resident_ || !(key == key_)) {
    release(); // before charging the new set: the budget must hold the new one, not both
    upload(bricks, key);
    key_ = std::move(key);
    resident_ = true;
  }
  try {
    buildTable(layers, occupancy);
  } catch (...) {
    release(); // hold nothing after a refusal, as prepare() promises
    throw;
  }
}

void BrickResidency::upload(BrickCache& bricks, const Key& key) {
  if (maxTextureSize_ == 0) glGetIntegerv(GL_MAX_3D_TEXTURE_SIZE, &maxTextureSize_);
  const DatasetInfo& info = bricks.source().info();
  const BrickGrid grid = info.brickGrid();
  const std::int64_t brickCount = grid.count();
  const Index3 counts = grid.counts();
  // A slot holds one brick and its apron; on a grid smaller than a brick, only the grid.
  glm::ivec3 extent;
  for (int a = 0; a < 3; ++a)
    extent[a] = static_cast<int>(std::min(grid.brickSize, grid.dims[a]) + 2 * kBrickApron);
  glm::ivec3 maxSlots;
  for (int a = 0; a < 3; ++a) {
    maxSlots[a] = maxTextureSize_ / extent[a];
    if (maxSlots[a] < 1)
      throw GpuBudgetExceeded("a brick of " + std::to_string(grid.brickSize) + " voxels with its apron exceeds the GPU's " +
                              std::to_string(maxTextureSize_) + "^3 3D-texture limit");
  }
  const std::int64_t slotTexels = std::int64_t{extent.x} * extent.y * extent.z;

  // Plan the atlases of each format group and the slot of every resident (field, brick).
  std::vector<AtlasPlan> plans;
  std::vector<std::vector<std::int64_t>> slots(key.fields.size(), std::vector<std::int64_t>(static_cast<std::size_t>(brickCount), -1));
  std::vector<std::vector<std::uint32_t>> atlasOf(key.fields.size(), std::vector<std::uint32_t>(static_cast<std::size_t>(brickCount), 0));
  std::int64_t resident = 0;
  for (int g = 0; g < kFormatCount; ++g) {
    const auto format = static_cast<AtlasFormat>(g);
    std::int64_t count = 0;
    for (std::size_t f = 0; f < key.fields.size(); ++f)
      if (atlasFormatOf(info.fields[key.fields[f]]) == format)
        count += std::count(key.resident[f].begin(), key.resident[f].end(), true);
    if (count == 0) continue;
    const std::int64_t slotBytes = slotTexels * bytesPerTexel(internalFormatOf(format));
    const std::int64_t capacity = std::max<std::int64_t>(
        1, std::min(std::int64_t{maxSlots.x} * maxSlots.y * maxSlots.z, maxAtlasBytes_ / slotBytes));
    const std::size_t firstAtlas = plans.size();
    for (std::int64_t left = count; left > 0; left -= capacity) {
      AtlasPlan plan;
      plan.format = format;
      plan.count = std::min(left, capacity);
      plan.slots = slotGrid(plan.count, maxSlots);
      plans.push_back(plan);
    }
    if (plans.size() > static_cast<std::size_t>(kMaxAtlases))
      throw GpuBudgetExceeded("the occupied bricks need more than " + std::to_string(kMaxAtlases) + " atlas textures");
    std::int64_t next = 0;
    for (std::size_t f = 0; f < key.fields.size(); ++f) {
      if (atlasFormatOf(info.fields[key.fields[f]]) != format) continue;
      for (std::int64_t b = 0; b < brickCount; ++b)
        if (key.resident[f][static_cast<std::size_t>(b)]) {
          atlasOf[f][static_cast<std::size_t>(b)] = static_cast<std::uint32_t>(firstAtlas + static_cast<std::size_t>(next / capacity));
          slots[f][static_cast<std::size_t>(b)] = next % capacity;
          ++next;
        }
    }
    resident += count;
  }
  // Where each slot lies in its atlas, as the table entry the shader adds to a voxel index.
  std::vector<std::vector<glm::ivec4>> runs(key.fields.size(),
                                            std::vector<glm::ivec4>(static_cast<std::size_t>(brickCount), glm::ivec4(-1, 0, 0, 0)));
  auto slotOrigin = [&](std::uint32_t atlas, std::int64_t slot) {
    const glm::ivec3& s = plans[atlas].slots;
    return glm::ivec3(static_cast<int>(slot % s.x), static_cast<int>((slot / s.x) % s.y), static_cast<int>(slot / (std::int64_t{s.x} * s.y))) * extent;
  };
  for (std::size_t f = 0; f < key.fields.size(); ++f)
    for (std::int64_t b = 0; b < brickCount; ++b) {
      const std::int64_t slot = slots[f][static_cast<std::size_t>(b)];
      if (slot < 0) continue;
      const std::uint32_t atlas = atlasOf[f][static_cast<std::size_t>(b)];
      const Index3 brick = grid.fromLinear(b);
      const glm::ivec3 brickOrigin(static_cast<int>(brick[0] * grid.brickSize), static_cast<int>(brick[1] * grid.brickSize),
                                   static_cast<int>(brick[2] * grid.brickSize));
      runs[f][static_cast<std::size_t>(b)] = glm::ivec4(static_cast<int>(atlas), slotOrigin(atlas, slot) + kBrickApron - brickOrigin);
    }

  // Refuse before allocating anything when the whole set, table included, cannot fit.
  std::int64_t needed = static_cast<std::int64_t>(sizeof(BrickTableHeader)) +
                        16 * brickCount * (1 + static_cast<std::int64_t>(key.fields.size()));
  for (const AtlasPlan& p : plans)
    needed += std::int64_t{p.slots.x} * p.slots.y * p.slots.z * slotTexels * bytesPerTexel(internalFormatOf(p.format));
  if (needed > account_.available())
    throw GpuBudgetExceeded("I-PBR bricks need " + std::to_string(needed) + " bytes; account '" + account_.name() +
                            "' has " + std::to_string(account_.available()) + " left");

  std::vector<Texture> atlases; // local until complete: a throw below frees every one of them
  for (const AtlasPlan& p : plans) {
    atlases.push_back(Texture::create3D(account_, GpuMemoryUse::Bricks, internalFormatOf(p.format), p.slots.x * extent.x,
                                        p.slots.y * extent.y, p.slots.z * extent.z));
    // texelFetch only, but a complete texture needs a non-mipmap filter.
    glTextureParameteri(atlases.back().get(), GL_TEXTURE_MIN_FILTER, GL_NEAREST);
    glTextureParameteri(atlases.back().get(), GL_TEXTURE_MAG_FILTER, GL_NEAREST);
  }

  GLint alignment = 4;
  glGetIntegerv(GL_UNPACK_ALIGNMENT, &alignment);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1); // R8 / R16 rows of any length
  glBindBuffer(GL_PIXEL_UNPACK_BUFFER, 0);
  std::vector<std::byte> staging; // one slot: the upload's whole host-side footprint
  try {
    for (std::size_t f = 0; f < key.fields.size(); ++f) {
      const FieldInfo& field = info.fields[key.fields[f]];
      const AtlasFormat format = atlasFormatOf(field);
      for (std::int64_t b = 0; b < brickCount; ++b) {
        const std::int64_t slot = slots[f][static_cast<std::size_t>(b)];
        if (slot < 0) continue;
        const Index3 brick = grid.fromLinear(b);
        const auto fill = [&]<typename Src, typename Dst>() {
          fillSlot<Src, Dst>(bricks, key.fields[f], key.step, brick, grid, extent, field.missingValue, field.type, staging);
        };
        if (format == AtlasFormat::R8) fill.template operator()<std::uint8_t, std::uint8_t>();
        else if (format == AtlasFormat::R16) fill.template operator()<std::uint16_t, std::uint16_t>();
        else if (field.type == ScalarType::UInt8) fill.template operator()<std::uint8_t, float>();
        else if (field.type == ScalarType::UInt16) fill.template operator()<std::uint16_t, float>();
        else if (field.type == ScalarType::Int16) fill.template operator()<std::int16_t, float>();
        else fill.template operator()<float, float>();
        const std::uint32_t atlas = atlasOf[f][static_cast<std::size_t>(b)];
        const glm::ivec3 at = slotOrigin(atlas, slot);
        glTextureSubImage3D(atlases[atlas].get(), 0, at.x, at.y, at.z, extent.x, extent.y,
                            extent.z, GL_RED, pixelTypeOf(format), staging.data());
      }
    }
    checkError("brick upload");
  } catch (...) {
    glPixelStorei(GL_UNPACK_ALIGNMENT, alignment);
    throw;
  }
  glPixelStorei(GL_UNPACK_ALIGNMENT, alignment);

  header_ = BrickTableHeader{};
  header_.brickGrid = glm::ivec4(counts[0], counts[1], counts[2], grid.brickSize);
  header_.slotExtent = glm::ivec4(extent, static_cast<int>(plans.size()));
  for (std::size_t a = 0; a < plans.size(); ++a) {
    header_.atlasScale[a] = glm::vec4(valueScaleOf(plans[a].format), 0.0f, 0.0f, 0.0f);
  }
  atlases_ = std::move(atlases);
  slotRuns_ = std::move(runs);
  residentBricks_ = resident;
  ++uploads_;
}

void BrickResidency::buildTable(const std::vector<FieldLayer>& layers, const BrickOccupancy& occupancy) {
  const BrickGrid& grid = occupancy.grid();
  const auto brickCount = static_cast<std::size_t>(grid.count());
  BrickTableHeader header = header_;
  if (atlases_.empty()) { // nothing resident: the shader still needs the brick grid to skip
    const Index3 counts = grid.counts();
    header.brickGrid = glm::ivec4(counts[0], counts[1], counts[2], grid.brickSize);
  }
  for (std::size_t i = 0; i < layers.size(); ++i) {
    const auto f = static_cast<std::size_t>(std::lower_bound(key_.fields.begin(), key_.fields.end(), layers[i].field) - key_.fields.begin());
    header.layerSlotBase[i] = static_cast<std::uint32_t>(brickCount * (1 + f));
    header.layerValueRange[i] = glm::vec4(float(layers[i].tf.valueLow()), float(layers[i].tf.valueHigh()), 0.0f, 0.0f);
  }
  constexpr std::size_t headerEntries = sizeof(BrickTableHeader) / sizeof(glm::ivec4);
  std::vector<glm::ivec4> table(headerEntries + brickCount * (1 + slotRuns_.size()), glm::ivec4(0));
  std::memcpy(table.data(), &header, sizeof header);
  for (std::size_t b = 0; b < brickCount; ++b) {
    std::uint32_t mask = 0;
    for (std::size_t i = 0; i < layers.size(); ++i)
      if (occupancy.occupied(i, grid.fromLinear(static_cast<std::int64_t>(b)))) mask |= 1u << i;
    table[headerEntries + b].x = std::bit_cast<int>(mask);
  }
  for (std::size_t f = 0; f < slotRuns_.size(); ++f)
    std::copy(slotRuns_[f].begin(), slotRuns_[f].end(), table.begin() + static_cast<std::ptrdiff_t>(headerEntries + brickCount * (1 + f)));
  if (tableBuffer_ && table == table_) return;
  tableBuffer_ = Buffer(); // release the old table before charging the new one
  table_.clear();
  tableBuffer_ = Buffer(account_, GpuMemoryUse::Bricks, static_cast<std::int64_t>(table.size() * sizeof(glm::ivec4)), table.data(), 0);
  table_ = std::move(table);
}

void BrickResidency::bind(unsigned tableBinding) const {
  for (int a = 0; a < kMaxAtlases; ++a)
    glBindTextureUnit(static_cast<GLuint>(a), a < static_cast<int>(atlases_.size()) ? atlases_[static_cast<std::size_t>(a)].get() : 0);
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, tableBinding, tableBuffer_.get());
}

} // namespace apbr::renderer::gl
