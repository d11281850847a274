#pragma once
// Zarr v2 array metadata (.zarray) and chunk files: the subset of the Zarr v2 spec this store
// writes and reads (https://zarr-specs.readthedocs.io/en/latest/v2/v2.0.html).
#include "apbr/renderer/zarr_store.hpp"

#include <nlohmann/json.hpp>

#include <cstdint>
#include <filesystem>
#include <span>
#include <string>
#include <vector>

namespace apbr::renderer::store {

/// Parses a JSON metadata file (at most maxMetadataBytes); DataError naming it if absent or invalid.
nlohmann::json readJsonFile(const std::filesystem::path& file);
void writeJsonFile(const std::filesystem::path& file, const nlohmann::json& json);

/// The .zarray this store writes: order C, "." separator, Blosc with byte shuffle or no
/// compressor, and with `checksum` the one filter numcodecs calls "crc32" (below). `fillValue` is
/// a number or "NaN" (Zarr's JSON spelling of a float NaN).
nlohmann::json zarrArrayJson(const std::vector<std::int64_t>& shape, const std::vector<std::int64_t>& chunks,
                             std::string_view dtype, const nlohmann::json& fillValue, Compressor compressor, int level,
                             bool checksum = false);

/// The "crc32" filter (numcodecs' CRC32, Zarr v2): the chunk's bytes behind their CRC-32 (zlib's) as
/// 4 bytes little-endian ("location": "start", the default) or after them ("end"). It is applied
/// before the compressor, so it checks the decoded bytes: damage the decompressor cannot see
/// (a flipped byte inside a literal run) is caught too.
inline constexpr std::size_t checksumBytes = 4;
std::uint32_t crc32Of(std::span<const std::byte> bytes);
/// `data` with its checksum at the start, into `out` (data.size() + checksumBytes).
void prependChecksum(std::span<const std::byte> data, std::span<std::byte> out);

/// The name of a chunk inside its array's directory: indices joined by the separator.
std::filesystem::path chunkName(std::span<const std::int64_t> index, char separator);

/// An array opened for reading: its validated metadata and chunk access.
class ZarrArray {
public:
  /// Reads `dir`/.zarray. Throws DataError naming the file if it is missing, not Zarr v2, not C
  /// order, has filters other than one "crc32", a compressor other than Blosc, or a separator
  /// other than "." or "/".
  explicit ZarrArray(std::filesystem::path dir);

  const std::filesystem::path& dir() const { return dir_; }
  std::filesystem::path metadataFile() const { return dir_ / ".zarray"; }
  const std::vector<std::int64_t>& shape() const { return shape_; }
  const std::vector<std::int64_t>& chunks() const { return chunks_; }
  const std::string& dtype() const { return dtype_; }
  bool compressed() const { return compressed_; }

  /// DataError naming .zarray unless shape and chunks are exactly these.
  void requireLayout(const std::vector<std::int64_t>& shape, const std::vector<std::int64_t>& chunks) const;
  /// DataError naming .zarray unless the dtype is exactly `dtype`.
  void requireDtype(std::string_view dtype) const;

  std::filesystem::path chunkFile(std::span<const std::int64_t> index) const;
  /// Reads one whole chunk (every chunk, edge chunks too, is chunks() in size) into `out`, which
  /// holds exactly that many elements. A missing file is an error, never fill values; so is a
  /// checksum that does not match, naming the file.
  void readChunk(std::span<const std::int64_t> index, std::span<std::byte> out) const;

private:
  void parse(const nlohmann::json& meta, const std::filesystem::path& file);

  std::filesystem::path dir_;
  std::vector<std::int64_t> shape_;
  std::vector<std::int64_t> chunks_;
  std::string dtype_;
  bool compressed_ = false;
  enum class Checksum { None, Start, End } checksum_ = Checksum::None;
  char separator_ = '.';
};

std::string formatShape(const std::vector<std::int64_t>& shape);

} // namespace apbr::renderer::store
