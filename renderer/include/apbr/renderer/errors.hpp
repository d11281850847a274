#pragma once
// The renderer's typed errors (STYLE.md habit 6). Bad files and bad requests throw DataError or
// RequestError; the one place that catches them (CLI main, server dispatcher) turns them into a
// message. Broken invariants use APBR_CHECK, which throws InvariantError.
#include <stdexcept>
#include <string>

namespace apbr::renderer {

/// Base of all errors the renderer reports to a caller.
class Error : public std::runtime_error {
public:
  using std::runtime_error::runtime_error;
};

/// A file or store that is missing, truncated, corrupt or not what its header says.
class DataError : public Error {
public:
  using Error::Error;
};

/// A request (camera, TF, settings, command-line option) that cannot be honoured as given.
class RequestError : public Error {
public:
  using Error::Error;
};

/// A broken precondition or invariant inside the library: a defect, not bad input.
class InvariantError : public Error {
public:
  using Error::Error;
};

[[noreturn]] void throwInvariant(const char* condition, const char* file, int line, const std::string& message);

} // namespace apbr::renderer

#define APBR_CHECK(condition, message)                                                             \
  do {                                                                                             \
    if (!(condition)) ::apbr::renderer::throwInvariant(#condition, __FILE__, __LINE__, (message)); \
  } while (false)
