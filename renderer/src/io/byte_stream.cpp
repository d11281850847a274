#include "io/byte_stream.hpp"

#include "apbr/renderer/errors.hpp"

#include <fcntl.h>
#include <unistd.h>
#include <zlib.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <climits>
#include <system_error>

namespace apbr::renderer::io {

std::string displayName(const std::filesystem::path& path) { return path.string(); }

std::int64_t fileSize(const std::filesystem::path& path) {
  std::error_code error;
  const auto status = std::filesystem::status(path, error);
  if (error || !std::filesystem::exists(status)) throw DataError(displayName(path) + ": no such file");
  if (!std::filesystem::is_regular_file(status)) throw DataError(displayName(path) + ": not a regular file");
  const auto size = std::filesystem::file_size(path, error);
  if (error) throw DataError(displayName(path) + ": cannot read its size (" + error.message() + ")");
  return static_cast<std::int64_t>(size);
}

FilePtr openFile(const std::filesystem::path& path) {
  fileSize(path); // a clearer message than fopen's for the common cases
  FilePtr file(std::fopen(path.c_str(), "rb"));
  if (!file)
    throw DataError(displayName(path) + ": cannot open for reading (" +
                    std::error_code(errno, std::generic_category()).message() + ")");
  return file;
}

std::vector<std::byte> fileHead(const std::filesystem::path& path, std::size_t count, std::int64_t offset) {
  FilePtr file = openFile(path);
  std::vector<std::byte> head(count);
  if (fseeko(file.get(), static_cast<off_t>(offset), SEEK_SET) != 0) return {};
  head.resize(std::fread(head.data(), 1, count, file.get()));
  return head;
}

bool isGzipFile(const std::filesystem::path& path, std::int64_t offset) {
  const auto head = fileHead(path, 2, offset);
  return head.size() == 2 && head[0] == std::byte{0x1f} && head[1] == std::byte{0x8b};
}

namespace {

class RawFileStream final : public ByteStream {
public:
  RawFileStream(std::filesystem::path path, std::int64_t offset)
      : path_(std::move(path)), size_(fileSize(path_)), file_(openFile(path_)), position_(offset) {
    if (offset > size_)
      throw DataError(displayName(path_) + ": truncated: the data should start at byte " + std::to_string(offset) +
                      " but the file has " + std::to_string(size_) + " bytes");
    seek();
  }

  void read(std::span<std::byte> out) override {
    const std::size_t got = std::fread(out.data(), 1, out.size(), file_.get());
    if (got != out.size())
      throw DataError(displayName(path_) + ": truncated: wanted " + std::to_string(out.size()) + " bytes at offset " +
                      std::to_string(position_) + ", the file has " + std::to_string(size_) + " bytes");
    position_ += static_cast<std::int64_t>(got);
  }

  void skip(std::int64_t count) override {
    position_ += count;
    seek();
  }

private:
  void seek() {
    if (fseeko(file_.get(), static_cast<off_t>(position_), SEEK_SET) != 0)
      throw DataError(displayName(path_) + ": cannot seek to byte " + std::to_string(position_));
  }

  std::filesystem::path path_;
  std::int64_t size_;
  FilePtr file_;
  std::int64_t position_;
};

struct GzCloser {
  void operator()(gzFile file) const { gzclose(file); }
};

class GzipFileStream final : public ByteStream {
public:
  GzipFileStream(std::filesystem::path path, std::int64_t offset, std::int64_t fileOffset) : path_(std::move(path)) {
    if (!isGzipFile(path_, fileOffset))
      throw DataError(displayName(path_) + ": not gzip data (no gzip magic bytes at byte " + std::to_string(fileOffset) +
                      ")");
    // gzdopen reads from the descriptor's current position, which lets the stream start after an
    // attached header; it owns the descriptor from then on.
    const int fd = ::open(path_.c_str(), O_RDONLY | O_CLOEXEC);
    if (fd < 0)
      throw DataError(displayName(path_) + ": cannot open for reading (" +
                      std::error_code(errno, std::generic_category()).message() + ")");
    if (::lseek(fd, static_cast<off_t>(fileOffset), SEEK_SET) != static_cast<off_t>(fileOffset)) {
      ::close(fd);
      throw DataError(displayName(path_) + ": cannot seek to byte " + std::to_string(fileOffset));
    }
    file_.reset(gzdopen(fd, "rb"));
    if (!file_) {
      ::close(fd);
      throw DataError(displayName(path_) + ": cannot open for reading");
    }
    // A larger buffer than zlib's 8 KiB default: fewer read calls on big volumes.
    gzbuffer(file_.get(), 1 << 18);
    skip(offset);
  }

