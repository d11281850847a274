#pragma once
// The occupied bricks of one step, resident on the GPU for I-PBR (DESIGN.md 2, APBR): each brick
// of each drawn field is a slot of a 3D atlas texture with a ghost-voxel apron, and one table
// maps (layer, brick) to its slot and holds which layers are occupied in each brick.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "gl/gl_objects.hpp"

#include <glm/glm.hpp>

#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace apbr::renderer::gl {

/// Voxels of apron on every side of a slot. Trilinear interpolation at p reads floor(p) and
/// floor(p) + 1; the central differences at p -+ 1 read floor(p) - 1 ... floor(p) + 2. A sample
/// belongs to the brick of its lower corner floor(p) (BrickOccupancy's rule), and a point just
/// inside the box's low face has floor(p) = -1 (the face is at -0.5), so two voxels below and
/// two above the brick cover every read.
inline constexpr int kBrickApron = 2;
/// Atlas textures a shader can see at once (texture units 0 .. kMaxAtlases - 1). With slots of
/// 68^3 voxels (64^3 bricks) and 2048^3 atlases that is 8 x 27,000 bricks, far beyond any budget.
inline constexpr int kMaxAtlases = 8;
/// An atlas is kept below this size: one huge allocation is more likely to fail than several.
inline constexpr std::int64_t kMaxAtlasBytes = std::int64_t{1} << 30;
/// Slot entry of a brick that is not resident for that layer's field.
inline constexpr std::uint32_t kEmptySlot = 0xFFFFFFFFu;

/// Header of the brick table SSBO (std430); the GLSL twin is BrickTableBlock in ipbr.comp. After
/// it come ivec4 entries: [0, brickCount) with x the bit mask of occupied layers per brick
/// (BrickGrid linear order), then one run of brickCount slot entries per resident field:
/// (atlas or kEmptySlot, then the texel offset that turns a grid voxel index into the slot's
/// texel, xyz). The offsets are precomputed here so the shader does no integer division.
struct BrickTableHeader {
  glm::ivec4 brickGrid;                       // bricks per axis xyz, brick size in voxels
  glm::ivec4 slotExtent;                      // texels per slot along xyz, atlas count
  glm::vec4 atlasScale[kMaxAtlases];          // x: value of a texel of 1.0 (255 R8, 65535 R16, 1 R32F)
  std::uint32_t layerSlotBase[32];            // per layer: index of its field's slot run in entries
  glm::vec4 layerValueRange[32];              // per layer: x, y = TF valueLow, valueHigh (where
                                              // -Inf / +Inf voxels clamp to, as the reference)
};
static_assert(sizeof(BrickTableHeader) == 32 + kMaxAtlases * 16 + 32 * 4 + 32 * 16);
static_assert(sizeof(BrickTableHeader) % 16 == 0, "the ivec4 entries follow");
static_assert(offsetof(BrickTableHeader, atlasScale) == 32);
static_assert(offsetof(BrickTableHeader, layerSlotBase) == 32 + kMaxAtlases * 16);
static_assert(offsetof(BrickTableHeader, layerValueRange) == 32 + kMaxAtlases * 16 + 32 * 4);

/// How a field's voxels are stored in an atlas, chosen from its element type.
enum class AtlasFormat : std::uint8_t { R8, R16, R32F };
/// uint8 -> R8 and uint16 -> R16 (normalised: exact, and half or a quarter the bytes of R32F);
/// int16 -> R32F, because R16_SNORM maps both -32768 and -32767 to -1 and an R16I texture would
/// need an integer sampler of its own; float32 -> R32F (NaN stays NaN). A field with a
/// missingValue goes to R32F whatever its type, so that missing voxels become NaN, the one
/// "no data" mark the shader knows.
AtlasFormat atlasFormatOf(const FieldInfo& field);

class BrickResidency {
public:
  /// `maxAtlasBytes` caps one atlas texture (0: kMaxAtlasBytes); tests pass less to get several.
  explicit BrickResidency(GpuMemoryAccount& account, std::int64_t maxAtlasBytes = 0);

  /// Makes the occupied bricks of (step, layers) resident. When the source, step, fields and
  /// per-field occupancy are those already resident nothing is uploaded; the table (layer masks
  /// and layer -> field map) is rebuilt only if it changed. Otherwise the old residency is freed
  /// first and the new one uploaded brick by brick through one slot-sized staging buffer. Throws
  /// GpuBudgetExceeded (holding nothing) when the account cannot take it, DataError for a brick
  /// of the wrong size or type.
  void update(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
              const BrickOccupancy& occupancy);
  /// Binds the atlases to texture units 0 .. kMaxAtlases - 1 and the table at `tableBinding`.
  void bind(unsigned tableBinding) const;
  int atlasCount() const { return static_cast<int>(atlases_.size()); }
  /// For tests: an atlas texture, and the table as uploaded (header, then the entries).
  GLuint atlasTexture(int index) const { return atlases_.at(static_cast<std::size_t>(index)).get(); }
  const std::vector<glm::ivec4>& table() const { return table_; }
  void release();

  /// Bytes charged (atlases and table), all as GpuMemoryUse::Bricks.
  std::int64_t bytes() const;
  /// (field, brick) slots uploaded.
  std::int64_t residentBricks() const { return residentBricks_; }
  /// Full uploads done so far (a kept residency does not count): for tests and stats.
  std::int64_t uploads() const { return uploads_; }

private:
  /// What the resident voxels were made from. A source is known by its address and its
  /// description, and its content at a step by the value ranges of the resident fields' bricks:
  /// a source destroyed and another made at the same address (tests do it) is not taken for it.
  struct Key {
    const BrickSource* source = nullptr;
    std::string description;                     // the DatasetInfo as JSON
    std::int64_t step = -1;
    std::vector<std::size_t> fields;             // sorted, unique
    std::vector<std::vector<bool>> resident;     // per field, per brick
    std::vector<std::uint32_t> ranges;           // per field, per brick: min, max as bits (NaN == NaN)
    bool operator==(const Key&) const = default;
  };
  void upload(BrickCache& bricks, const Key& key);
  void buildTable(const std::vector<FieldLayer>& layers, const BrickOccupancy& occupancy);

  GpuMemoryAccount& account_;
  std::int64_t maxAtlasBytes_;
  int maxTextureSize_ = 0;
  Key key_;
  bool resident_ = false;
  std::vector<Texture> atlases_;
  BrickTableHeader header_{};
  std::vector<std::vector<glm::ivec4>> slotRuns_; // per resident field, per brick: table entries
  std::vector<glm::ivec4> table_;                 // header + entries, as uploaded
  Buffer tableBuffer_;
  std::int64_t residentBricks_ = 0;
  std::int64_t uploads_ = 0;
};

} // namespace apbr::renderer::gl
