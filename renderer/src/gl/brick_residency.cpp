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

/// Slot grids of the atlases for `count` slots of one format, at most `capacity` per atlas and
/// `maxSlots` per axis, holding exactly `count` slots together: whole z layers, then whole rows,
/// then one row, so no slot is allocated that is not wanted (the charge is the estimate's S_D).
std::vector<glm::ivec3> planAtlases(std::int64_t count, std::int64_t capacity, const glm::ivec3& maxSlots) {
  std::vector<glm::ivec3> grids;
  const std::int64_t layer = std::int64_t{maxSlots.x} * maxSlots.y;
  for (std::int64_t left = count; left > 0;) {
    const std::int64_t n = std::min(left, capacity);
    glm::ivec3 g;
    if (n >= layer) g = {maxSlots.x, maxSlots.y, static_cast<int>(std::min<std::int64_t>(n / layer, maxSlots.z))};
    else if (n >= maxSlots.x) g = {maxSlots.x, static_cast<int>(n / maxSlots.x), 1};
    else g = {static_cast<int>(n), 1, 1};
    grids.push_back(g);
    left -= std::int64_t{g.x} * g.y * g.z;
  }
  return grids;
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
  for (const Atlas& a : atlases_) total += a.texture.bytes();
  return total;
}

void BrickResidency::release() {
  atlases_.clear();
  tableBuffer_ = Buffer();
  table_.clear();
  entries_.clear();
  for (auto& f : free_) f.clear();
  pending_.clear();
  ranges_.clear();
  fields_.clear();
  identity_ = Identity{};
  brickCount_ = 0;
  complete_ = false;
  residentBricks_ = 0;
}

void BrickResidency::dropEntry(std::int64_t key) {
  const auto it = entries_.find(key);
  if (it == entries_.end()) return;
  if (it->second.uploaded) --residentBricks_;
  free_[static_cast<std::size_t>(atlases_[it->second.at.atlas].format)].push_back(it->second.at);
  entries_.erase(it);
}

void BrickResidency::removeGroup(AtlasFormat format) {
  for (auto it = entries_.begin(); it != entries_.end();) {
    if (atlases_[it->second.at.atlas].format == format) {
      if (it->second.uploaded) --residentBricks_;
      it = entries_.erase(it);
    } else {
      ++it;
    }
  }
  free_[static_cast<std::size_t>(format)].clear();
  // Renumber the atlases that stay, in entries and free lists alike.
  std::vector<std::uint32_t> renumber(atlases_.size(), 0);
  std::vector<Atlas> kept;
  for (std::size_t a = 0; a < atlases_.size(); ++a) {
    if (atlases_[a].format == format) continue;
    renumber[a] = static_cast<std::uint32_t>(kept.size());
    kept.push_back(std::move(atlases_[a]));
  }
  atlases_ = std::move(kept); // the group's textures are freed here
  for (auto& [key, entry] : entries_) entry.at.atlas = renumber[entry.at.atlas];
  for (auto& group : free_)
    for (SlotRef& s : group) s.atlas = renumber[s.atlas];
}

glm::ivec3 BrickResidency::slotOrigin(const SlotRef& at) const {
  const glm::ivec3& s = atlases_[at.atlas].slots;
  return glm::ivec3(static_cast<int>(at.slot % s.x), static_cast<int>((at.slot / s.x) % s.y),
                    static_cast<int>(at.slot / (std::int64_t{s.x} * s.y))) *
         extent_;
}

std::int64_t BrickResidency::update(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                                    const BrickOccupancy& occupancy, const std::vector<std::int64_t>* visible,
                                    std::int64_t maxUploads) {
  const bool held = bytes() > 0;
  try {
    return updateOnce(bricks, step, layers, occupancy, visible, maxUploads);
  } catch (const GpuBudgetExceeded&) {
    // Kept bricks of groups that did not need to grow (a field no longer drawn, say) may be what
    // left no room; a fresh residency has none of them. updateOnce released everything.
    if (!held) throw;
    return updateOnce(bricks, step, layers, occupancy, visible, maxUploads);
  }
}

