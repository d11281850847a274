#pragma once
// The occupied bricks of one step that I-PBR samples (all, or those in the view frustum), resident
// on the GPU (DESIGN.md 2, APBR): each brick of each drawn field is a slot of a 3D atlas texture
// with a ghost-voxel apron, kept in an LRU across frames, and one table maps (layer, brick) to its
// slot and holds which layers are occupied (and resident) in each brick.
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "gl/gl_objects.hpp"
#include "gl/shader_shared.hpp"

#include <glm/glm.hpp>

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <unordered_map>
#include <vector>

namespace apbr::renderer::gl {

/// Voxels of apron on every side of a slot; the rule and its reason are in adaptive.hpp
/// (kResidentBrickApron), the one place the estimate of S_D and this residency share.
inline constexpr int kBrickApron = static_cast<int>(kResidentBrickApron);
/// An atlas is kept below this size: one huge allocation is more likely to fail than several.
inline constexpr std::int64_t kMaxAtlasBytes = std::int64_t{1} << 30;
// kMaxAtlases, kEmptySlot and BrickTableHeader, which the shader shares, are in shader_shared.hpp.

/// How a field's voxels are stored in an atlas: the GL-free rule of adaptive.hpp (residentFormatOf).
using AtlasFormat = ResidentFormat;
inline AtlasFormat atlasFormatOf(const FieldInfo& field) { return residentFormatOf(field); }

/// The occupied bricks I-PBR samples, resident in atlas slots with an LRU under the account.
///
/// update() names the bricks wanted (all occupied ones, or the visible occupied ones of a
/// frustum). A wanted (field, brick) already resident is kept; a missing one gets a slot: a free
/// one of its format group, else the slot of the least recently wanted brick no longer wanted
/// (bricks leaving the view stay resident while their group has room). When a group has fewer
/// slots than its wanted bricks, it drops its unwanted bricks and grows by atlases of exactly the
/// deficit (or, past kMaxAtlases, is reallocated for exactly the wanted count), so a group that
/// grew holds exactly its wanted slots and a fresh residency of n slots charges exactly
/// n * residentBrickBytes plus the table (the estimate's S_D). Uploads may be spread over several calls (maxUploads per call): the
/// residency is complete(), and renderable, once every wanted brick is uploaded.
class BrickResidency {
public:
  /// `maxAtlasBytes` caps one atlas texture (0: kMaxAtlasBytes); tests pass less to get several.
  explicit BrickResidency(GpuMemoryAccount& account, std::int64_t maxAtlasBytes = 0);

  /// No limit on uploads per update().
  static constexpr std::int64_t kUnlimited = -1;

  /// Makes the wanted bricks of (step, layers) resident: `visible` lists linear brick indices
  /// (FrustumQuery::visibleBricks: occupied and in the frustum), nullptr means every occupied
  /// brick. A field's brick is wanted where a layer drawing the field is occupied there. Uploads
  /// at most `maxUploads` slots in this call (kUnlimited: all) and returns how many wanted slots
  /// are still missing; at 0 the table is built and the residency is complete. Another source,
  /// description or step drops everything resident first; a field whose brick ranges changed
  /// drops that field's bricks. Throws GpuBudgetExceeded (holding nothing) when the account
  /// cannot take the atlases and table, DataError for a brick of the wrong size or type.
  std::int64_t update(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                      const BrickOccupancy& occupancy, const std::vector<std::int64_t>* visible = nullptr,
                      std::int64_t maxUploads = kUnlimited);
  /// Every wanted brick of the last update() is uploaded and the table matches it.
  bool complete() const { return complete_; }
  /// Binds the atlases to texture units kFirstAtlasUnit .. + kMaxAtlases - 1 and the table at
  /// `tableBinding`.
  /// Requires complete().
  void bind(unsigned tableBinding) const;
  int atlasCount() const { return static_cast<int>(atlases_.size()); }
  /// For tests: an atlas texture, and the table as uploaded (header, then the entries).
  GLuint atlasTexture(int index) const { return atlases_.at(static_cast<std::size_t>(index)).texture.get(); }
  const std::vector<glm::ivec4>& table() const { return table_; }
  void release();

