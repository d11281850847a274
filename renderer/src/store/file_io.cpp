#include "store/file_io.hpp"

#include "apbr/renderer/errors.hpp"

#include <cerrno>
#include <cstring>
#include <string>

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

namespace apbr::renderer::store {

std::string quoted(const std::filesystem::path& path) {
  std::string s = "'";
  s += path.string();
  s += "'";
  return s;
}

namespace {

std::string describe(const char* what, const std::filesystem::path& file) {
  return std::string(what) + " " + quoted(file);
}

[[noreturn]] void throwErrno(const std::string& action, const char* what, const std::filesystem::path& file, int err) {
  throw DataError("cannot " + action + " " + describe(what, file) + ": " + std::strerror(err));
}

/// Opens `file` for reading and returns its size; a missing file gets its own message because
/// "missing chunk" is the error a reader most needs to recognise.
std::size_t openForRead(const std::filesystem::path& file, const char* what, int& fdOut) {
  fdOut = ::open(file.c_str(), O_RDONLY | O_CLOEXEC);
  if (fdOut < 0) {
    const int err = errno;
    if (err == ENOENT) throw DataError(describe(what, file) + " is missing");
    throwErrno("open", what, file, err);
  }
  struct stat st {};
  if (::fstat(fdOut, &st) != 0) {
    const int err = errno;
    ::close(fdOut);
    fdOut = -1;
    throwErrno("stat", what, file, err);
  }
  if (!S_ISREG(st.st_mode)) {
    ::close(fdOut);
    fdOut = -1;
    throw DataError(describe(what, file) + " is not a regular file");
  }
  return static_cast<std::size_t>(st.st_size);
}

void readAll(int fd, std::span<std::byte> out, const char* what, const std::filesystem::path& file) {
  std::size_t done = 0;
  while (done < out.size()) {
    const ssize_t n = ::pread(fd, out.data() + done, out.size() - done, static_cast<off_t>(done));
    if (n < 0) {
      if (errno == EINTR) continue;
      throwErrno("read", what, file, errno);
    }
    if (n == 0) throw DataError(describe(what, file) + " was truncated while being read");
    done += static_cast<std::size_t>(n);
  }
}

} // namespace

FileDescriptor::~FileDescriptor() {
  if (fd_ >= 0) ::close(fd_);
}

int FileDescriptor::close() {
  const int fd = fd_;
  fd_ = -1;
  return fd >= 0 && ::close(fd) != 0 ? errno : 0;
}

void writeFile(const std::filesystem::path& file, std::span<const std::byte> bytes, const char* what) {
  FileDescriptor fd(::open(file.c_str(), O_WRONLY | O_CREAT | O_TRUNC | O_CLOEXEC, 0644));
  if (fd.get() < 0) throwErrno("create", what, file, errno);
  std::size_t done = 0;
  while (done < bytes.size()) {
    const ssize_t n = ::write(fd.get(), bytes.data() + done, bytes.size() - done);
    if (n < 0) {
      if (errno == EINTR) continue;
      throwErrno("write", what, file, errno); // ENOSPC lands here: "No space left on device"
    }
    done += static_cast<std::size_t>(n);
  }
  if (const int err = fd.close(); err != 0) throwErrno("close", what, file, err);
}

std::vector<std::byte> readFile(const std::filesystem::path& file, std::size_t maxBytes, const char* what) {
  int raw = -1;
  const std::size_t size = openForRead(file, what, raw);
  FileDescriptor fd(raw);
  if (size > maxBytes)
    throw DataError(describe(what, file) + " is " + std::to_string(size) + " bytes, more than the " +
                    std::to_string(maxBytes) + " it can be");
  std::vector<std::byte> bytes(size);
  readAll(fd.get(), bytes, what, file);
  return bytes;
}

void readFileExact(const std::filesystem::path& file, std::span<std::byte> out, const char* what) {
  int raw = -1;
  const std::size_t size = openForRead(file, what, raw);
  FileDescriptor fd(raw);
  if (size != out.size())
    throw DataError(describe(what, file) + " is " + std::to_string(size) + " bytes; expected exactly " +
                    std::to_string(out.size()));
  readAll(fd.get(), out, what, file);
}

} // namespace apbr::renderer::store