std::int64_t BrickResidency::updateOnce(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                                        const BrickOccupancy& occupancy, const std::vector<std::int64_t>* visible,
                                        std::int64_t maxUploads) {
  APBR_CHECK(layers.size() <= static_cast<std::size_t>(kMaxLayers), "at most kMaxLayers field layers");
  APBR_CHECK(maxUploads != 0, "an update uploads at least one slot when any is missing");
  const DatasetInfo& info = bricks.source().info();
  const BrickGrid& grid = occupancy.grid();
  APBR_CHECK(grid.dims == info.grid.dims && grid.brickSize == info.brickSize, "occupancy of another dataset");
  adoptSource(bricks, step, grid);
  if (maxTextureSize_ == 0) glGetIntegerv(GL_MAX_3D_TEXTURE_SIZE, &maxTextureSize_);
  try {
    std::vector<std::size_t> fields;
    for (const FieldLayer& layer : layers) fields.push_back(layer.field);
    std::sort(fields.begin(), fields.end());
    fields.erase(std::unique(fields.begin(), fields.end()), fields.end());
    dropChangedFields(bricks, step, grid, fields);
    fields_ = std::move(fields);
    ++generation_;
    const WantedSlots wanted = wantedSlots(info, layers, occupancy, visible);
    const std::vector<NewAtlas> newAtlases = planGroups(wanted, grid.brickSize);
    allocateAtlases(newAtlases);
    assignSlots(wanted);
    if (uploadPending(bricks, maxUploads) > 0) ++uploads_;
    if (pending_.empty()) {
      buildTable(layers, occupancy);
      complete_ = true;
    }
  } catch (...) {
    release(); // hold nothing after a refusal or a bad brick, as the header promises
    throw;
  }
  return static_cast<std::int64_t>(pending_.size());
}

void BrickResidency::adoptSource(BrickCache& bricks, std::int64_t step, const BrickGrid& grid) {
  Identity identity{&bricks.source(), nlohmann::json(bricks.source().info()).dump(), step};
  if (identity == identity_ && brickCount_ == grid.count()) return;
  release();
  identity_ = std::move(identity);
  brickCount_ = grid.count();
  const Index3 e = residentSlotExtent(grid);
  extent_ = glm::ivec3(static_cast<int>(e[0]), static_cast<int>(e[1]), static_cast<int>(e[2]));
}

void BrickResidency::dropChangedFields(BrickCache& bricks, std::int64_t step, const BrickGrid& grid,
                                       const std::vector<std::size_t>& fields) {
  for (std::size_t field : fields) {
    std::vector<std::uint32_t> ranges;
    ranges.reserve(static_cast<std::size_t>(2 * brickCount_));
    for (std::int64_t b = 0; b < brickCount_; ++b) {
      const BrickRange r = bricks.source().brickRange(field, step, grid.fromLinear(b));
      ranges.push_back(std::bit_cast<std::uint32_t>(r.min));
      ranges.push_back(std::bit_cast<std::uint32_t>(r.max));
    }
    auto& known = ranges_[field];
    if (known != ranges) {
      for (std::int64_t b = 0; b < brickCount_; ++b) dropEntry(entryKey(field, b));
      known = std::move(ranges);
    }
  }
}

BrickResidency::WantedSlots BrickResidency::wantedSlots(const DatasetInfo& info, const std::vector<FieldLayer>& layers,
                                                        const BrickOccupancy& occupancy,
                                                        const std::vector<std::int64_t>* visible) const {
  const BrickGrid& grid = occupancy.grid();
  std::vector<std::int64_t> all;
  if (!visible) {
    for (std::int64_t b = 0; b < brickCount_; ++b)
      if (occupancy.occupied(grid.fromLinear(b))) all.push_back(b);
    visible = &all;
  }
  WantedSlots wanted;
  for (std::int64_t b : *visible) {
    APBR_CHECK(b >= 0 && b < brickCount_, "visible brick outside the grid");
    const Index3 brick = grid.fromLinear(b);
    for (std::size_t f : fields_) {
      bool needed = false;
      for (std::size_t i = 0; i < layers.size() && !needed; ++i)
        needed = layers[i].field == f && occupancy.occupied(i, brick);
      if (needed) wanted[static_cast<std::size_t>(atlasFormatOf(info.fields[f]))].push_back(entryKey(f, b));
    }
  }
  return wanted;
}