  /// Bytes charged (atlases and table), all as GpuMemoryUse::Bricks.
  std::int64_t bytes() const;
  /// (field, brick) slots holding uploaded voxels (wanted now or kept from earlier views).
  std::int64_t residentBricks() const { return residentBricks_; }
  /// update() calls that uploaded at least one slot (a kept residency does not count).
  std::int64_t uploads() const { return uploads_; }
  /// (field, brick) slots uploaded so far, all calls: what the LRU saves shows here.
  std::int64_t uploadedBricks() const { return uploadedBricks_; }

private:
  /// What resident voxels were made from. A source is known by its address and its description,
  /// and a field's content at the step by its bricks' value ranges (per field, below): a source
  /// destroyed and another made at the same address (tests do it) is not taken for it.
  struct Identity {
    const BrickSource* source = nullptr;
    std::string description; // the DatasetInfo as JSON
    std::int64_t step = -1;
    bool operator==(const Identity&) const = default;
  };
  struct Atlas {
    Texture texture;
    AtlasFormat format = AtlasFormat::R8;
    glm::ivec3 slots{1}; // slot grid; every slot of it is usable
  };
  struct SlotRef {
    std::uint32_t atlas = 0;
    std::int64_t slot = 0;
  };
  struct Entry {
    std::size_t field = 0;
    std::int64_t brick = 0;
    SlotRef at;
    std::int64_t lastWanted = 0; // update() generation
    bool uploaded = false;
  };
  std::int64_t entryKey(std::size_t field, std::int64_t brick) const {
    return static_cast<std::int64_t>(field) * brickCount_ + brick;
  }
  /// Entry keys of the wanted (field, brick) slots, per format group.
  using WantedSlots = std::array<std::vector<std::int64_t>, kResidentFormatCount>;
  struct NewAtlas {
    AtlasFormat format = AtlasFormat::R8;
    glm::ivec3 slots{1};
  };
  std::int64_t slotTexels() const { return std::int64_t{extent_.x} * extent_.y * extent_.z; }
  /// One try of update(); the functions after it are its steps, in order.
  std::int64_t updateOnce(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                          const BrickOccupancy& occupancy, const std::vector<std::int64_t>* visible, std::int64_t maxUploads);
  /// Another source, description or step: drops everything and takes the new one's slot extent.
  void adoptSource(BrickCache& bricks, std::int64_t step, const BrickGrid& grid);
  /// A field whose content changed (its brick ranges) keeps nothing.
  void dropChangedFields(BrickCache& bricks, std::int64_t step, const BrickGrid& grid,
                         const std::vector<std::size_t>& fields);
  WantedSlots wantedSlots(const DatasetInfo& info, const std::vector<FieldLayer>& layers,
                          const BrickOccupancy& occupancy, const std::vector<std::int64_t>* visible) const;
  /// Per group: the atlases to add where the wanted set outgrows it, else room made by evicting the
  /// least recently wanted bricks that are not wanted now.
  std::vector<NewAtlas> planGroups(const WantedSlots& wanted, std::int64_t brickSize);
  void growGroup(AtlasFormat format, std::int64_t wantedCount, std::int64_t capacity, const glm::ivec3& maxSlots,
                 std::vector<NewAtlas>& newAtlases);
  void makeRoom(AtlasFormat format, const std::vector<std::int64_t>& want);
  /// Drops the table and allocates the new atlases, refusing first where they and the new table
  /// do not fit.
  void allocateAtlases(const std::vector<NewAtlas>& newAtlases);
  /// Slots for the missing wanted bricks; pending_ lists those not yet uploaded.
  void assignSlots(const WantedSlots& wanted);
  /// Uploads at most maxUploads pending slots (kUnlimited: all); returns how many.
  std::int64_t uploadPending(BrickCache& bricks, std::int64_t maxUploads);
  void dropEntry(std::int64_t key);
  void removeGroup(AtlasFormat format);
  void uploadSlot(BrickCache& bricks, Entry& entry);
  glm::ivec3 slotOrigin(const SlotRef& at) const;
  void buildTable(const std::vector<FieldLayer>& layers, const BrickOccupancy& occupancy);

  GpuMemoryAccount& account_;
  std::int64_t maxAtlasBytes_;
  int maxTextureSize_ = 0;
  Identity identity_;
  std::int64_t brickCount_ = 0;
  glm::ivec3 extent_{0};
  std::vector<std::size_t> fields_;                               // of the last update(), sorted
  std::unordered_map<std::size_t, std::vector<std::uint32_t>> ranges_; // per field with entries
  std::vector<Atlas> atlases_;
  std::unordered_map<std::int64_t, Entry> entries_;               // by entryKey
  std::array<std::vector<SlotRef>, kResidentFormatCount> free_;   // per format group
  std::vector<std::int64_t> pending_;                             // entry keys to upload, in order
  std::int64_t generation_ = 0;
  bool complete_ = false;
  std::vector<glm::ivec4> table_; // header + entries, as uploaded
  Buffer tableBuffer_;
  std::vector<std::byte> staging_; // one slot: the upload's whole host-side footprint
  std::int64_t residentBricks_ = 0;
  std::int64_t uploads_ = 0;
  std::int64_t uploadedBricks_ = 0;
};

} // namespace apbr::renderer::gl