  void read(std::span<std::byte> out) override {
    std::size_t done = 0;
    while (done < out.size()) {
      const auto want = static_cast<unsigned>(std::min<std::size_t>(out.size() - done, INT_MAX / 2));
      const int got = gzread(file_.get(), out.data() + done, want);
      if (got <= 0) fail(done + static_cast<std::size_t>(position_), out.size() - done);
      done += static_cast<std::size_t>(got);
    }
    position_ += static_cast<std::int64_t>(done);
  }

  void skip(std::int64_t count) override {
    std::array<std::byte, 1 << 16> scratch{};
    while (count > 0) {
      const auto n = static_cast<std::size_t>(std::min<std::int64_t>(count, scratch.size()));
      read(std::span(scratch.data(), n));
      count -= static_cast<std::int64_t>(n);
    }
  }

  void finish() override {
    std::array<std::byte, 1 << 16> scratch{};
    for (;;) {
      const int got = gzread(file_.get(), scratch.data(), static_cast<unsigned>(scratch.size()));
      if (got < 0) fail(static_cast<std::size_t>(position_), 0);
      if (got == 0) return;
      position_ += got;
    }
  }

private:
  [[noreturn]] void fail(std::size_t at, std::size_t missing) const {
    int code = Z_OK;
    const char* message = gzerror(file_.get(), &code);
    if (code != Z_OK && code != Z_STREAM_END)
      throw DataError(displayName(path_) + ": corrupt or truncated gzip data after " + std::to_string(at) +
                      " decompressed bytes (zlib: " + message + ")");
    throw DataError(displayName(path_) + ": truncated: the decompressed data ends after " + std::to_string(at) +
                    " bytes, " + std::to_string(missing) + " more were expected");
  }

  std::filesystem::path path_;
  std::unique_ptr<gzFile_s, GzCloser> file_;
  std::int64_t position_ = 0;
};

class ConcatenatedStream final : public ByteStream {
public:
  explicit ConcatenatedStream(std::vector<StreamPart> parts) : parts_(std::move(parts)) {}

  void read(std::span<std::byte> out) override {
    while (!out.empty()) {
      ensurePart();
      const auto n = static_cast<std::size_t>(std::min<std::int64_t>(left_, static_cast<std::int64_t>(out.size())));
      current_->read(out.first(n));
      out = out.subspan(n);
      left_ -= static_cast<std::int64_t>(n);
    }
  }

  void skip(std::int64_t count) override {
    while (count > 0) {
      ensurePart();
      const std::int64_t n = std::min(left_, count);
      current_->skip(n);
      left_ -= n;
      count -= n;
    }
  }

  void finish() override {
    if (current_) current_->finish();
  }

private:
  void ensurePart() {
    while (!current_ || left_ == 0) {
      if (current_) current_->finish();
      if (next_ >= parts_.size())
        throw DataError(displayName(parts_.empty() ? std::filesystem::path() : parts_.back().path) +
                        ": the data files hold fewer bytes than the header says");
      const StreamPart& part = parts_[next_++];
      current_ = part.gzip ? openGzipStream(part.path, part.skip, part.fileOffset)
                           : openRawStream(part.path, part.fileOffset + part.skip);
      left_ = part.bytes;
    }
  }

  std::vector<StreamPart> parts_;
  std::size_t next_ = 0;
  std::unique_ptr<ByteStream> current_;
  std::int64_t left_ = 0;
};

} // namespace

std::unique_ptr<ByteStream> openRawStream(const std::filesystem::path& path, std::int64_t offset) {
  return std::make_unique<RawFileStream>(path, offset);
}

std::unique_ptr<ByteStream> openGzipStream(const std::filesystem::path& path, std::int64_t offset,
                                           std::int64_t fileOffset) {
  return std::make_unique<GzipFileStream>(path, offset, fileOffset);
}

std::vector<std::byte> gzipHead(const std::filesystem::path& path, std::size_t count) {
  std::unique_ptr<gzFile_s, GzCloser> file(gzopen(path.c_str(), "rb"));
  if (!file) return {};
  std::vector<std::byte> head(count);
  const int got = gzread(file.get(), head.data(), static_cast<unsigned>(count));
  head.resize(got > 0 ? static_cast<std::size_t>(got) : 0);
  return head;
}

std::unique_ptr<ByteStream> openConcatenatedStream(std::vector<StreamPart> parts) {
  return std::make_unique<ConcatenatedStream>(std::move(parts));
}

} // namespace apbr::renderer::io