std::vector<BrickResidency::NewAtlas> BrickResidency::planGroups(const WantedSlots& wanted, std::int64_t brickSize) {
  glm::ivec3 maxSlots;
  for (int a = 0; a < 3; ++a) {
    maxSlots[a] = maxTextureSize_ / extent_[a];
    if (maxSlots[a] < 1)
      throw GpuBudgetExceeded("a brick of " + std::to_string(brickSize) + " voxels with its apron exceeds the GPU's " +
                              std::to_string(maxTextureSize_) + "^3 3D-texture limit");
  }
  std::vector<NewAtlas> newAtlases;
  for (int g = 0; g < kResidentFormatCount; ++g) {
    const auto format = static_cast<AtlasFormat>(g);
    const auto& want = wanted[static_cast<std::size_t>(g)];
    for (std::int64_t key : want) {
      const auto it = entries_.find(key);
      if (it != entries_.end()) it->second.lastWanted = generation_;
    }
    std::int64_t capacity = 0;
    for (const Atlas& a : atlases_)
      if (a.format == format) capacity += std::int64_t{a.slots.x} * a.slots.y * a.slots.z;
    const auto wantedCount = static_cast<std::int64_t>(want.size());
    if (wantedCount > capacity)
      growGroup(format, wantedCount, capacity, maxSlots, newAtlases);
    else
      makeRoom(format, want);
  }
  if (atlases_.size() + newAtlases.size() > static_cast<std::size_t>(kMaxAtlases))
    throw GpuBudgetExceeded("the visible bricks need more than " + std::to_string(kMaxAtlases) + " atlas textures");
  return newAtlases;
}

void BrickResidency::growGroup(AtlasFormat format, std::int64_t wantedCount, std::int64_t capacity,
                               const glm::ivec3& maxSlots, std::vector<NewAtlas>& newAtlases) {
  const std::int64_t slotBytes = slotTexels() * residentFormatBytes(format);
  const std::int64_t perAtlas = std::max<std::int64_t>(
      1, std::min(std::int64_t{maxSlots.x} * maxSlots.y * maxSlots.z, maxAtlasBytes_ / slotBytes));
  // Grow by atlases for the deficit while the shader's atlas count allows: the wanted bricks
  // already resident stay (a zoom out re-uploads none of the zoomed-in view), the unwanted ones
  // give their slots, and the group then holds exactly the wanted count.
  const std::vector<glm::ivec3> extra = planAtlases(wantedCount - capacity, perAtlas, maxSlots);
  if (atlases_.size() + newAtlases.size() + extra.size() <= static_cast<std::size_t>(kMaxAtlases)) {
    std::vector<std::int64_t> unwanted;
    for (const auto& [key, entry] : entries_)
      if (entry.lastWanted < generation_ && atlases_[entry.at.atlas].format == format) unwanted.push_back(key);
    for (std::int64_t key : unwanted) dropEntry(key);
    for (const glm::ivec3& slots : extra) newAtlases.push_back({format, slots});
  } else {
    removeGroup(format); // before charging the new atlases: the budget must hold the new set, not both
    for (const glm::ivec3& slots : planAtlases(wantedCount, perAtlas, maxSlots)) newAtlases.push_back({format, slots});
  }
}

void BrickResidency::makeRoom(AtlasFormat format, const std::vector<std::int64_t>& want) {
  std::int64_t missing = 0;
  for (std::int64_t key : want) missing += entries_.count(key) == 0 ? 1 : 0;
  auto& freeSlots = free_[static_cast<std::size_t>(format)];
  if (static_cast<std::int64_t>(freeSlots.size()) < missing) {
    std::vector<std::pair<std::int64_t, std::int64_t>> evictable; // (last wanted, key)
    for (const auto& [key, entry] : entries_)
      if (entry.lastWanted < generation_ && atlases_[entry.at.atlas].format == format)
        evictable.emplace_back(entry.lastWanted, key);
    std::sort(evictable.begin(), evictable.end());
    for (const auto& [when, key] : evictable) {
      if (static_cast<std::int64_t>(freeSlots.size()) >= missing) break;
      dropEntry(key);
    }
  }
  APBR_CHECK(static_cast<std::int64_t>(freeSlots.size()) >= missing, "a group with room for the wanted bricks");
}

