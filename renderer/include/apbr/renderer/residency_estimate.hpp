#pragma once
// S_D and S_GPU of the APBR switch (DESIGN.md 2, APBR): what I-PBR would hold on the device for
// one frame (the visible occupied bricks with their apron, and the brick table) and what the
// device has. GL-free: the GL residency defines its layout from the rules here.
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/dataset.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/gpu_memory.hpp"

#include <cstddef>
#include <cstdint>
#include <functional>
#include <vector>

namespace apbr::renderer {

/// Voxels of apron on each side of a resident brick: trilinear reads at p touch floor(p) and
/// floor(p) + 1, the central differences at p -+ 1 touch floor(p) - 1 ... floor(p) + 2, and a
/// sample belongs to the brick of its lower corner (BrickOccupancy's rule) with floor(p) = -1 just
/// inside the low face; two voxels below and two above cover every read. This header is the one
/// place of the rule: the GL residency (gl::kBrickApron) is defined from it, so S_D is exactly what
/// I-PBR charges.
inline constexpr std::int64_t kResidentBrickApron = 2;

/// How a field's voxels are stored on the GPU for I-PBR (the GL back end maps it to a texture
/// format): uint8 -> R8 and uint16 -> R16 (normalised: exact, and a quarter or half the bytes of
/// R32F); int16 -> R32F, because R16_SNORM maps both -32768 and -32767 to -1 and an R16I texture
/// would need an integer sampler of its own; float32 -> R32F (NaN stays NaN). A field with a
/// missingValue goes to R32F whatever its type, so that missing voxels become NaN, the one "no
/// data" mark the shader knows.
enum class ResidentFormat : std::uint8_t { R8, R16, R32F };
inline constexpr int kResidentFormatCount = 3;
ResidentFormat residentFormatOf(const FieldInfo& field);
/// Bytes of one texel of a format: 1, 2, 4.
std::int64_t residentFormatBytes(ResidentFormat format);
/// Bytes of one texel of a field resident for I-PBR: residentFormatBytes(residentFormatOf(field)).
std::int64_t residentTexelBytes(const FieldInfo& field);
/// Texels per axis of one resident (field, brick) slot: the full brick edge (edge bricks too, as
/// the atlas slots are uniform), clipped to the grid on a grid smaller than a brick, plus the
/// apron on both sides.
Index3 residentSlotExtent(const BrickGrid& grid);
/// GPU bytes of one resident (field, brick) slot: the product of residentSlotExtent times the
/// texel bytes. The residency packs slots into atlases without spare slots when freshly
/// allocated, so a fresh residency of n slots charges exactly n times this (plus the table).
std::int64_t residentBrickBytes(const FieldInfo& field, const BrickGrid& grid);
/// Bytes of the brick table BrickResidency uploads with the bricks: an 800-byte header
/// (gl::BrickTableHeader, which static_asserts the same sum) and 16 bytes per brick for the layer
/// masks and per resident field.
std::int64_t brickTableBytes(std::int64_t brickCount, std::size_t residentFieldCount);

/// How a back end holds its resident bricks, for S_D: the bytes of one (field, brick) slot and
/// of its brick table for `residentFields` of the dataset's fields. gl() is the GL back end's
/// layout (residentBrickBytes, brickTableBytes); the CPU back end keeps each field in its stored
/// type (renderer/src/cpu/resident_volume.hpp) and states its own, so that S_D is what each back
/// end charges.
struct BrickLayout {
  std::function<std::int64_t(const FieldInfo& field, const BrickGrid& grid)> slotBytes;
  std::function<std::int64_t(const DatasetInfo& info, std::size_t residentFields)> tableBytes;
  static BrickLayout gl();
};

/// What I-PBR would hold on the GPU for one frame, and what the GPU has.
struct ResidencyEstimate {
  std::int64_t bricks = 0;             // in the grid
  std::int64_t occupiedBricks = 0;     // non-empty under the layers' TFs (any layer)
  std::int64_t intersectingBricks = 0; // meeting the view frustum
  std::int64_t visibleBricks = 0;      // both: what I-PBR samples
  std::int64_t residentSlots = 0;      // (field, brick) slots of the visible bricks
  std::int64_t brickBytes = 0;         // those slots, apron included
  std::int64_t tableBytes = 0;         // the brick table
  std::int64_t dataBytes = 0;          // S_D = brickBytes + tableBytes
  std::int64_t accountAvailable = 0;   // GpuMemoryAccount::available() now
  std::int64_t chargedBrickBytes = 0;  // charged to the account for bricks now (replaceable)
  std::int64_t deviceFreeBytes = -1;   // what the driver reports free; -1: unknown
  std::int64_t gpuBytes = 0;           // S_GPU
};

/// S_GPU: what a new brick residency may take. The bricks charged now count as available, since
/// a residency frees (or evicts) its old set before charging a new one: without that, a resident
/// I-PBR set would count against itself and the policy would switch back at once. Where the
/// driver reports free memory (deviceFreeBytes >= 0, GpuContext::freeDeviceMemory) the smaller
/// of the two. Exact unless an account above this one is over its limit (setLimit below use),
/// where it can overestimate; the upload then fails cleanly (SwitchPolicy::reportFailed).
std::int64_t gpuBytesForBricks(const GpuMemoryAccount& account, std::int64_t deviceFreeBytes = -1);

/// S_D for the visible occupied bricks of `layers` (one step, `occupancy` built from the same
/// layers) and S_GPU. A field's brick is counted once however many layers draw the field, and
/// only where a layer drawing it is occupied, as BrickResidency uploads.
/// `layout` is the back end's (ProgressiveBackend::brickLayout); the default is GL's.
ResidencyEstimate estimateResidency(const DatasetInfo& info, const std::vector<FieldLayer>& layers,
                                    const BrickOccupancy& occupancy, const FrustumQuery& frustum,
                                    const GpuMemoryAccount& account, std::int64_t deviceFreeBytes = -1,
                                    const BrickLayout& layout = BrickLayout::gl());

} // namespace apbr::renderer
