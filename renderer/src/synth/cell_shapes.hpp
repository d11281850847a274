#pragma once
// The shapes of the scene's objects in their own (body) frame, where the symmetry axis is z:
// the Evans-Fung biconcave red cell and the oblate-ellipsoid platelet, as signed distances in
// micrometres (negative inside).
#include <cmath>
#include <cstddef>
#include <vector>

namespace apbr::renderer::synth {

/// The resting red cell of Evans & Fung, "Improved measurements of the erythrocyte geometry",
/// Microvasc. Res. 4 (1972): thickness h(r) = sqrt(1 - x^2) (C0 + C1 x^2 + C2 x^4), x = r / R.
/// Their mean over many cells: R = 3.91 um, C0 = 0.81 um, C1 = 7.83 um, C2 = -4.39 um, which gives
/// 0.81 um at the centre, about 2.57 um at the rim's crest and a volume of about 94 um^3.
struct EvansFungProfile {
  double radius = 3.91;
  double c0 = 0.81;
  double c1 = 7.83;
  double c2 = -4.39;

  double thickness(double r) const;
  /// Integral of 2 pi r h(r) dr in closed form: pi R^2 (2/3 C0 + 4/15 C1 + 16/105 C2).
  double volume() const;
  double maxThickness() const;
};

/// Signed distance to an axisymmetric profile, tabulated once over (r, |z|) and read with
/// bilinear interpolation: the exact distance to the biconcave surface has no closed form, and a
/// table read costs about what the field's per-voxel budget allows. Beyond `margin` outside the
/// shape the table answers `margin` (the caller treats that as "far").
class ProfileDistanceTable {
public:
  ProfileDistanceTable(const EvansFungProfile& profile, double margin);
  float distance(float r, float absZ) const {
    const float u = r * inverseCellR_;
    const float v = absZ * inverseCellZ_;
    if (!(u < lastR_) || !(v < lastZ_)) return margin_;
    const int i = static_cast<int>(u);
    const int j = static_cast<int>(v);
    const float fu = u - static_cast<float>(i);
    const float fv = v - static_cast<float>(j);
    const float* row0 = &values_[static_cast<std::size_t>(j) * nodesR_ + static_cast<std::size_t>(i)];
    const float* row1 = row0 + nodesR_;
    const float a = row0[0] + fu * (row0[1] - row0[0]);
    const float b = row1[0] + fu * (row1[1] - row1[0]);
    return a + fv * (b - a);
  }
  float margin() const { return margin_; }

private:
  std::size_t nodesR_ = 0;
  std::size_t nodesZ_ = 0;
  float inverseCellR_ = 0.0f;
  float inverseCellZ_ = 0.0f;
  float lastR_ = 0.0f; // nodes - 1: the last cell's far edge in cell units
  float lastZ_ = 0.0f;
  float margin_ = 0.0f;
  std::vector<float> values_; // nodesZ_ rows of nodesR_, r fastest
};

/// Approximate signed distance to the ellipsoid with semi-axes (a, a, c) about z, from Quilez's
/// bound k0 (k0 - 1) / k1 (k0 = |p / radii|, k1 = |p / radii^2|): exact on the surface, smooth,
/// and within a few per cent of the true distance in the thin band the occupancy uses.
inline float ellipsoidDistance(float r, float z, float a, float c) {
  const float k0 = std::sqrt((r / a) * (r / a) + (z / c) * (z / c));
  const float k1 = std::sqrt((r / (a * a)) * (r / (a * a)) + (z / (c * c)) * (z / (c * c)));
  if (k1 < 1e-6f) return -c; // the centre: the nearest surface point is a pole
  return k0 * (k0 - 1.0f) / k1;
}

} // namespace apbr::renderer::synth
