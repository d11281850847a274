#pragma once
// Names and limits of the store layout (zarr_store.hpp), shared by the writer and the reader.
#include "apbr/renderer/zarr_store.hpp"

#include <nlohmann/json_fwd.hpp>

#include <cstdint>
#include <string>
#include <variant>

namespace apbr::renderer::store {

inline constexpr const char* brickRangeGroup = "brick_range";
inline constexpr const char* meshGroup = "meshes";
/// Per step, how many level-0 voxels hold each stored code of an integer field (zarr_store.hpp):
/// what a histogram of the step needs, without reading its bricks.
inline constexpr const char* valueCountGroup = "value_counts";

/// The codes of a stored type that value_counts counts: every value of an integer type (256 or
/// 65536), none for float32 (its histograms read the bricks).
inline std::int64_t valueCodes(ScalarType type) {
  switch (type) {
  case ScalarType::UInt8:
    return 256;
  case ScalarType::UInt16:
  case ScalarType::Int16:
    return 65536;
  case ScalarType::Float32:
    return 0;
  }
  return 0;
}

/// The value of code `code` of an integer type: the value itself, int16's offset by 32768 so
/// that codes run from 0.
inline double codeValue(ScalarType type, std::int64_t code) {
  return type == ScalarType::Int16 ? double(code - 32768) : double(code);
}
/// The OME-Zarr version of the per-field multiscales metadata (NGFF 0.4,
/// https://ngff.openmicroscopy.org/0.4/#multiscale-md) and the name of the filter it states.
inline constexpr const char* ngffVersion = "0.4";
inline constexpr const char* downsamplingType = "mean";
/// Most levels a store may hold: a full pyramid over 2^24 voxels with bricks of one voxel.
inline constexpr int maxLevels = 25;

/// The directory of level `level` inside a field's (or a field's brick-range) group: "0", "1", ...
inline std::string levelName(int level) { return std::to_string(level); }

/// Largest metadata file (.zgroup, .zattrs, .zarray) we parse: the metadata of the reference case
/// is a few kB; 64 MiB leaves room for millions of time values and still bounds a hostile file.
inline constexpr std::size_t maxMetadataBytes = std::size_t{64} << 20;

/// Bounds that keep index arithmetic far from overflow and allocations sane: 2^24 voxels per axis
/// (5,000x beyond the reference case), 2^24 steps, and the per-brick range table of one field
/// (8 bytes a brick a step; 3.8 MB for the reference case) at most 1 GiB.
inline constexpr std::int64_t maxAxisVoxels = std::int64_t{1} << 24;
inline constexpr std::int64_t maxSteps = std::int64_t{1} << 24;
inline constexpr std::int64_t maxBrickRangeBytes = std::int64_t{1} << 30;
/// Mesh arrays: 2^28 vertices or triangles (3 GiB of vertices) per mesh.
inline constexpr std::int64_t maxMeshRows = std::int64_t{1} << 28;

/// True if `name` can be one path component inside the store: not empty, no separators, no
/// leading dot (which would collide with .zarray and friends, or climb out with "..").
bool isSafeName(const std::string& name);

/// What is wrong with `info` as the description of a store (empty if nothing): names, sizes,
/// types and missing values. The writer turns a problem into a RequestError, the reader into a
/// DataError.
std::string datasetInfoProblem(const DatasetInfo& info);

/// The .zattrs of a field's group: OME-Zarr (NGFF 0.4) "multiscales" with one image of `levels`
/// datasets "0", "1", ..., axes t, z, y, x, and per level a scale (1 per step on t, the level's
/// spacing) and a translation (0 on t, the level's origin), from levelGrid(). The affine
/// GridGeometry::transform has no NGFF 0.4 form; it stays in the store's "apbr" metadata.
nlohmann::json multiscalesAttributes(const DatasetInfo& info, const std::string& field, int levels);

/// The level count a field's .zattrs states (1 to maxLevels), or an error message naming what is
/// wrong: not NGFF 0.4 multiscales of datasets "0", "1", ... in order.
std::variant<int, std::string> multiscalesLevelCount(const nlohmann::json& attributes);

} // namespace apbr::renderer::store
