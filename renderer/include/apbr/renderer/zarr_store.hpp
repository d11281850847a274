#pragma once
// The on-disk dataset store: a Zarr v2 directory store (DESIGN.md 4).
//
//   NAME.zarr/.zgroup, .zattrs           group; .zattrs["apbr"] holds DatasetInfo as JSON
//   NAME.zarr/<field>/.zgroup, .zattrs   one OME-Zarr (NGFF 0.4) image per field: .zattrs
//                                        ["multiscales"] lists the levels 0, 1, ... (axes t, z, y,
//                                        x; a scale and a translation per level, levelGrid())
//   NAME.zarr/<field>/<l>/.zarray        level l: shape (t, z_l, y_l, x_l), chunks (1, B, B, B),
//                                        one chunk a brick
//   NAME.zarr/<field>/<l>/<t>.<z>.<y>.<x>  chunk files (absent chunk = error, never fill values)
//   NAME.zarr/brick_range/<field>/<l>/   float32 array (t, bz, by, bx, 2): per-brick min, max of
//                                        every level-0 voxel the brick of level l covers
//   NAME.zarr/value_counts/<field>/      int64 array (t, codes), integer fields only: how many
//                                        level-0 voxels of the step hold each stored value (256
//                                        codes for uint8, 65536 for (u)int16, int16 offset by
//                                        32768), missing values included; histograms of any
//                                        binning come from it without reading a brick (a step
//                                        of the seed's size is 2.5 GB of level 0). Stores
//                                        without it (written before it, or float32) read bricks.
//
// Level l + 1 is the 2 x 2 x 2 box mean of level l (levelDims, levelGrid below), computed
// from the level-0 voxels (sums and counts carried down the pyramid, so a coarse voxel is the
// mean of the valid level-0 voxels it covers, rounded once): a mean keeps the expected opacity
// along a ray where picking one voxel in eight (decimation) aliases thin structures away or
// doubles them. Missing voxels are left out of the mean; a coarse voxel with none valid is missing.
// Stores written before levels existed (NAME.zarr/<field>/.zarray, brick_range/<field>/.zarray)
// open as one level.
//   NAME.zarr/meshes/<mesh>/vertices     float32 (n, 3), world coordinates
//   NAME.zarr/meshes/<mesh>/triangles    uint32 (m, 3)
#include "apbr/renderer/brick.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/volume_input.hpp"

#include <filesystem>
#include <functional>
#include <memory>
#include <string>

namespace apbr::renderer {

/// Levels of detail. Level 0 is the grid itself; level l + 1 halves level l per axis, rounding
/// up, so its voxel (i, j, k) is the box mean of the up to 2 x 2 x 2 voxels (2i..2i+1, ...) of
/// level l that exist. A full pyramid ends at the first level one brick holds.
inline Index3 levelDims(const Index3& dims, int level) {
  Index3 d = dims;
  for (int l = 0; l < level; ++l)
    for (int a = 0; a < 3; ++a) d[a] = (d[a] + 1) / 2;
  return d;
}

/// Levels of the full pyramid over `dims` with bricks of `brickSize`: 1 + the halvings until
/// every axis fits in one brick.
inline int fullLevelCount(const Index3& dims, std::int64_t brickSize) {
  int levels = 1;
  for (Index3 d = dims; d[0] > brickSize || d[1] > brickSize || d[2] > brickSize; ++levels) d = levelDims(d, 1);
  return levels;
}

/// The grid of level `level`: spacing 2^level times the grid's, and the centre of its voxel 0 at
/// the centre of the 2^level fine voxels it averages, index (2^level - 1) / 2 of level 0. Where
/// an axis has an odd length the last coarse voxel averages fewer voxels than it spans, so its
/// box would reach up to 2^level - 1 fine voxels past the level-0 box: the level's box ends
/// where level 0's does (GridGeometry::boxEnd), so renderers clip a level's rays and particles
/// to the same box at every level.
inline GridGeometry levelGrid(const GridGeometry& grid, int level) {
  GridGeometry g = grid;
  const double scale = static_cast<double>(std::int64_t{1} << level);
  g.dims = levelDims(grid.dims, level);
  g.origin = grid.origin + grid.spacing * (0.5 * (scale - 1.0));
  g.spacing = grid.spacing * scale;
  // Level-0 index x is level index (x - (scale - 1) / 2) / scale.
  const glm::dvec3 end = (grid.indexBoxMax() - 0.5 * (scale - 1.0)) / scale;
  g.boxEnd.reset();
  if (end != g.indexBoxMax()) g.boxEnd = end;
  return g;
}

/// The brick layout of level `level`: bricks are brickSize^3 voxels at every level.
inline BrickGrid levelBrickGrid(const DatasetInfo& info, int level) {
  return BrickGrid{levelDims(info.grid.dims, level), info.brickSize};
}

enum class Compressor : std::uint8_t { None, BloscLz4, BloscZstd };
Compressor parseCompressorName(const std::string& name); // "none", "lz4", "zstd"

struct StoreWriteOptions {
  Compressor compressor = Compressor::BloscLz4;
  int compressionLevel = 5;
  int threads = 0; // 0: hardware concurrency
  /// Each brick chunk behind its CRC-32 (the Zarr v2 "crc32" filter of numcodecs), checked on
  /// every read: damage that still decompresses is a DataError, not wrong voxels.
  bool checksums = true;
  /// Levels of detail to write: 0 the full pyramid (down to the level one brick holds), 1 level 0
  /// only, n at most n levels.
  int levels = 0;
  /// Called after each slab with (voxels written so far, voxels in total) for progress bars.
  std::function<void(std::int64_t, std::int64_t)> progress;
};

/// Writes a new store. Everything goes under `<path>.partial-<random>` and is renamed to `path`
/// by commit(); a writer destroyed without commit() removes its temporary directory, so a crash
/// or an error never leaves a store that looks whole. The value ranges in `info.fields` are
/// recomputed from the data written, and the store lists exactly the meshes given to addMesh()
/// (`info.meshes` is ignored). The constructor throws RequestError if `path` exists already or
/// `info` cannot be stored (field names must be single path components).
class ZarrStoreWriter {
public:
  ZarrStoreWriter(std::filesystem::path path, DatasetInfo info, StoreWriteOptions options);
  ~ZarrStoreWriter();
  ZarrStoreWriter(const ZarrStoreWriter&) = delete;
  ZarrStoreWriter& operator=(const ZarrStoreWriter&) = delete;

