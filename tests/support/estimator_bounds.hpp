#pragma once
// Bounds the renderer tests share, each with where it comes from, and the switch that reruns the
// stochastic tests on more seeds (to check that a bound holds beyond the one seed CI runs).
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>

namespace apbr::test {

/// The expected I-PBR estimator against the double-precision reference on volume-only scenes:
/// the same samples composited in float, so only float rounding separates them. Measured 118.9 to
/// 137.5 dB over the GL tests and 100+ dB over the CPU ones (llvmpipe, 2026-12-21); 100 dB is an
/// RMSE of 1e-5, which one pixel off by 1e-3 in a 64 x 64 image already fails.
inline constexpr double kExpectedEstimatorDb = 100.0;

/// How many seeds a stochastic test runs: 1 (its fixed seed) unless APBR_TEST_SEEDS says more.
/// Not set in CI; run locally, e.g. `APBR_TEST_SEEDS=20 test_renderer_stability`, to see that a
/// bound holds on other seeds too (the tests print their worst margin).
inline int seedCount() {
  const char* v = std::getenv("APBR_TEST_SEEDS");
  const int n = v ? std::atoi(v) : 1;
  return n > 1 ? n : 1;
}

/// A deliberate opacity error for checking that the bounds have power: the factor
/// APBR_TEST_OPACITY_SCALE (e.g. 0.99, a 1% error) by which the tests that honour it scale the
/// TF opacity the renderer under test sees, while the reference keeps the true TF. 1 (none)
/// unless set; never set in CI.
inline double opacityScale() {
  const char* v = std::getenv("APBR_TEST_OPACITY_SCALE");
  return v ? std::atof(v) : 1.0;
}

/// The smallest margin (bound / measured, above 1 where the check passed) a test saw over its
/// seeds, printed on destruction with the test's label: the figure the seed runs report.
class WorstMargin {
public:
  explicit WorstMargin(std::string label) : label_(std::move(label)) {}
  WorstMargin(const WorstMargin&) = delete;
  WorstMargin& operator=(const WorstMargin&) = delete;
  ~WorstMargin() {
    if (seen_) std::printf("[ margin ] %s: worst bound/measured %.3g over %d checks\n", label_.c_str(), worst_, seen_);
  }
  /// Records `bound / measured` (a measured 0 counts as an infinite margin).
  void add(double measured, double bound) {
    const double m = measured > 0.0 ? bound / measured : 1e300;
    worst_ = seen_++ == 0 || m < worst_ ? m : worst_;
  }

private:
  std::string label_;
  double worst_ = 0.0;
  int seen_ = 0;
};

} // namespace apbr::test
