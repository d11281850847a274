#pragma once
// The on-disk dataset store: a Zarr v2 directory store (DESIGN.md 4).
//
//   NAME.zarr/.zgroup, .zattrs           group; .zattrs["apbr"] holds DatasetInfo as JSON
//   NAME.zarr/<field>/.zarray            shape (t, z, y, x), chunks (1, B, B, B), one chunk a brick
//   NAME.zarr/<field>/<t>.<z>.<y>.<x>    chunk files (absent chunk = error, never fill-value data)
//   NAME.zarr/brick_range/<field>/       float32 array (t, bz, by, bx, 2): per-brick min, max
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

enum class Compressor : std::uint8_t { None, BloscLz4, BloscZstd };
Compressor parseCompressorName(const std::string& name); // "none", "lz4", "zstd"

struct StoreWriteOptions {
  Compressor compressor = Compressor::BloscLz4;
  int compressionLevel = 5;
  int threads = 0; // 0: hardware concurrency
  /// Each brick chunk behind its CRC-32 (the Zarr v2 "crc32" filter of numcodecs), checked on
  /// every read: damage that still decompresses is a DataError, not wrong voxels.
  bool checksums = true;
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

  /// Streams one field's step from `input` (dims and type must match the field), slab by slab.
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
  TriangleMesh readMesh(std::size_t mesh) const;
  const std::filesystem::path& path() const;
  /// Bytes of the chunk files on disk (all fields, steps): what `apbr info` reports.
  std::int64_t storedBytes() const;

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::renderer
