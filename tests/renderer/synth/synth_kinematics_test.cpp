// The scene's motion: Poiseuille advection along +x (periodic), Jeffery tumbling at a rate set by
// the shear, deformation growing towards the wall, platelet margination, and voxels that follow
// the model.
#include "apbr/renderer/synthetic_scene.hpp"
#include "synth_test_util.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numbers>

using namespace apbr::renderer;

namespace {

constexpr double kPi = std::numbers::pi;

double period(const SyntheticScene& scene) {
  return scene.options().spacing * static_cast<double>(scene.options().dims[0]);
}

// Displacement along x between two wrapped positions, taken as the nearest periodic image.
double periodicDelta(double to, double from, double length) {
  double d = std::fmod(to - from, length);
  if (d > 0.5 * length) d -= length;
  if (d <= -0.5 * length) d += length;
  return d;
}

// Angle of the axis' projection on the shear plane, measured from e_r towards -e_x: the Jeffery
// orbit's angle.
double shearPlaneAngle(const SyntheticScene& scene, const SceneObjectState& s) {
  const glm::dvec2 radial = glm::normalize(glm::dvec2(s.centre.y, s.centre.z) - scene.vesselAxis());
  return std::atan2(-s.axis.x, s.axis.y * radial.x + s.axis.z * radial.y);
}

std::vector<SceneObjectState> redCellsByRadius(const SyntheticScene& scene, double step) {
  std::vector<SceneObjectState> cells;
  for (std::size_t i = 0; i < scene.redCellCount(); ++i) cells.push_back(scene.redCell(i, step));
  std::sort(cells.begin(), cells.end(),
            [](const SceneObjectState& a, const SceneObjectState& b) { return a.radialDistance < b.radialDistance; });
  return cells;
}

} // namespace

TEST(SynthKinematics, SpeedProfileIsPoiseuille) {
  const SyntheticScene scene{SynthOptions{}};
  const double axisSpeed = scene.options().flowSpeed * scene.options().spacing;
  const double wall = scene.vesselRadius();
  EXPECT_DOUBLE_EQ(scene.axialSpeed(0.0), axisSpeed);
  EXPECT_DOUBLE_EQ(scene.axialSpeed(0.5 * wall), 0.75 * axisSpeed);
  EXPECT_DOUBLE_EQ(scene.axialSpeed(wall), 0.0);
}

TEST(SynthKinematics, CellsMoveAlongPlusXAtTheirLocalSpeed) {
  const SyntheticScene scene{SynthOptions{}};
  ASSERT_GT(scene.redCellCount(), 100u);
  for (std::size_t i = 0; i < scene.redCellCount(); ++i) {
    const SceneObjectState a = scene.redCell(i, 3.0);
    const SceneObjectState b = scene.redCell(i, 4.0);
    EXPECT_GT(a.axialSpeed, 0.0);
    EXPECT_NEAR(periodicDelta(b.centre.x, a.centre.x, period(scene)), scene.axialSpeed(a.radialDistance), 1e-9);
    EXPECT_EQ(a.centre.y, b.centre.y);
    EXPECT_EQ(a.centre.z, b.centre.z);
  }
}

TEST(SynthKinematics, SpeedDecreasesFromAxisToWall) {
  const SyntheticScene scene{SynthOptions{}};
  const std::vector<SceneObjectState> cells = redCellsByRadius(scene, 0.0);
  for (std::size_t i = 1; i < cells.size(); ++i) EXPECT_LE(cells[i].axialSpeed, cells[i - 1].axialSpeed);
  EXPECT_GT(cells.front().axialSpeed, 1.5 * cells.back().axialSpeed);
}

TEST(SynthKinematics, MotionIsPeriodicAlongTheVessel) {
  const SyntheticScene scene{SynthOptions{}};
  const double start = -0.5 * scene.options().spacing;
  for (double step : {0.0, 7.0, 999.0, 12345.5}) {
    for (std::size_t i = 0; i < scene.redCellCount(); ++i) {
      const double x = scene.redCell(i, step).centre.x;
      EXPECT_GE(x, start);
      EXPECT_LT(x, start + period(scene));
    }
  }
}

TEST(SynthKinematics, TumbleRateIsProportionalToShear) {
  const SyntheticScene scene{SynthOptions{}};
  const std::vector<SceneObjectState> cells = redCellsByRadius(scene, 0.0);
  // Jeffery's mean rate g / (re + 1/re): one ratio for identical cells.
  const double ratio = cells.back().tumbleRate / cells.back().shearRate;
  for (const SceneObjectState& c : cells) {
    EXPECT_NEAR(c.shearRate, 2.0 * scene.axialSpeed(0.0) * c.radialDistance / std::pow(scene.vesselRadius(), 2), 1e-12);
    EXPECT_NEAR(c.tumbleRate, ratio * c.shearRate, 1e-12);
  }
  EXPECT_GT(ratio, 0.2); // re ~ 0.33: 1 / (re + 1/re) ~ 0.27
  EXPECT_LT(ratio, 0.5); // a sphere would give 1/2
}

