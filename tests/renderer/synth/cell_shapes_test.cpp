// The object shapes (private synth/cell_shapes.hpp) and the counter-based hash.
#include "synth/cell_shapes.hpp"
#include "synth/counter_hash.hpp"

#include "apbr/renderer/synthetic_scene.hpp"
#include "synth_test_util.hpp"

#include <gtest/gtest.h>

#include <glm/glm.hpp>

#include <cmath>
#include <numbers>

using namespace apbr::renderer;
using namespace apbr::renderer::synth;

namespace {

// Brute-force distance from (r, z) to the profile curve, by dense sampling (independent of the
// table's polyline, which is spaced differently).
double bruteDistance(const EvansFungProfile& p, double r, double z) {
  double best = 1e9;
  for (int k = 0; k <= 20000; ++k) {
    const double b = 0.5 * std::numbers::pi * k / 20000.0;
    const double cr = p.radius * std::sin(b);
    best = std::min(best, std::hypot(r - cr, std::abs(z) - 0.5 * p.thickness(cr)));
  }
  return best;
}

} // namespace

TEST(EvansFungProfile, MatchesThePublishedDimensions) {
  const EvansFungProfile p;
  EXPECT_DOUBLE_EQ(p.thickness(0.0), 0.81);
  EXPECT_EQ(p.thickness(p.radius), 0.0);
  EXPECT_NEAR(p.maxThickness(), 2.57, 0.02); // Evans & Fung: about 2.6 um at the crest
  // The closed form against a midpoint-rule integral of 2 pi r h(r).
  double numeric = 0.0;
  const int n = 100000;
  for (int i = 0; i < n; ++i) {
    const double r = p.radius * (i + 0.5) / n;
    numeric += 2.0 * std::numbers::pi * r * p.thickness(r) * p.radius / n;
  }
  EXPECT_NEAR(p.volume(), numeric, 1e-3);
  EXPECT_NEAR(p.volume(), 94.0, 1.0); // the mean cell volume they report
}

TEST(ProfileDistanceTable, IsTheSignedDistanceToTheProfile) {
  const EvansFungProfile p;
  const double margin = 0.5;
  const ProfileDistanceTable table(p, margin);
  for (double r = 0.0; r <= p.radius + margin; r += 0.173) {
    for (double z = 0.0; z <= 0.5 * p.maxThickness() + margin; z += 0.097) {
      const double exact = bruteDistance(p, r, z);
      const bool inside = r < p.radius && z < 0.5 * p.thickness(r);
      const double got = table.distance(static_cast<float>(r), static_cast<float>(z));
      if (exact >= margin && !inside) {
        EXPECT_GE(got, margin - 0.01) << r << "," << z;
        continue;
      }
      // A 0.024 um grid over a curve sampled at 256 segments: a few thousandths of a um.
      EXPECT_NEAR(got, inside ? -exact : exact, 0.01) << r << "," << z;
    }
  }
  EXPECT_EQ(table.distance(100.0f, 0.0f), static_cast<float>(margin));
}

TEST(EllipsoidDistance, IsExactOnTheAxesAndSignedInside) {
  EXPECT_NEAR(ellipsoidDistance(2.0f, 0.0f, 1.5f, 0.5f), 0.5f, 1e-6f);
  EXPECT_NEAR(ellipsoidDistance(0.0f, 1.0f, 1.5f, 0.5f), 0.5f, 1e-6f);
  EXPECT_NEAR(ellipsoidDistance(1.5f, 0.0f, 1.5f, 0.5f), 0.0f, 1e-6f);
  EXPECT_LT(ellipsoidDistance(0.5f, 0.1f, 1.5f, 0.5f), 0.0f);
  EXPECT_FLOAT_EQ(ellipsoidDistance(0.0f, 0.0f, 1.5f, 0.5f), -0.5f);
}

TEST(CounterHash, IsAPureFunctionOfItsKeyAndUniform) {
  EXPECT_EQ(counterHash(1, 2, Purpose::Radius), counterHash(1, 2, Purpose::Radius));
  EXPECT_NE(counterHash(1, 2, Purpose::Radius), counterHash(2, 2, Purpose::Radius));
  EXPECT_NE(counterHash(1, 2, Purpose::Radius), counterHash(1, 3, Purpose::Radius));
  EXPECT_NE(counterHash(1, 2, Purpose::Radius), counterHash(1, 2, Purpose::Azimuth));
  // Mean and variance of n uniforms: 1/2 and 1/12; four standard errors as the bound
  // (sd of the mean sqrt(1/12 / n) = 0.0029; of the variance about sqrt(1/180 / n) = 0.00075).
  const int n = 10000;
  double sum = 0.0, squares = 0.0;
  for (int i = 0; i < n; ++i) {
    const double u = unitUniform(7, static_cast<std::uint64_t>(i), Purpose::PositionX);
    ASSERT_GE(u, 0.0);
    ASSERT_LT(u, 1.0);
    sum += u;
    squares += u * u;
  }
  const double mean = sum / n;
  EXPECT_NEAR(mean, 0.5, 4 * 0.0029);
  EXPECT_NEAR(squares / n - mean * mean, 1.0 / 12.0, 4 * 0.00075);
}

TEST(RedCellVoxels, OccupancySumsToTheEvansFungVolume) {
  // One rigid cell: the symmetric smoothstep makes the occupancy sum the shape's volume, up to
  // the table's and the sampling's errors (well under 2% for a cell 16 voxels across).
  SynthOptions options;
  options.plateletsPerRedCell = 0.0;
  options.deformability = 0.0;
  {
    const SyntheticScene probe(options);
    options.haematocrit = 1.2 * probe.redCellVolume() / probe.lumenVolume();
  }
  const SyntheticScene scene(options);
  ASSERT_EQ(scene.redCellCount(), 1u);
  const double voxelVolume = std::pow(options.spacing, 3);
  for (std::int64_t step : {0, 5}) {
    double sum = 0.0;
    for (std::uint8_t v : apbr::test::readStep(scene, SceneField::RedCells, step)) sum += v / 255.0;
    EXPECT_NEAR(sum * voxelVolume, scene.redCellVolume(), 0.02 * scene.redCellVolume()) << "step " << step;
  }
}