  /// Streams one field's step from `input` (dims and type must match the field), slab by slab,
  /// writing every level in the same pass. Memory: one slab of B slices of each level (4/3 of
  /// level 0's B * X * Y voxels in all), 16 bytes a voxel of one slice of each coarse level
  /// (the sums and counts of the mean: X * Y / 3 voxels, 16/3 * X * Y bytes in all), and three bricks per
  /// worker thread; never a whole step or a whole level.
  void writeStep(std::size_t field, std::int64_t step, SlabReader& input);
  void addMesh(const TriangleMesh& mesh);
  /// Checks every (field, step) was written, writes metadata and renames into place. Throws
  /// RequestError if `path` exists (no store is overwritten) or something is missing.
  void commit();

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Opens an existing store read-only. Reading one brick reads one chunk file.
class ZarrStore final : public BrickSource {
public:
  explicit ZarrStore(std::filesystem::path path); // throws DataError if it is no valid store
  ~ZarrStore() override;

  const DatasetInfo& info() const override;
  BrickData readBrick(std::size_t field, std::int64_t step, const Index3& brick) const override;
  BrickRange brickRange(std::size_t field, std::int64_t step, const Index3& brick) const override;

  /// Levels of detail of every field (1 for a store written before levels existed).
  int levelCount() const override;
  /// readBrick / brickRange of a level (BrickSource's level interface).
  BrickData readLevelBrick(std::size_t field, std::int64_t step, int level, const Index3& brick) const override {
    return readBrick(field, step, level, brick);
  }
  BrickRange levelBrickRange(std::size_t field, std::int64_t step, int level, const Index3& brick) const override {
    return brickRange(field, step, level, brick);
  }
  /// The step's value_counts row, or empty for a field the store has none for. Throws
  /// RequestError for a field or step outside the store, DataError for a damaged row.
  std::vector<std::int64_t> valueCounts(std::size_t field, std::int64_t step) const override;
  /// The grid and brick layout of one level (levelGrid, levelBrickGrid above).
  GridGeometry levelGrid(int level) const;
  BrickGrid levelBrickGrid(int level) const;
  /// One brick of one level; level 0 is readBrick(). Throws RequestError for a level, step or
  /// brick outside the store, DataError for a missing or damaged chunk.
  BrickData readBrick(std::size_t field, std::int64_t step, int level, const Index3& brick) const;
  /// Min/max of every level-0 voxel the brick of `level` covers (so also of the brick's own
  /// voxels, each a mean of them): a brick skipped by its range hides no finer voxel.
  BrickRange brickRange(std::size_t field, std::int64_t step, int level, const Index3& brick) const;
  /// Bytes of one decoded brick of `field`, the same at every level (brickSize^3 voxels): what a
  /// brick costs in a cache or on the device, whichever level it comes from.
  std::int64_t brickBytes(std::size_t field) const;
  /// Bytes of the chunk files of one level on disk (all fields, steps).
  std::int64_t storedBytes(int level) const;

  TriangleMesh readMesh(std::size_t mesh) const;
  const std::filesystem::path& path() const;
  /// Bytes of the chunk files on disk (all fields, steps): what `apbr info` reports.
  std::int64_t storedBytes() const;

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::renderer