TEST(SynthKinematics, CellsTumbleWithTheVorticityOnAJefferyOrbit) {
  const SyntheticScene scene{SynthOptions{}};
  for (std::size_t i = 0; i < scene.redCellCount(); i += 7) {
    const SceneObjectState start = scene.redCell(i, 0.0);
    if (start.radialDistance < 1.0) continue; // too little shear to see in a few steps
    const double periodSteps = 2.0 * kPi / start.tumbleRate;
    // The in-plane angle only grows (the vorticity's sense), one full turn per period.
    double turned = 0.0;
    double previous = shearPlaneAngle(scene, start);
    for (int n = 1; n <= 400; ++n) {
      const double angle = shearPlaneAngle(scene, scene.redCell(i, periodSteps * n / 400.0));
      const double delta = std::remainder(angle - previous, 2.0 * kPi);
      EXPECT_GT(delta, 0.0) << "cell " << i << " turned backwards";
      turned += delta;
      previous = angle;
    }
    EXPECT_NEAR(turned, 2.0 * kPi, 1e-6) << "cell " << i;
    const glm::dvec3 back = scene.redCell(i, periodSteps).axis;
    EXPECT_NEAR(glm::length(back - start.axis), 0.0, 1e-9);
  }
}

TEST(SynthKinematics, DeformationGrowsTowardsTheWall) {
  const SyntheticScene scene{SynthOptions{}};
  const std::vector<SceneObjectState> cells = redCellsByRadius(scene, 0.0);
  for (std::size_t i = 0; i < cells.size(); ++i) {
    const double capillary = scene.options().deformability * cells[i].shearRate;
    EXPECT_NEAR(cells[i].deformation, capillary / (1.0 + capillary), 1e-12);
    if (i > 0) {
      EXPECT_GE(cells[i].deformation, cells[i - 1].deformation);
    }
  }
  EXPECT_GT(cells.back().deformation, 0.3);
  EXPECT_LT(cells.front().deformation, 0.1);
  for (std::size_t i = 0; i < scene.plateletCount(); ++i) EXPECT_EQ(scene.platelet(i, 2.0).deformation, 0.0);
}

TEST(SynthKinematics, PlateletsMarginateTowardsTheWall) {
  SynthOptions options;
  options.plateletsPerRedCell = 1.0; // about 200 platelets, for a tighter share
  const SyntheticScene scene(options);
  ASSERT_GT(scene.plateletCount(), 150u);
  const double outer = 2.0 / 3.0 * scene.vesselRadius();
  std::size_t near = 0;
  for (std::size_t i = 0; i < scene.plateletCount(); ++i) near += scene.platelet(i, 0.0).radialDistance > outer;
  // Uniform over the cross-section would put 1 - (2/3)^2 = 0.56 there; the model's margination
  // puts about 0.84. With n ~ 200 the share's standard deviation is under 0.04, so 0.7 separates
  // the two by more than three deviations on each side.
  EXPECT_GT(static_cast<double>(near) / static_cast<double>(scene.plateletCount()), 0.7);
  // Red cells keep a cell-poor layer at the wall: their centres stay a cell radius inside it.
  for (std::size_t i = 0; i < scene.redCellCount(); ++i)
    EXPECT_LT(scene.redCell(i, 0.0).radialDistance, scene.vesselRadius() - 3.9);
}

TEST(SynthKinematics, LoneCellVoxelsFollowTheModel) {
  SynthOptions options;
  options.plateletsPerRedCell = 0.0;
  options.deformability = 0.0; // rigid, so the centroid is the centre at every orientation
  {
    const SyntheticScene probe(options);
    options.haematocrit = 1.2 * probe.redCellVolume() / probe.lumenVolume(); // rounds to one cell
  }
  const SyntheticScene scene(options);
  ASSERT_EQ(scene.redCellCount(), 1u);
  const Index3 d = options.dims;
  const double s = options.spacing;
  const double length = period(scene);
  double previousX = 0.0;
  for (std::int64_t step = 0; step < options.steps; ++step) {
    const std::vector<std::uint8_t> v = apbr::test::readStep(scene, SceneField::RedCells, step);
    // x as an angle around the periodic axis, so a cell crossing the grid's end averages right.
    double cosSum = 0.0, sinSum = 0.0, ySum = 0.0, zSum = 0.0, mass = 0.0;
    for (std::int64_t k = 0; k < d[2]; ++k)
      for (std::int64_t j = 0; j < d[1]; ++j)
        for (std::int64_t i = 0; i < d[0]; ++i) {
          const double w = v[static_cast<std::size_t>((k * d[1] + j) * d[0] + i)];
          if (w == 0.0) continue;
          const double angle = 2.0 * kPi * static_cast<double>(i) / static_cast<double>(d[0]);
          cosSum += w * std::cos(angle);
          sinSum += w * std::sin(angle);
          ySum += w * s * static_cast<double>(j);
          zSum += w * s * static_cast<double>(k);
          mass += w;
        }
    ASSERT_GT(mass, 0.0);
    const double x = s * static_cast<double>(d[0]) * std::atan2(sinSum, cosSum) / (2.0 * kPi);
    const SceneObjectState cell = scene.redCell(0, static_cast<double>(step));
    // A twentieth of a voxel: the sampling error of a smooth shape's centroid is far smaller.
    const double tolerance = 0.05 * s;
    EXPECT_NEAR(periodicDelta(x, cell.centre.x, length), 0.0, tolerance) << "step " << step;
    EXPECT_NEAR(ySum / mass, cell.centre.y, tolerance);
    EXPECT_NEAR(zSum / mass, cell.centre.z, tolerance);
    if (step > 0) {
      EXPECT_NEAR(periodicDelta(x, previousX, length), cell.axialSpeed, 2.0 * tolerance);
    }
    previousX = x;
  }
}
