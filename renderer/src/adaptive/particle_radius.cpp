#include "apbr/renderer/particle_radius.hpp"
#include "apbr/renderer/errors.hpp"

#include <cmath>

namespace apbr::renderer {

double bucketParticleRadius(double radius) {
  if (!(radius > 0.0) || !std::isfinite(radius)) throw RequestError("automatic particle radius must be finite and > 0");
  // Half-integer powers of two: 2^(k/2), k = round(2 log2 r). Computed from k so that equal
  // buckets give bit-identical radii (the particle cache keys on the radius's bits).
  const double k = std::round(2.0 * std::log2(radius));
  const double whole = std::floor(k / 2.0);
  return std::ldexp(k - 2.0 * whole == 0.0 ? 1.0 : std::sqrt(2.0), static_cast<int>(whole));
}

} // namespace apbr::renderer
