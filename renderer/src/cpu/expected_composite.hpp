#pragma once
// The expected estimator's compositing of one pixel's samples on the CPU back end (the ray
// caster's visitor for renderExpected).
#include "cpu/layer_sample.hpp"
#include "cpu/simd_samples.hpp"

#include <glm/glm.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <limits>

namespace apbr::renderer::cpu {

/// The expected estimator's front-to-back compositing (rules 7 and 8) of one pixel's samples,
/// one at a time or a SIMD batch at once: the same float operations in the same order either
/// way, the batch's in a loop that keeps the accumulators in registers.
struct ExpectedComposite {
  explicit ExpectedComposite(float t) : termination(t) {}

  glm::vec3 colour{0.0f};
  float opacity = 0.0f, transmittance = 1.0f;
  double depth = std::numeric_limits<double>::infinity(); // where the opacity reaches one half
  bool terminated = false;
  float termination;

  bool operator()(std::int64_t, std::int64_t, double start, double h, const Sample& sm, std::int64_t, std::uint32_t) {
    const float before = opacity, t0 = transmittance;
    const float weight = t0 * sm.alpha;
    colour += weight * sm.colour;
    opacity += weight;
    if (depth == std::numeric_limits<double>::infinity() && before < 0.5f && opacity >= 0.5f) depth = start + depthInside(before, t0, sm.alpha, h);
    transmittance = t0 * sm.transmittance;
    if (transmittance <= 0.0f || transmittance < termination) {
      terminated = true;
      return false;
    }
    return true;
  }

  /// The batch's samples, which are samples k, k + 1, ... of an interval from `from` in steps h.
  bool batch(const SampleBatch& b, double from, std::int64_t k, double h) {
    glm::vec3 c = colour;
    float o = opacity, t = transmittance;
    bool more = true;
    for (int j = 0; j < b.count; ++j) {
      const float a = b.alpha[j];
      if (!(a > 0.0f)) continue;
      const float before = o, t0 = t;
      const float weight = t0 * a;
      c += weight * glm::vec3(b.red[j], b.green[j], b.blue[j]);
      o += weight;
      if (depth == std::numeric_limits<double>::infinity() && before < 0.5f && o >= 0.5f)
        depth = (from + static_cast<double>(k + j) * h) + depthInside(before, t0, a, h);
      t = t0 * (1.0f - a);
      if (t <= 0.0f || t < termination) {
        terminated = true;
        more = false;
        break;
      }
    }
    colour = c;
    opacity = o;
    transmittance = t;
    return more;
  }

private:
  /// Where in its segment of length h a sample of alpha a lifts the opacity from `before`
  /// (transmittance t0 in front of it) to one half.
  static double depthInside(float before, float t0, float a, double h) {
    if (!(a < 1.0f)) return 0.0;
    const double s = h * std::log1p(-(0.5 - static_cast<double>(before)) / static_cast<double>(t0)) / std::log1p(-static_cast<double>(a));
    return std::isfinite(s) ? std::clamp(s, 0.0, h) : 0.0;
  }
};

} // namespace apbr::renderer::cpu
