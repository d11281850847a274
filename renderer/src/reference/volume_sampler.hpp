#pragma once
// Voxel access for the reference renderer: the cell-centred trilinear stencil, a per-thread
// brick lookup in front of the shared BrickCache, missing-value-aware interpolation, and the
// exact empty-brick test used to skip samples.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/reference_renderer.hpp"

#include <glm/glm.hpp>

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <vector>

namespace apbr::renderer::reference {

/// The 2 x 2 x 2 voxels and weights that trilinear interpolation at an index-space point uses.
/// The point is first clamped to [0, dims - 1] on each axis: samples between the outermost voxel
/// centre and the box face take the edge voxel's value (clamp-to-edge), so a constant field is
/// constant up to the faces.
struct Stencil {
  std::array<std::int64_t, 3> lo{};   // voxel index of the lower corner
  std::array<std::int64_t, 3> hi{};   // lo + 1, or lo on an axis of size 1 / at the last voxel
  std::array<double, 3> fraction{};   // weight of `hi` on each axis, in [0, 1]
};
Stencil stencilAt(const glm::dvec3& indexPoint, const Index3& dims);

/// Everything about a field layer that stays fixed during one render; shared by all threads.
struct LayerModel {
  std::size_t field = 0;
  const TransferFunction* tf = nullptr;
  double infLow = 0.0, infHigh = 0.0; // where -Inf and +Inf voxels clamp to: the TF's value range
  std::optional<double> missingValue; // integer fields: the stored value that means "no data"
  /// Per brick (BrickGrid::linear): the interval that holds every voxel value the layer can use
  /// there after the Inf clamp (NaN ends: all voxels missing), and whether the TF is zero on it.
  std::vector<double> rangeLow, rangeHigh;
  std::vector<std::uint8_t> empty;
};

/// The layers of one render and, when skipping is on, their per-brick emptiness.
class VolumeModel {
public:
  VolumeModel(const BrickSource& source, std::int64_t step, const std::vector<FieldLayer>& layers, bool skipEmptyBricks);

  const Index3& dims() const { return dims_; }
  std::int64_t brickSize() const { return brickSize_; }
  const Index3& brickCounts() const { return brickCounts_; }
  std::size_t fieldCount() const { return fieldCount_; }
  const std::vector<LayerModel>& layers() const { return layers_; }
  bool skipping() const { return skipping_; }
  /// True when the TF of `layer` is zero for every value that interpolation over the stencil's
  /// voxels can produce: the largest alpha over the hull of the ranges of the bricks that hold
  /// them is 0. (Each brick being empty on its own is not enough: a value interpolated between
  /// two bricks may fall between their ranges.) Only with skipping on.
  bool emptyAt(std::size_t layer, const Stencil& s) const;

private:
  Index3 dims_{};
  std::int64_t brickSize_ = 1;
  Index3 brickCounts_{};
  std::size_t fieldCount_ = 0;
  std::vector<LayerModel> layers_;
  bool skipping_ = false;
};

/// One thread's view of the bricks: a direct-mapped table of kSlots shared_ptrs in front of
/// BrickCache::get, so a sample normally reads its voxels without taking the cache's lock. At
/// most kSlots bricks per thread stay pinned (held past the cache's byte limit) during a render.
class BrickReader {
public:
  static constexpr std::size_t kSlots = 32;

  BrickReader(BrickCache& cache, std::int64_t step, const VolumeModel& volume);
  /// The stencil's eight voxel values of `field`, corner c = dx + 2 dy + 4 dz, as stored (NaN,
  /// missing values and infinities included).
  void corners(std::size_t field, const Stencil& s, std::array<double, 8>& out);

private:
  const BrickData& brick(std::size_t field, const Index3& b);
  struct Slot {
    std::int64_t key = -1;
    std::shared_ptr<const BrickData> data;
  };
  BrickCache& cache_;
  std::int64_t step_;
  const VolumeModel& volume_;
  std::array<Slot, kSlots> slots_;
};

/// A layer's field at one point: `weight` is the trilinear weight of the valid voxels (1 when all
/// eight hold data, 0 when none does) and `value` the interpolation over the valid ones,
/// renormalised by that weight.
struct FieldSample {
  double value = 0.0;
  double weight = 0.0;
};
FieldSample interpolate(BrickReader& reader, const LayerModel& layer, const Stencil& s);

} // namespace apbr::renderer::reference
