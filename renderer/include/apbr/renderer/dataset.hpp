#pragma once
// The dataset model: a uniform grid, named fields, time steps, bricks, optional meshes.
#include "apbr/renderer/scalar_type.hpp"

#include <glm/glm.hpp>
#include <nlohmann/json_fwd.hpp>

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace apbr::renderer {

using Index3 = std::array<std::int64_t, 3>; // x, y, z

/// A uniform grid. Voxel (i, j, k) is the centre of a cell; the volume occupies index space
/// [-0.5, dims - 0.5] on each axis (cell-centred, as GL textures are), so a constant field is
/// constant right up to the faces. world = transform * (origin + spacing * index).
struct GridGeometry {
  Index3 dims{1, 1, 1};
  glm::dvec3 spacing{1.0};
  glm::dvec3 origin{0.0};
  glm::dmat4 transform{1.0}; // rigid or affine placement on top of origin and spacing
  /// Where the volume's box ends in index space when that is inside the last voxel: a coarse
  /// level of a grid whose axis lengths are not multiples of 2^level (levelGrid) ends where
  /// level 0 does. Unset: dims - 0.5. Derived, never stored (the JSON form leaves it out).
  std::optional<glm::dvec3> boxEnd;

  std::int64_t voxelCount() const { return dims[0] * dims[1] * dims[2]; }
  glm::dmat4 worldFromIndex() const;
  /// |det| of the index-to-world Jacobian: the real cell volume in world units (DESIGN.md 2).
  double cellVolume() const;
  /// Corners of the volume's box in index space (cell-centred convention above; boxEnd).
  glm::dvec3 indexBoxMin() const { return glm::dvec3(-0.5); }
  glm::dvec3 indexBoxMax() const;
  /// Smallest world length of one index step along any axis: the default TF reference step and
  /// the unit of the renderers' sample spacing.
  double smallestWorldSpacing() const;
  /// Axis-aligned world bounds of the volume box (the 8 transformed corners).
  void worldBounds(glm::dvec3& lo, glm::dvec3& hi) const;
};

/// One scalar field. NaN (float fields) or `missingValue` (integer fields) marks voxels without
/// data; they are never rendered as data.
struct FieldInfo {
  std::string name;
  ScalarType type = ScalarType::UInt8;
  double valueMin = 0.0; // over all steps, ignoring missing voxels
  double valueMax = 0.0;
  std::optional<double> missingValue; // integer fields only; float fields store NaN instead
  std::string units;
};

/// A triangle mesh stored with the dataset, in world coordinates.
struct MeshInfo {
  std::string name;
  glm::vec3 colour{1.0f};
  float opacity = 1.0f;
};

/// The layout of bricks over a grid: brick b covers voxels [b * size, min((b + 1) * size, dims)).
struct BrickGrid {
  Index3 dims{1, 1, 1};     // voxels
  std::int64_t brickSize = 64;

  Index3 counts() const;    // bricks per axis
  std::int64_t count() const;
  std::int64_t linear(const Index3& brick) const; // x fastest
  Index3 fromLinear(std::int64_t linear) const;
  Index3 voxelBegin(const Index3& brick) const;
  Index3 voxelEnd(const Index3& brick) const;     // exclusive, clipped to the grid
};

/// Everything about a dataset except the voxels.
struct DatasetInfo {
  std::string name;
  std::string description;
  GridGeometry grid;
  std::vector<FieldInfo> fields;
  std::vector<double> timeValues{0.0}; // one per step
  std::int64_t brickSize = 64;
  std::vector<MeshInfo> meshes;

  std::int64_t stepCount() const { return static_cast<std::int64_t>(timeValues.size()); }
  BrickGrid brickGrid() const { return BrickGrid{grid.dims, brickSize}; }
  /// Index of the named field; throws RequestError naming the known fields if absent.
  std::size_t fieldIndex(const std::string& name) const;
};

/// Min and max of the valid voxels of one brick of one field at one step. Both NaN when every
/// voxel of the brick is missing.
struct BrickRange {
  float min = 0.0f;
  float max = 0.0f;
  bool allMissing() const { return min != min; }
};

void to_json(nlohmann::json& j, const GridGeometry& g);
void from_json(const nlohmann::json& j, GridGeometry& g);
void to_json(nlohmann::json& j, const FieldInfo& f);
void from_json(const nlohmann::json& j, FieldInfo& f);
void to_json(nlohmann::json& j, const MeshInfo& m);
void from_json(const nlohmann::json& j, MeshInfo& m);
void to_json(nlohmann::json& j, const DatasetInfo& d);
void from_json(const nlohmann::json& j, DatasetInfo& d); // throws DataError on a bad form

} // namespace apbr::renderer
