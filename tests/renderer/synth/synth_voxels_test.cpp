// The synthetic scene's voxels: deterministic, independent of threads and slab cuts, non-trivial,
// at the asked haematocrit, empty outside the lumen.
#include "apbr/renderer/synthetic_scene.hpp"
#include "synth_test_util.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <numbers>

using namespace apbr::renderer;
using apbr::test::radialDistance;
using apbr::test::readStep;

namespace {

SynthOptions smallOptions() {
  SynthOptions options;
  options.dims = {96, 32, 40}; // unequal y and z, and z not a multiple of the slab sizes used
  options.steps = 3;
  return options;
}

} // namespace

TEST(SynthVoxels, SameSeedGivesSameBytes) {
  const SyntheticScene a(smallOptions());
  const SyntheticScene b(smallOptions());
  for (SceneField field : {SceneField::RedCells, SceneField::Platelets})
    for (std::int64_t step = 0; step < 3; ++step) EXPECT_EQ(readStep(a, field, step), readStep(b, field, step));
}

TEST(SynthVoxels, DifferentSeedGivesDifferentBytes) {
  SynthOptions other = smallOptions();
  other.seed = 2;
  const SyntheticScene a(smallOptions());
  const SyntheticScene b(other);
  EXPECT_NE(readStep(a, SceneField::RedCells, 0), readStep(b, SceneField::RedCells, 0));
  EXPECT_NE(a.redCell(0, 0.0).centre, b.redCell(0, 0.0).centre);
}

TEST(SynthVoxels, BytesDoNotDependOnTheThreadCount) {
  SynthOptions options = smallOptions();
  options.threads = 1;
  const SyntheticScene serial(options);
  for (int threads : {2, 3, 7}) {
    options.threads = threads;
    const SyntheticScene parallel(options);
    for (SceneField field : {SceneField::RedCells, SceneField::Platelets})
      EXPECT_EQ(readStep(serial, field, 1), readStep(parallel, field, 1)) << threads << " threads";
  }
}

TEST(SynthVoxels, BytesDoNotDependOnHowSlabsAreCut) {
  const SyntheticScene scene(smallOptions());
  const std::vector<std::uint8_t> whole = readStep(scene, SceneField::RedCells, 2, 64);
  EXPECT_EQ(readStep(scene, SceneField::RedCells, 2, 7), whole);
  EXPECT_EQ(readStep(scene, SceneField::RedCells, 2, 1), whole);

  // Slabs in reverse order, from one reader.
  const Index3 d = scene.options().dims;
  const std::int64_t slice = d[0] * d[1];
  std::vector<std::uint8_t> reversed(whole.size());
  const auto reader = scene.slabReader(SceneField::RedCells, 2);
  for (std::int64_t z0 = d[2] - 8; z0 >= 0; z0 -= 8)
    reader->readSlab(z0, 8, std::as_writable_bytes(std::span(reversed.data() + z0 * slice, static_cast<std::size_t>(8 * slice))));
  EXPECT_EQ(reversed, whole);
}

TEST(SynthVoxels, FieldsAreSolidInsideAndMostlyEmpty) {
  const SyntheticScene scene{SynthOptions{}};
  for (SceneField field : {SceneField::RedCells, SceneField::Platelets}) {
    const std::vector<std::uint8_t> v = readStep(scene, field, 0);
    const auto full = std::count(v.begin(), v.end(), 255);
    const auto empty = std::count(v.begin(), v.end(), 0);
    const auto between = static_cast<std::int64_t>(v.size()) - full - empty;
    EXPECT_GT(full, 0);
    EXPECT_GT(between, 0) << "no transition band";
    EXPECT_GT(static_cast<double>(empty), 0.5 * static_cast<double>(v.size()));
  }
}

TEST(SynthVoxels, RedCellFractionOfTheLumenMatchesTheHaematocrit) {
  const SyntheticScene scene{SynthOptions{}};
  // At the default 256 x 64 x 64 the placement reaches nearly all of the wanted cells.
  EXPECT_GE(scene.placedHaematocrit(), 0.95 * scene.options().haematocrit);
  EXPECT_LE(scene.placedHaematocrit(), 1.01 * scene.options().haematocrit);

  const Index3 d = scene.options().dims;
  const std::vector<std::uint8_t> v = readStep(scene, SceneField::RedCells, 0);
  double occupied = 0.0;
  std::int64_t lumen = 0;
  for (std::int64_t k = 0; k < d[2]; ++k)
    for (std::int64_t j = 0; j < d[1]; ++j) {
      if (radialDistance(scene, j, k) >= scene.vesselRadius()) continue;
      lumen += d[0];
      for (std::int64_t i = 0; i < d[0]; ++i) occupied += v[static_cast<std::size_t>((k * d[1] + j) * d[0] + i)] / 255.0;
    }
  // The symmetric smoothstep makes the occupancy sum the cells' volume up to discretization and
  // the small overlaps placement allows, both well under 5% here.
  const double fraction = occupied / static_cast<double>(lumen);
  EXPECT_NEAR(fraction, scene.placedHaematocrit(), 0.05 * scene.placedHaematocrit());
}

TEST(SynthVoxels, NothingOutsideTheLumen) {
  SynthOptions options;
  options.dims = {64, 48, 40};
  options.steps = 8;
  const SyntheticScene scene(options);
  const Index3 d = options.dims;
  for (SceneField field : {SceneField::RedCells, SceneField::Platelets}) {
    for (std::int64_t step = 0; step < options.steps; ++step) {
      const std::vector<std::uint8_t> v = readStep(scene, field, step);
      for (std::int64_t k = 0; k < d[2]; ++k)
        for (std::int64_t j = 0; j < d[1]; ++j) {
          if (radialDistance(scene, j, k) < scene.vesselRadius()) continue;
          for (std::int64_t i = 0; i < d[0]; ++i)
            ASSERT_EQ(v[static_cast<std::size_t>((k * d[1] + j) * d[0] + i)], 0)
                << "voxel " << i << "," << j << "," << k << " step " << step;
        }
    }
  }
}

TEST(SynthVoxels, DeformabilityChangesTheRedCells) {
  SynthOptions rigid = smallOptions();
  rigid.deformability = 0.0;
  EXPECT_NE(readStep(SyntheticScene(smallOptions()), SceneField::RedCells, 1),
            readStep(SyntheticScene(rigid), SceneField::RedCells, 1));
}
