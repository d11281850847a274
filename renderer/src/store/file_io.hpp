#pragma once
// Whole-file reads and writes with POSIX calls, so every failure (missing file, short read, full
// disk) becomes a DataError that names the file and says what went wrong.
#include <cstddef>
#include <filesystem>
#include <span>
#include <string>
#include <vector>

namespace apbr::renderer::store {

/// The path in single quotes, for messages (out of line: GCC 12 warns falsely, -Wrestrict, on
/// "'" + path.string() inlined).
std::string quoted(const std::filesystem::path& path);

/// An owned file descriptor, closed on destruction.
class FileDescriptor {
public:
  explicit FileDescriptor(int fd) : fd_(fd) {}
  ~FileDescriptor();
  FileDescriptor(const FileDescriptor&) = delete;
  FileDescriptor& operator=(const FileDescriptor&) = delete;
  int get() const { return fd_; }
  /// Closes now and reports the error close() gives (NFS and full disks report late).
  int close();

private:
  int fd_ = -1;
};

/// Creates or truncates `file` and writes `bytes` to it. `what` names the kind of file in messages
/// ("chunk", "metadata file").
void writeFile(const std::filesystem::path& file, std::span<const std::byte> bytes, const char* what);

/// Reads all of `file`. A file longer than `maxBytes` is a DataError before anything is allocated,
/// so a corrupt or hostile store cannot make us allocate more than the caller expects.
std::vector<std::byte> readFile(const std::filesystem::path& file, std::size_t maxBytes, const char* what);

/// Reads `file`, which must be exactly out.size() bytes long, into `out`.
void readFileExact(const std::filesystem::path& file, std::span<std::byte> out, const char* what);

} // namespace apbr::renderer::store
