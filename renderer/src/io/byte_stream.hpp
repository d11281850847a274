#pragma once
// Sequential byte sources under the readers: a plain file, a gzip file, and a list of files read
// as one stream (NRRD's multi-file data). Every failure is a DataError naming the file.
#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <memory>
#include <span>
#include <string>
#include <vector>

namespace apbr::renderer::io {

/// The bytes of a file's name as a message shows it.
std::string displayName(const std::filesystem::path& path);
/// Size on disk; DataError if the file is absent or not a regular file.
std::int64_t fileSize(const std::filesystem::path& path);
/// True if the file holds the gzip magic bytes 1f 8b at `offset`.
bool isGzipFile(const std::filesystem::path& path, std::int64_t offset = 0);
/// `count` bytes of the file from `offset` (fewer if it is shorter).
std::vector<std::byte> fileHead(const std::filesystem::path& path, std::size_t count, std::int64_t offset = 0);
/// Up to `count` decompressed bytes from the start of a gzip file (fewer if it is shorter or
/// corrupt): for recognising the format inside.
std::vector<std::byte> gzipHead(const std::filesystem::path& path, std::size_t count);

class ByteStream {
public:
  virtual ~ByteStream() = default;
  /// Fills `out` completely; DataError if the data ends first or is corrupt.
  virtual void read(std::span<std::byte> out) = 0;
  /// Skips `count` bytes forward.
  virtual void skip(std::int64_t count) = 0;
  /// Called after the last byte wanted: a compressed stream reads to its end so that its
  /// checksum is verified (a corrupt tail would otherwise go unnoticed).
  virtual void finish() {}
};

struct FileCloser {
  void operator()(std::FILE* file) const { std::fclose(file); }
};
using FilePtr = std::unique_ptr<std::FILE, FileCloser>;
/// Opens for reading; DataError naming the file if it cannot be opened.
FilePtr openFile(const std::filesystem::path& path);

/// An uncompressed file from `offset` on.
std::unique_ptr<ByteStream> openRawStream(const std::filesystem::path& path, std::int64_t offset);
/// A gzip stream that starts `fileOffset` bytes into the file (after an attached NRRD header),
/// positioned `offset` bytes into the decompressed data. DataError if it is not gzip data.
std::unique_ptr<ByteStream> openGzipStream(const std::filesystem::path& path, std::int64_t offset,
                                           std::int64_t fileOffset = 0);

/// One piece of a multi-file stream: a file, whether it is gzip, and the bytes to skip at its
/// start (NRRD's `byte skip` applies to each data file; for gzip it counts decompressed bytes).
struct StreamPart {
  std::filesystem::path path;
  bool gzip = false;
  std::int64_t fileOffset = 0; // where the part's data (raw) or gzip stream begins in the file
  std::int64_t skip = 0;       // bytes to skip after that: decompressed bytes for gzip
  std::int64_t bytes = 0; // the data this part contributes
};
/// The parts one after another, each opened when reached. Each part must hold its `bytes`.
std::unique_ptr<ByteStream> openConcatenatedStream(std::vector<StreamPart> parts);

} // namespace apbr::renderer::io
