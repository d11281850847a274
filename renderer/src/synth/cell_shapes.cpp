#include "synth/cell_shapes.hpp"

#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <numbers>

namespace apbr::renderer::synth {

double EvansFungProfile::thickness(double r) const {
  const double x2 = (r / radius) * (r / radius);
  if (x2 >= 1.0) return 0.0;
  return std::sqrt(1.0 - x2) * (c0 + c1 * x2 + c2 * x2 * x2);
}

double EvansFungProfile::volume() const {
  return std::numbers::pi * radius * radius * (2.0 / 3.0 * c0 + 4.0 / 15.0 * c1 + 16.0 / 105.0 * c2);
}

double EvansFungProfile::maxThickness() const {
  // The crest lies near r = 0.7 R; a fine scan is exact enough for a bound and runs once per scene.
  double best = 0.0;
  for (int i = 0; i <= 4096; ++i) best = std::max(best, thickness(radius * i / 4096.0));
  return best;
}

namespace {

// Nodes of the table. At R + margin of about 4.5 um this is a 0.024 um grid, a fiftieth of a
// voxel at the default 0.5 um spacing, so interpolation error is far below the occupancy's
// one-voxel transition.
constexpr std::size_t kNodesR = 193;
constexpr std::size_t kNodesZ = 97;
// Segments of the polyline standing in for the profile curve, spaced evenly in the angle b with
// r = R sin b so the rim, where dh/dr is infinite, is sampled as densely as the flat parts.
constexpr std::size_t kProfileSegments = 256;

// Squared distance from p to the segment [a, b], in plain doubles: the table's construction runs
// it about five million times per scene, so it avoids glm's per-call overhead in debug builds.
double segmentDistanceSquared(double px, double py, double ax, double ay, double bx, double by) {
  const double abx = bx - ax;
  const double aby = by - ay;
  const double t = std::clamp(((px - ax) * abx + (py - ay) * aby) / (abx * abx + aby * aby), 0.0, 1.0);
  const double dx = px - (ax + t * abx);
  const double dy = py - (ay + t * aby);
  return dx * dx + dy * dy;
}

} // namespace

ProfileDistanceTable::ProfileDistanceTable(const EvansFungProfile& profile, double margin) {
  APBR_CHECK(margin > 0.0, "the distance table needs a positive margin");
  nodesR_ = kNodesR;
  nodesZ_ = kNodesZ;
  margin_ = static_cast<float>(margin);
  // Two extra cells past the margin, so interpolated values near the table's edge are already
  // >= margin and the switch to the constant "far" answer is invisible.
  const double extentR = profile.radius + margin;
  const double extentZ = 0.5 * profile.maxThickness() + margin;
  const double cellR = extentR / static_cast<double>(kNodesR - 3);
  const double cellZ = extentZ / static_cast<double>(kNodesZ - 3);
  inverseCellR_ = static_cast<float>(1.0 / cellR);
  inverseCellZ_ = static_cast<float>(1.0 / cellZ);
  lastR_ = static_cast<float>(kNodesR - 1);
  lastZ_ = static_cast<float>(kNodesZ - 1);

  // The upper half of the profile, from the dimple's centre to the rim. By the shape's mirror
  // symmetries, the nearest surface point of a query with r >= 0, z >= 0 lies on this half.
  std::vector<double> curveR(kProfileSegments + 1);
  std::vector<double> curveZ(kProfileSegments + 1);
  for (std::size_t k = 0; k <= kProfileSegments; ++k) {
    const double b = 0.5 * std::numbers::pi * static_cast<double>(k) / static_cast<double>(kProfileSegments);
    curveR[k] = profile.radius * std::sin(b);
    curveZ[k] = 0.5 * profile.thickness(curveR[k]);
  }
  curveR.back() = profile.radius;
  curveZ.back() = 0.0;

  values_.resize(nodesR_ * nodesZ_);
  for (std::size_t j = 0; j < nodesZ_; ++j) {
    for (std::size_t i = 0; i < nodesR_; ++i) {
      const double r = static_cast<double>(i) * cellR;
      const double z = static_cast<double>(j) * cellZ;
      double squared = std::numeric_limits<double>::max();
      for (std::size_t k = 0; k < kProfileSegments; ++k)
        squared = std::min(squared, segmentDistanceSquared(r, z, curveR[k], curveZ[k], curveR[k + 1], curveZ[k + 1]));
      const double d = std::sqrt(squared);
      const bool inside = r < profile.radius && z < 0.5 * profile.thickness(r);
      values_[j * nodesR_ + i] = static_cast<float>(inside ? -d : d);
    }
  }
}

} // namespace apbr::renderer::synth