void BrickResidency::allocateAtlases(const std::vector<NewAtlas>& newAtlases) {
  // Refuse before allocating anything when the new atlases and the table cannot fit; the old
  // table goes first, as it is rebuilt anyway.
  tableBuffer_ = Buffer();
  table_.clear();
  complete_ = false;
  std::int64_t needed = brickTableBytes(brickCount_, fields_.size());
  for (const NewAtlas& n : newAtlases)
    needed += std::int64_t{n.slots.x} * n.slots.y * n.slots.z * slotTexels() * residentFormatBytes(n.format);
  if (needed > account_.available())
    throw GpuBudgetExceeded("I-PBR bricks need " + std::to_string(needed) + " more bytes; account '" + account_.name() +
                            "' has " + std::to_string(account_.available()) + " left");
  for (const NewAtlas& n : newAtlases) {
    Atlas atlas;
    atlas.format = n.format;
    atlas.slots = n.slots;
    atlas.texture = Texture::create3D(account_, GpuMemoryUse::Bricks, internalFormatOf(n.format), n.slots.x * extent_.x,
                                      n.slots.y * extent_.y, n.slots.z * extent_.z);
    // texelFetch only, but a complete texture needs a non-mipmap filter.
    glTextureParameteri(atlas.texture.get(), GL_TEXTURE_MIN_FILTER, GL_NEAREST);
    glTextureParameteri(atlas.texture.get(), GL_TEXTURE_MAG_FILTER, GL_NEAREST);
    const auto index = static_cast<std::uint32_t>(atlases_.size());
    atlases_.push_back(std::move(atlas));
    // Slots handed out lowest first (pop_back), so a fresh group fills its atlases in order.
    auto& freeSlots = free_[static_cast<std::size_t>(n.format)];
    for (std::int64_t s = std::int64_t{n.slots.x} * n.slots.y * n.slots.z - 1; s >= 0; --s)
      freeSlots.push_back({index, s});
  }
}

void BrickResidency::assignSlots(const WantedSlots& wanted) {
  pending_.clear();
  for (int g = 0; g < kResidentFormatCount; ++g)
    for (std::int64_t key : wanted[static_cast<std::size_t>(g)]) {
      auto it = entries_.find(key);
      if (it == entries_.end()) {
        auto& freeSlots = free_[static_cast<std::size_t>(g)];
        Entry entry;
        entry.field = static_cast<std::size_t>(key / brickCount_);
        entry.brick = key % brickCount_;
        entry.at = freeSlots.back();
        freeSlots.pop_back();
        it = entries_.emplace(key, entry).first;
      }
      it->second.lastWanted = generation_;
      if (!it->second.uploaded) pending_.push_back(key);
    }
}

std::int64_t BrickResidency::uploadPending(BrickCache& bricks, std::int64_t maxUploads) {
  std::int64_t uploaded = 0;
  GLint alignment = 4;
  glGetIntegerv(GL_UNPACK_ALIGNMENT, &alignment);
  glPixelStorei(GL_UNPACK_ALIGNMENT, 1); // R8 / R16 rows of any length
  glBindBuffer(GL_PIXEL_UNPACK_BUFFER, 0);
  try {
    while (!pending_.empty() && (maxUploads < 0 || uploaded < maxUploads)) {
      Entry& entry = entries_.at(pending_.back());
      uploadSlot(bricks, entry);
      pending_.pop_back();
      ++uploaded;
    }
    checkError("brick upload");
  } catch (...) {
    glPixelStorei(GL_UNPACK_ALIGNMENT, alignment);
    throw;
  }
  glPixelStorei(GL_UNPACK_ALIGNMENT, alignment);
  return uploaded;
}

void BrickResidency::uploadSlot(BrickCache& bricks, Entry& entry) {
  const DatasetInfo& info = bricks.source().info();
  const BrickGrid grid = info.brickGrid();
  const FieldInfo& field = info.fields[entry.field];
  const AtlasFormat format = atlasFormatOf(field);
  const Index3 brick = grid.fromLinear(entry.brick);
  const auto fill = [&]<typename Src, typename Dst>() {
    fillSlot<Src, Dst>(bricks, entry.field, identity_.step, brick, grid, extent_, field.missingValue, field.type, staging_);
  };
  if (format == AtlasFormat::R8) fill.template operator()<std::uint8_t, std::uint8_t>();
  else if (format == AtlasFormat::R16) fill.template operator()<std::uint16_t, std::uint16_t>();
  else if (field.type == ScalarType::UInt8) fill.template operator()<std::uint8_t, float>();
  else if (field.type == ScalarType::UInt16) fill.template operator()<std::uint16_t, float>();
  else if (field.type == ScalarType::Int16) fill.template operator()<std::int16_t, float>();
  else fill.template operator()<float, float>();
  const glm::ivec3 at = slotOrigin(entry.at);
  glTextureSubImage3D(atlases_[entry.at.atlas].texture.get(), 0, at.x, at.y, at.z, extent_.x, extent_.y, extent_.z, GL_RED,
                      pixelTypeOf(format), staging_.data());
  entry.uploaded = true;
  ++residentBricks_;
  ++uploadedBricks_;
}

