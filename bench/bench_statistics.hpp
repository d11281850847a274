#pragma once
// What the benchmark programs share to report frame times.
#include <algorithm>
#include <cmath>
#include <cstddef>
#include <vector>

namespace apbr::bench {

/// The p-quantile (0 <= p <= 1) by linear interpolation between closest ranks; NaN when empty.
inline double percentile(std::vector<double> v, double p) {
  if (v.empty()) return NAN;
  std::sort(v.begin(), v.end());
  const double index = std::clamp(p, 0.0, 1.0) * double(v.size() - 1);
  const auto i = static_cast<std::size_t>(index);
  return i + 1 < v.size() ? v[i] + (index - double(i)) * (v[i + 1] - v[i]) : v.back();
}

} // namespace apbr::bench
