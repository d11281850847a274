#include "apbr/renderer/errors.hpp"

namespace apbr::renderer {

void throwInvariant(const char* condition, const char* file, int line, const std::string& message) {
  throw InvariantError(std::string(file) + ":" + std::to_string(line) + ": check failed (" + condition +
                       "): " + message);
}

} // namespace apbr::renderer