void BrickResidency::buildTable(const std::vector<FieldLayer>& layers, const BrickOccupancy& occupancy) {
  const BrickGrid& grid = occupancy.grid();
  const auto brickCount = static_cast<std::size_t>(grid.count());
  BrickTableHeader header{};
  const Index3 counts = grid.counts();
  header.brickGrid = glm::ivec4(counts[0], counts[1], counts[2], grid.brickSize);
  header.slotExtent = glm::ivec4(extent_, static_cast<int>(atlases_.size()));
  for (std::size_t a = 0; a < atlases_.size(); ++a)
    header.atlasScale[a] = glm::vec4(valueScaleOf(atlases_[a].format), 0.0f, 0.0f, 0.0f);
  auto fieldRun = [&](std::size_t field) {
    return static_cast<std::size_t>(std::lower_bound(fields_.begin(), fields_.end(), field) - fields_.begin());
  };
  for (std::size_t i = 0; i < layers.size(); ++i) {
    header.layerSlotBase[i] = static_cast<std::uint32_t>(brickCount * (1 + fieldRun(layers[i].field)));
    header.layerValueRange[i] = glm::vec4(float(layers[i].tf.valueLow()), float(layers[i].tf.valueHigh()), 0.0f, 0.0f);
  }
  constexpr std::size_t headerEntries = sizeof(BrickTableHeader) / sizeof(glm::ivec4);
  std::vector<glm::ivec4> table(headerEntries + brickCount * (1 + fields_.size()), glm::ivec4(0));
  std::memcpy(table.data(), &header, sizeof header);
  for (std::size_t f = 0; f < fields_.size(); ++f)
    for (std::size_t b = 0; b < brickCount; ++b) {
      glm::ivec4 slot(static_cast<int>(kEmptySlot), 0, 0, 0);
      const auto it = entries_.find(entryKey(fields_[f], static_cast<std::int64_t>(b)));
      if (it != entries_.end() && it->second.uploaded) {
        const Index3 brick = grid.fromLinear(static_cast<std::int64_t>(b));
        const glm::ivec3 brickOrigin(static_cast<int>(brick[0] * grid.brickSize), static_cast<int>(brick[1] * grid.brickSize),
                                     static_cast<int>(brick[2] * grid.brickSize));
        slot = glm::ivec4(static_cast<int>(it->second.at.atlas), slotOrigin(it->second.at) + kBrickApron - brickOrigin);
      }
      table[headerEntries + brickCount * (1 + f) + b] = slot;
    }
  // A layer's bit is set where it is occupied and its field's brick is resident. An occupied
  // brick that is not resident is outside the frustum (update() makes every visible occupied one
  // resident), and no sample of a pixel's ray lies there: the ray starts on the near plane at a
  // pixel centre (half a pixel inside the side planes), its samples are segment midpoints between
  // the near and far planes (half a step inside them), so every sample is inside the frustum, by
  // far more than float rounding, and its brick (the one owning its point, brickIndexBox) meets
  // the frustum. Clearing the bit lets the march skip the brick as empty, which is exact there.
  for (std::size_t b = 0; b < brickCount; ++b) {
    std::uint32_t mask = 0;
    for (std::size_t i = 0; i < layers.size(); ++i) {
      const std::size_t f = fieldRun(layers[i].field);
      if (occupancy.occupied(i, grid.fromLinear(static_cast<std::int64_t>(b))) &&
          table[headerEntries + brickCount * (1 + f) + b].x != static_cast<int>(kEmptySlot))
        mask |= 1u << i;
    }
    table[headerEntries + b].x = std::bit_cast<int>(mask);
  }
  tableBuffer_ = Buffer(); // release the old table before charging the new one
  table_.clear();
  tableBuffer_ = Buffer(account_, GpuMemoryUse::Bricks, static_cast<std::int64_t>(table.size() * sizeof(glm::ivec4)), table.data(), 0);
  table_ = std::move(table);
}

void BrickResidency::bind(unsigned tableBinding) const {
  APBR_CHECK(complete_, "binding an incomplete brick residency");
  for (int a = 0; a < kMaxAtlases; ++a)
    glBindTextureUnit(kFirstAtlasUnit + static_cast<GLuint>(a),
                      a < static_cast<int>(atlases_.size()) ? atlases_[static_cast<std::size_t>(a)].texture.get() : 0);
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, tableBinding, tableBuffer_.get());
}

} // namespace apbr::renderer::gl
