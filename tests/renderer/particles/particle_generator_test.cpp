// The CPU particle generator: counts against the integral of rho (DESIGN.md eq. 5), thinning,
// caps, determinism and thread independence, the Poisson sampler and the particle encoding.
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/particles.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "lod_scene.hpp"
#include "particles/cell_sampler.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <functional>
#include <limits>
#include <numbers>
#include <vector>

using namespace apbr::renderer;

namespace {

DatasetInfo gridInfo(Index3 dims, std::int64_t brickSize, glm::dvec3 spacing = glm::dvec3(1.0)) {
  DatasetInfo info;
  info.name = "particles";
  info.grid.dims = dims;
  info.grid.spacing = spacing;
  info.fields = {FieldInfo{"f", ScalarType::Float32, 0.0, 1.0, std::nullopt, ""}};
  info.brickSize = brickSize;
  return info;
}

void fill(MemoryDataset& ds, const std::function<double(std::int64_t, std::int64_t, std::int64_t)>& f) {
  const Index3 d = ds.info().grid.dims;
  for (std::int64_t z = 0; z < d[2]; ++z)
    for (std::int64_t y = 0; y < d[1]; ++y)
      for (std::int64_t x = 0; x < d[0]; ++x) ds.set(0, 0, {x, y, z}, f(x, y, z));
  ds.updateValueRanges();
}

/// Constant opacity `alpha` per dtRef over [0, 1], colour ramp.
FieldLayer constantLayer(double alpha, double dtRef = 1.0) {
  return FieldLayer{0, TransferFunction({{0.0, {0.0, 0.0, 1.0}}, {1.0, {1.0, 0.0, 0.0}}}, {{0.0, alpha}, {1.0, alpha}}, dtRef)};
}

struct Scene {
  MemoryDataset dataset;
  BrickCache cache;
  std::vector<FieldLayer> layers;
  Scene(DatasetInfo info, std::vector<FieldLayer> l) : dataset(std::move(info)), cache(dataset, 256 << 20), layers(std::move(l)) {}
  ParticleSet generate(const ParticleGenerationSettings& s, int ensemble = 0) {
    const BrickOccupancy occupancy(dataset, 0, layers);
    return generateParticles(cache, 0, layers, occupancy, ensemble, s);
  }
};

double sigmaOf(double alpha, double dtRef = 1.0) { return -std::log1p(-alpha) / dtRef; }

bool identical(const ParticleSet& a, const ParticleSet& b) {
  if (a.particles.size() != b.particles.size() || a.layerBegin != b.layerBegin) return false;
  for (std::size_t i = 0; i < a.particles.size(); ++i)
    if (a.particles[i].position != b.particles[i].position || a.particles[i].attributes != b.particles[i].attributes) return false;
  return true;
}

} // namespace

TEST(ParticleGenerator, CountOfAConstantFieldIsPoissonWithTheIntegralOfRho) {
  // Non-unit spacing: the mean must use the real cell volume (0.5 * 1 * 2 = 1 here, times 4096
  // cells), not a unit cell.
  Scene scene(gridInfo({16, 16, 16}, 8, {0.5, 1.0, 2.0}), {constantLayer(0.3)});
  fill(scene.dataset, [](auto, auto, auto) { return 0.5; });
  ParticleGenerationSettings s;
  s.radius = 0.5;
  const ParticleSet set = scene.generate(s);
  const double mean = expectedParticleCount(sigmaOf(0.3), 16.0 * 16.0 * 16.0 * 1.0, s.radius);
  EXPECT_NEAR(double(set.particles.size()), mean, 5.0 * std::sqrt(mean)) << "Poisson: 5 standard deviations";
  EXPECT_EQ(set.cappedCells, 0);
  EXPECT_FALSE(set.capReached);
  ASSERT_EQ(set.layerBegin.size(), 2u);
  EXPECT_EQ(set.layerBegin[1], std::int64_t(set.particles.size()));
}

TEST(ParticleGenerator, PositionsAreUniformOverTheVolumeBox) {
  Scene scene(gridInfo({12, 10, 8}, 4, {1.0, 2.0, 0.5}), {constantLayer(0.5)});
  fill(scene.dataset, [](auto, auto, auto) { return 0.5; });
  ParticleGenerationSettings s;
  s.radius = 0.4;
  const ParticleSet set = scene.generate(s);
  ASSERT_GT(set.particles.size(), 1000u);
  glm::dvec3 lo, hi;
  scene.dataset.info().grid.worldBounds(lo, hi);
  glm::dvec3 sum(0.0);
  for (const Particle& p : set.particles) {
    for (int a = 0; a < 3; ++a) {
      ASSERT_GE(p.position[a], lo[a] - 1e-4);
      ASSERT_LE(p.position[a], hi[a] + 1e-4);
    }
    sum += glm::dvec3(p.position);
  }
  // Uniform on [lo, hi]: the mean's standard error is (hi - lo) / sqrt(12 n).
  const double n = double(set.particles.size());
  for (int a = 0; a < 3; ++a)
    EXPECT_NEAR(sum[a] / n, 0.5 * (lo[a] + hi[a]), 5.0 * (hi[a] - lo[a]) / std::sqrt(12.0 * n)) << "axis " << a;
}

TEST(ParticleGenerator, ThinningFollowsAnInhomogeneousDensity) {
  // Value = x / 15 along x, alpha = 0.8 value: the majorant per cell is loose by up to one
  // voxel's worth of alpha, so thinning does real work. Expected count: the integral of
  // sigma(s(x)) over the box, s clamped to the edge voxels beyond the outer centres.
  constexpr int n = 16;
  DatasetInfo info = gridInfo({n, 6, 6}, 8);
  Scene scene(info, {FieldLayer{0, TransferFunction({{0.0, glm::dvec3(1.0)}}, {{0.0, 0.0}, {1.0, 0.8}}, 1.0)}});
  fill(scene.dataset, [](std::int64_t x, auto, auto) { return double(x) / (n - 1); });
  ParticleGenerationSettings s;
  s.radius = 0.3;
  double integral = 0.0, lowHalf = 0.0;
  constexpr int steps = 100000;
  for (int i = 0; i < steps; ++i) {
    const double x = -0.5 + (i + 0.5) * double(n) / steps;
    const double v = std::clamp(x, 0.0, double(n - 1)) / (n - 1);
    const double w = sigmaOf(0.8 * v) * double(n) / steps * 36.0;
    integral += w;
    if (x < 0.5 * (n - 1)) lowHalf += w;
  }
  const double expected = expectedParticleCount(1.0, integral, s.radius);
  const double expectedLow = expectedParticleCount(1.0, lowHalf, s.radius);
  const ParticleSet set = scene.generate(s);
  EXPECT_NEAR(double(set.particles.size()), expected, 5.0 * std::sqrt(expected));
  const auto low = std::count_if(set.particles.begin(), set.particles.end(),
                                 [](const Particle& p) { return p.position.x < 0.5f * (n - 1); });
  EXPECT_NEAR(double(low), expectedLow, 5.0 * std::sqrt(expectedLow)) << "the density's shape, not only its total";
  EXPECT_GT(set.candidates, std::int64_t(set.particles.size())) << "thinning rejected candidates";
}

TEST(ParticleGenerator, TheSetDoesNotDependOnTheThreadCount) {
  Scene scene(gridInfo({20, 18, 17}, 4), {constantLayer(0.2)});
  fill(scene.dataset, [](auto x, auto y, auto z) { return double((x * 7 + y * 3 + z) % 11) / 10.0; });
  ParticleGenerationSettings s;
  s.radius = 0.5;
  s.threads = 1;
  const ParticleSet one = scene.generate(s);
  s.threads = 3;
  const ParticleSet three = scene.generate(s);
  s.threads = 8;
  const ParticleSet eight = scene.generate(s);
  ASSERT_GT(one.particles.size(), 100u);
  EXPECT_TRUE(identical(one, three));
  EXPECT_TRUE(identical(one, eight));
}

TEST(ParticleGenerator, SeedAndEnsembleChangeTheSetAndNothingElseDoes) {
  Scene scene(gridInfo({10, 10, 10}, 8), {constantLayer(0.4)});
  fill(scene.dataset, [](auto, auto, auto) { return 0.5; });
  ParticleGenerationSettings s;
  s.radius = 0.5;
  const ParticleSet a = scene.generate(s, 0);
  EXPECT_TRUE(identical(a, scene.generate(s, 0)));
  EXPECT_FALSE(identical(a, scene.generate(s, 1)));
  s.seed = 2;
  EXPECT_FALSE(identical(a, scene.generate(s, 0)));
}

TEST(ParticleGenerator, AlphaZeroEverywhereMakesNoParticles) {
  Scene scene(gridInfo({8, 8, 8}, 4), {constantLayer(0.0)});
  fill(scene.dataset, [](auto, auto, auto) { return 0.5; });
  ParticleGenerationSettings s;
  s.radius = 0.2;
  const ParticleSet set = scene.generate(s);
  EXPECT_TRUE(set.particles.empty());
  EXPECT_EQ(set.candidates, 0);
}

TEST(ParticleGenerator, AlphaOneIsCappedPerCellAndCounted) {
  Scene scene(gridInfo({6, 6, 6}, 4), {constantLayer(1.0)});
  fill(scene.dataset, [](auto, auto, auto) { return 0.5; });
  ParticleGenerationSettings s;
  s.radius = 0.1; // about 440 candidates per cell: PTRS, every one kept (sigma = sigma_max)
  s.maxPerCell = 8;
  const ParticleSet set = scene.generate(s);
  EXPECT_EQ(set.particles.size(), 216u * 8u);
  EXPECT_EQ(set.cappedCells, 216);
  for (const Particle& p : set.particles)
    for (int a = 0; a < 3; ++a) ASSERT_TRUE(std::isfinite(p.position[a]));
}

TEST(ParticleGenerator, TheSetCapKeepsThePrefixOfTheFullSet) {
  Scene scene(gridInfo({16, 16, 16}, 4), {constantLayer(0.3), constantLayer(0.6)});
  fill(scene.dataset, [](auto, auto, auto) { return 0.5; });
  ParticleGenerationSettings s;
  s.radius = 0.5;
  s.threads = 3;
  const ParticleSet full = scene.generate(s);
  s.maxParticles = full.layerBegin[1] / 2; // inside the first layer
  const ParticleSet capped = scene.generate(s);
  EXPECT_FALSE(full.capReached);
  EXPECT_TRUE(capped.capReached);
  ASSERT_EQ(capped.particles.size(), std::size_t(s.maxParticles));
  for (std::size_t i = 0; i < capped.particles.size(); ++i)
    ASSERT_EQ(capped.particles[i].position, full.particles[i].position) << i;
  EXPECT_EQ(capped.layerBegin[1], s.maxParticles) << "the second layer lies past the cap";
}

TEST(ParticleGenerator, LayersAreContiguousAndAddUp) {
  Scene scene(gridInfo({12, 12, 12}, 4), {constantLayer(0.2), constantLayer(0.5)});
  fill(scene.dataset, [](auto, auto, auto) { return 0.5; });
  ParticleGenerationSettings s;
  s.radius = 0.5;
  const ParticleSet set = scene.generate(s);
  ASSERT_EQ(set.layerBegin.size(), 3u);
  const double v = 12.0 * 12.0 * 12.0;
  const double m0 = expectedParticleCount(sigmaOf(0.2), v, s.radius), m1 = expectedParticleCount(sigmaOf(0.5), v, s.radius);
  EXPECT_NEAR(double(set.layerBegin[1]), m0, 5.0 * std::sqrt(m0));
  EXPECT_NEAR(double(set.layerBegin[2] - set.layerBegin[1]), m1, 5.0 * std::sqrt(m1));
}

TEST(ParticleGenerator, MissingVoxelsMakeNoParticlesAndThinTheCoastline) {
  // x < 8 missing (NaN), x >= 8 constant. Cells x <= 6 interpolate only NaN voxels; the cells at
  // the coastline lose density in proportion to the valid corners' weight.
  Scene scene(gridInfo({16, 8, 8}, 8), {constantLayer(0.5)});
  fill(scene.dataset, [](std::int64_t x, auto, auto) { return x < 8 ? std::numeric_limits<double>::quiet_NaN() : 0.5; });
  ParticleGenerationSettings s;
  s.radius = 0.4;
  const ParticleSet set = scene.generate(s);
  for (const Particle& p : set.particles) ASSERT_GT(p.position.x, 7.0f - 1e-4f);
  // Expected: full density for x in [8, 15.5]; in [7, 8] the weight rises linearly from 0 to 1
  // (interpolation between voxel 7 (missing) and 8), so half a cell's worth.
  const double mean = expectedParticleCount(sigmaOf(0.5), (7.5 + 0.5) * 64.0, s.radius);
  EXPECT_NEAR(double(set.particles.size()), mean, 5.0 * std::sqrt(mean));
}

TEST(ParticleGenerator, AOneVoxelGridIsItsOwnCell) {
  Scene scene(gridInfo({1, 1, 1}, 4, {2.0, 2.0, 2.0}), {constantLayer(0.5)});
  fill(scene.dataset, [](auto, auto, auto) { return 0.5; });
  ParticleGenerationSettings s;
  s.radius = 0.5;
  std::int64_t total = 0;
  constexpr int sets = 50;
  for (int e = 0; e < sets; ++e) {
    const ParticleSet set = scene.generate(s, e);
    for (const Particle& p : set.particles)
      for (int a = 0; a < 3; ++a) ASSERT_TRUE(p.position[a] >= -1.0f && p.position[a] <= 1.0f);
    total += std::int64_t(set.particles.size());
  }
  const double mean = sets * expectedParticleCount(sigmaOf(0.5), 8.0, s.radius);
  EXPECT_NEAR(double(total), mean, 5.0 * std::sqrt(mean));
}

TEST(ParticleGenerator, ParticlesCarryTheScalarAndTheGradientNormal) {
  // A ramp along y: the normal is +-y, the scalar the interpolated ramp.
  Scene scene(gridInfo({8, 8, 8}, 8), {constantLayer(0.5)});
  fill(scene.dataset, [](auto, std::int64_t y, auto) { return double(y) / 7.0; });
  ParticleGenerationSettings s;
  s.radius = 0.5;
  const ParticleSet set = scene.generate(s);
  ASSERT_GT(set.particles.size(), 100u);
  const ScalarQuantisation& q = set.quantisation[0];
  for (const Particle& p : set.particles) {
    const float expected = std::clamp(p.position.y, 0.0f, 7.0f) / 7.0f;
    ASSERT_NEAR(q.decode(particleScalarCode(p.attributes)), expected, 1e-4f);
    const auto n = particleNormal(p.attributes);
    ASSERT_TRUE(n.has_value());
    ASSERT_GT(std::abs(n->y), 0.999f);
  }
}

TEST(ParticleEncoding, OctahedralNormalsAreWithinOneDegreeAndNoNormalIsKept) {
  float worst = 1.0f;
  for (int i = 0; i < 5000; ++i) {
    // A deterministic spiral over the sphere.
    const float z = 1.0f - 2.0f * (float(i) + 0.5f) / 5000.0f;
    const float phi = float(i) * 2.39996323f;
    const glm::vec3 n(std::sqrt(1.0f - z * z) * std::cos(phi), std::sqrt(1.0f - z * z) * std::sin(phi), z);
    const auto decoded = particleNormal(packParticleAttributes(1234u, n));
    ASSERT_TRUE(decoded.has_value());
    worst = std::min(worst, glm::dot(*decoded, n));
    ASSERT_EQ(particleScalarCode(packParticleAttributes(1234u, n)), 1234u);
  }
  EXPECT_GT(worst, std::cos(1.0f * std::numbers::pi_v<float> / 180.0f));
  EXPECT_FALSE(particleNormal(packParticleAttributes(7u, std::nullopt)).has_value());
  EXPECT_EQ(particleScalarCode(packParticleAttributes(7u, std::nullopt)), 7u);
}

TEST(ParticleEncoding, ScalarQuantisationIsExactForEightBitValues) {
  ScalarQuantisation q{0.0f, 65535.0f / 255.0f};
  for (int v = 0; v <= 255; ++v) ASSERT_NEAR(q.decode(q.encode(float(v))), float(v), 1e-3f);
  EXPECT_EQ(q.encode(-5.0f), 0u);
  EXPECT_EQ(q.encode(300.0f), 65535u);
}

TEST(PoissonSampler, MeanAndVarianceMatchAcrossInversionAndPtrs) {
  for (float mean : {0.05f, 0.7f, 4.0f, 9.9f, 10.0f, 31.0f, 250.0f, 5000.0f}) {
    constexpr int draws = 40000;
    double sum = 0.0, sumSq = 0.0;
    for (int i = 0; i < draws; ++i) {
      RandomStream rng(hashKey(std::uint32_t(i), 17u, std::uint32_t(mean * 100.0f), 3u));
      const double k = particles::poissonCount(mean, rng);
      sum += k;
      sumSq += k * k;
    }
    const double m = sum / draws, var = sumSq / draws - m * m;
    // Standard error of the mean sqrt(mean / n); of the variance about mean sqrt(2 / n) (plus
    // the fourth-cumulant term, mean / n, that matters for small means).
    EXPECT_NEAR(m, mean, 5.0 * std::sqrt(mean / draws)) << "mean " << mean;
    EXPECT_NEAR(var, mean, 5.0 * std::sqrt((2.0 * mean * mean + mean) / draws)) << "mean " << mean;
  }
}

TEST(PoissonSampler, SmallCountsHaveThePoissonProbabilities) {
  // P(0) and P(1) at mean 12 (PTRS) and 3 (inversion) against exp(-m) and m exp(-m).
  for (float mean : {3.0f, 12.0f}) {
    constexpr int draws = 200000;
    int zero = 0, atMean = 0;
    const int mode = int(mean);
    for (int i = 0; i < draws; ++i) {
      RandomStream rng(hashKey(std::uint32_t(i), 99u, 5u, 7u));
      const auto k = particles::poissonCount(mean, rng);
      zero += k == 0 ? 1 : 0;
      atMean += int(k) == mode ? 1 : 0;
    }
    const double p0 = std::exp(-double(mean));
    const double pm = std::exp(-double(mean) + mode * std::log(double(mean)) - std::lgamma(mode + 1.0));
    EXPECT_NEAR(zero, draws * p0, 5.0 * std::sqrt(draws * p0) + 1.0) << mean;
    EXPECT_NEAR(atMean, draws * pm, 5.0 * std::sqrt(draws * pm * (1 - pm))) << mean;
  }
}

TEST(PoissonSampler, TabledInversionCountIsTheSearchsCountForEveryUniform) {
  // The table of cumulative sums must give the sequential search's k to the bit: at every
  // uniform of a fine grid and at each tabled sum and its neighbours (where a search step flips),
  // for means whose counts stay in the table and those (up to kPtrsMinMean) that pass it.
  for (float mean : {1e-6f, 0.05f, 0.48f, 1.0f, 2.5f, 4.0f, 7.3f, 9.99f}) {
    const particles::PoissonSampler sampler(mean);
    std::vector<float> uniforms;
    for (std::uint32_t i = 0; i < (1u << 24); i += 97) uniforms.push_back(static_cast<float>(i) * 0x1.0p-24f);
    float p = std::exp(-mean), cumulative = p;
    for (int k = 1; k < 40; ++k) {
      for (float u : {cumulative, std::nextafter(cumulative, 0.0f), std::nextafter(cumulative, 1.0f)}) {
        if (u < 1.0f) uniforms.push_back(u);
      }
      p *= mean / static_cast<float>(k);
      cumulative += p;
    }
    std::uint32_t largest = 0;
    for (float u : uniforms) {
      ASSERT_EQ(sampler.inversionCount(u), sampler.inversionCountBySearch(u)) << "mean " << mean << " u " << u;
      largest = std::max(largest, sampler.inversionCount(u));
    }
    if (mean > 2.0f) {
      EXPECT_GT(largest, 8u) << "the search past the table was not reached at mean " << mean;
    }
  }
}

TEST(ParticleGenerator, BadSettingsAreRequestErrors) {
  Scene scene(gridInfo({4, 4, 4}, 4), {constantLayer(0.5)});
  fill(scene.dataset, [](auto, auto, auto) { return 0.5; });
  ParticleGenerationSettings s;
  s.radius = 0.0;
  EXPECT_THROW(scene.generate(s), RequestError);
  s.radius = 1.0;
  s.maxPerCell = 0;
  EXPECT_THROW(scene.generate(s), RequestError);
  s.maxPerCell = 4;
  EXPECT_THROW(scene.generate(s, -1), RequestError);
}

namespace {

/// Set `ensemble` made the plain way: every occupied brick's padded voxels, then each of its
/// cells on its own (its range from its 27 voxels, generateCell), one thread.
ParticleSet cellByCellSet(Scene& scene, const particles::GenerationPlan& plan, int ensemble, std::uint32_t seed) {
  ParticleSet set;
  std::vector<float> padded(plan.paddedVoxels());
  for (std::size_t l = 0; l < plan.layers.size(); ++l) {
    const particles::LayerPlan& layer = plan.layers[l];
    set.layerBegin.push_back(std::int64_t(set.particles.size()));
    set.quantisation.push_back(layer.quantisation);
    for (const Index3& brick : layer.bricks) {
      particles::loadPaddedBrick(scene.cache, 0, plan, layer, brick, padded.data());
      const Index3 begin = plan.brickGrid.voxelBegin(brick), end = plan.brickGrid.voxelEnd(brick);
      const particles::PaddedBrickView view{
          padded.data(),
          {begin[0] - particles::kPadding, begin[1] - particles::kPadding, begin[2] - particles::kPadding},
          plan.paddedEdge()};
      auto emit = [&](const glm::vec3& p, float value) {
        glm::vec3 n;
        const bool hasNormal = particles::worldNormalAt(view, p, value, plan.dims, plan.gradientToWorld, n);
        set.particles.push_back(
            {glm::vec3(plan.worldFromIndex * glm::vec4(p, 1.0f)),
             packParticleAttributes(layer.quantisation.encode(value), hasNormal ? std::optional(n) : std::nullopt)});
      };
      for (std::int64_t z = begin[2]; z < end[2]; ++z)
        for (std::int64_t y = begin[1]; y < end[1]; ++y)
          for (std::int64_t x = begin[0]; x < end[0]; ++x) {
            const particles::CellCounts c = particles::generateCell(view, {x, y, z}, plan, layer, std::uint32_t(l),
                                                                    std::uint32_t(ensemble), seed, emit);
            set.candidates += c.candidates;
            set.cappedCells += c.capped ? 1 : 0;
          }
    }
  }
  set.layerBegin.push_back(std::int64_t(set.particles.size()));
  return set;
}

} // namespace

TEST(ParticleGenerator, TheBrickPassMakesTheSetsOfTheCellByCellSampler) {
  // Bricks of 5 on a 23 x 17 x 12 grid (partial bricks at every far face), a field with missing
  // voxels, sharp steps and a TF that is zero on part of the range, two layers on one field:
  // the whole-brick cell ranges, the majorants found once for all sets and the sets drawn in one
  // pass must give every set particle for particle what the cell-by-cell sampler gives.
  // With missing voxels (the scalar normals) and without (the SIMD normals).
  for (const bool missing : {true, false}) {
    SCOPED_TRACE(missing ? "missing voxels" : "no missing voxels");
    Scene scene(gridInfo({23, 17, 12}, 5, {1.0, 0.7, 1.3}),
                {FieldLayer{0, TransferFunction({{0.0, {0.0, 0.0, 1.0}}, {1.0, {1.0, 0.0, 0.0}}},
                                                {{0.0, 0.0}, {0.35, 0.0}, {0.6, 0.5}, {1.0, 0.9}}, 1.0)},
                 FieldLayer{0, TransferFunction({{0.0, glm::dvec3(1.0)}}, {{0.0, 0.2}, {0.5, 0.0}, {1.0, 0.0}}, 2.0)}});
    fill(scene.dataset, [missing](std::int64_t x, std::int64_t y, std::int64_t z) {
      if (missing && (x * 5 + y * 3 + z * 7) % 29 == 0) return std::numeric_limits<double>::quiet_NaN();
      return double((x * 13 + y * 7 + z * 3) % 17) / 16.0 * (x > 15 ? 0.3 : 1.0) + 0.01 * double(y);
    });
    const BrickOccupancy occupancy(scene.dataset, 0, scene.layers);
    const particles::GenerationPlan plan =
        particles::makeGenerationPlan(scene.dataset, 0, scene.layers, occupancy, 0.45, 64, std::int64_t{1} << 30);
    constexpr int first = 3, count = 5;
    const std::vector<ParticleSet> sets = particles::generateSets(scene.cache, 0, plan, first, count, 11u, 2);
    ASSERT_EQ(sets.size(), std::size_t(count));
    for (int i = 0; i < count; ++i) {
      SCOPED_TRACE(i);
      const ParticleSet expected = cellByCellSet(scene, plan, first + i, 11u);
      ASSERT_GT(expected.layerBegin[1], 500) << "the first layer draws particles";
      ASSERT_GT(expected.layerBegin[2] - expected.layerBegin[1], 100) << "the second layer draws particles";
      EXPECT_TRUE(identical(sets[std::size_t(i)], expected));
      EXPECT_EQ(sets[std::size_t(i)].candidates, expected.candidates);
      EXPECT_EQ(sets[std::size_t(i)].cappedCells, expected.cappedCells);
      EXPECT_TRUE(identical(particles::generateSet(scene.cache, 0, plan, first + i, 11u, 3), expected));
    }
  }
}

TEST(ParticleGenerator, TheBrickPassMatchesTheCellByCellSamplerAtLargeMeansCapsAndManyBlocks) {
  // Bricks of 16 (4096 cells: several of the generator's cell blocks, and SIMD steps with
  // partial tails), a radius small enough that cells draw their counts by PTRS (means above 10),
  // and a per-cell cap of 3 that many cells reach: the SIMD cell keys, the sampled candidates
  // and the binned thinning test must still give the cell-by-cell sampler's sets bit for bit.
  // Also with a TF that steps down at 0.5 after a ramp up to it, where the values just below the
  // step take the left-hand alpha that tf.alpha(0.5) does not give.
  const std::vector<std::vector<OpacityPoint>> opacities{{{0.0, 0.0}, {0.2, 0.0}, {0.7, 0.8}, {1.0, 0.3}},
                                                         {{0.0, 0.0}, {0.2, 0.0}, {0.5, 0.8}, {0.5, 0.1}, {1.0, 0.3}}};
  for (int run = 0; run < 4; ++run) {
    const bool missing = run % 2 == 1;
    const std::vector<OpacityPoint>& opacity = opacities[std::size_t(run / 2)];
    SCOPED_TRACE(missing ? "missing voxels" : "no missing voxels");
    SCOPED_TRACE(opacity.size() == 5 ? "step TF" : "ramp TF");
    Scene scene(gridInfo({37, 21, 18}, 16, {0.9, 1.1, 1.0}),
                {FieldLayer{0, TransferFunction({{0.0, {0.0, 0.0, 1.0}}, {1.0, {1.0, 0.0, 0.0}}}, opacity, 1.0)}});
    fill(scene.dataset, [missing](std::int64_t x, std::int64_t y, std::int64_t z) {
      if (missing && (x * 3 + y * 5 + z * 11) % 31 == 0) return std::numeric_limits<double>::quiet_NaN();
      return 0.5 + 0.5 * std::sin(0.31 * double(x) + 0.17 * double(y * z % 13)) * std::cos(0.23 * double(z));
    });
    const BrickOccupancy occupancy(scene.dataset, 0, scene.layers);
    const particles::GenerationPlan plan =
        particles::makeGenerationPlan(scene.dataset, 0, scene.layers, occupancy, 0.16, 3, std::int64_t{1} << 30);
    ASSERT_GT(plan.meanScale * -std::log1p(-0.8), 1.5 * particles::kPtrsMinMean) << "cells near the TF's peak use PTRS";
    const std::vector<ParticleSet> sets = particles::generateSets(scene.cache, 0, plan, 0, 3, 5u, 2);
    for (int i = 0; i < 3; ++i) {
      SCOPED_TRACE(i);
      const ParticleSet expected = cellByCellSet(scene, plan, i, 5u);
      ASSERT_GT(expected.cappedCells, 100) << "cells reach the cap";
      EXPECT_TRUE(identical(sets[std::size_t(i)], expected));
      EXPECT_EQ(sets[std::size_t(i)].candidates, expected.candidates);
      EXPECT_EQ(sets[std::size_t(i)].cappedCells, expected.cappedCells);
    }
  }
}

TEST(ParticleGenerator, SetsOfOnePassKeepEachSetsCapAndPrefix) {
  Scene scene(gridInfo({16, 16, 16}, 4), {constantLayer(0.3), constantLayer(0.6)});
  fill(scene.dataset, [](auto x, auto y, auto z) { return double((x + 2 * y + 3 * z) % 9) / 8.0; });
  const BrickOccupancy occupancy(scene.dataset, 0, scene.layers);
  const particles::GenerationPlan full =
      particles::makeGenerationPlan(scene.dataset, 0, scene.layers, occupancy, 0.5, 64, std::int64_t{1} << 30);
  const ParticleSet first = particles::generateSet(scene.cache, 0, full, 0, 1u, 1);
  const particles::GenerationPlan capped =
      particles::makeGenerationPlan(scene.dataset, 0, scene.layers, occupancy, 0.5, 64, first.layerBegin[1] / 2);
  const std::vector<ParticleSet> sets = particles::generateSets(scene.cache, 0, capped, 0, 4, 1u, 3);
  for (int e = 0; e < 4; ++e) {
    SCOPED_TRACE(e);
    const ParticleSet& set = sets[std::size_t(e)];
    EXPECT_TRUE(set.capReached);
    ASSERT_EQ(set.particles.size(), std::size_t(capped.maxParticles));
    EXPECT_TRUE(identical(set, particles::generateSet(scene.cache, 0, capped, e, 1u, 1)));
  }
  EXPECT_THROW((void)particles::generateSets(scene.cache, 0, full, 0, 0, 1u, 1), RequestError);
  EXPECT_THROW((void)particles::generateSets(scene.cache, 0, full, -1, 2, 1u, 1), RequestError);
}

TEST(ParticleGenerator, SixteenSetsOfOnePassHoldTheIntegralOfRhoEachAndTogether) {
  // The density rho = sigma / (pi r^2) of a constant field: each set's count is Poisson with
  // mean N = rho V, so the 16 counts have mean N (standard error sqrt(N / 16)) and, the sets
  // being independent, a sample variance near N: (16 - 1) s^2 / N is chi-square with 15 degrees
  // of freedom, inside [2.5, 40] with probability above 0.999.
  Scene scene(gridInfo({20, 12, 10}, 8, {0.5, 1.0, 1.5}), {constantLayer(0.25)});
  fill(scene.dataset, [](auto, auto, auto) { return 0.5; });
  const BrickOccupancy occupancy(scene.dataset, 0, scene.layers);
  constexpr double radius = 0.6;
  const particles::GenerationPlan plan =
      particles::makeGenerationPlan(scene.dataset, 0, scene.layers, occupancy, radius, 64, std::int64_t{1} << 30);
  const std::vector<ParticleSet> sets = particles::generateSets(scene.cache, 0, plan, 0, 16, 7u, 2);
  const double mean = expectedParticleCount(sigmaOf(0.25), 20.0 * 12.0 * 10.0 * 0.75, radius);
  double sum = 0.0, sumSquares = 0.0;
  for (const ParticleSet& set : sets) {
    sum += double(set.particles.size());
    sumSquares += double(set.particles.size()) * double(set.particles.size());
  }
  const double sampleMean = sum / 16.0, sampleVariance = (sumSquares - 16.0 * sampleMean * sampleMean) / 15.0;
  EXPECT_NEAR(sampleMean, mean, 5.0 * std::sqrt(mean / 16.0));
  EXPECT_GT(15.0 * sampleVariance / mean, 2.5);
  EXPECT_LT(15.0 * sampleVariance / mean, 40.0);
  EXPECT_FALSE(identical(sets[0], sets[1])) << "each set draws from its own stream";
}

namespace {

TEST(ParticleGenerator, ACoarseLevelOverhangingTheBoxKeepsItsParticlesInsideIt) {
  apbr::renderer::test_scenes::OverhangLevels scene;
  ASSERT_GE(scene.store->levelCount(), 3);
  BrickCache& level2 = scene.cache->level(2);
  ASSERT_TRUE(level2.source().info().grid.boxEnd.has_value()) << "level 2 must overhang for the test to mean anything";
  const double radius = 1.0;
  const BrickOccupancy occupancy(level2.source(), 0, scene.layers);
  const particles::GenerationPlan plan =
      particles::makeGenerationPlan(level2.source(), 0, scene.layers, occupancy, radius, 64, std::int64_t{1} << 24);
  const ParticleSet set = particles::generateSet(level2, 0, plan, 0, 9, 2);
  ASSERT_FALSE(set.particles.empty());
  EXPECT_EQ(set.cappedCells, 0);
  glm::dvec3 highest(-1e30);
  for (const Particle& p : set.particles) {
    const glm::dvec3 q(p.position);
    for (int a = 0; a < 3; ++a) {
      EXPECT_GE(q[a], scene.boxLow[a] - 1e-4) << "axis " << a;
      ASSERT_LE(q[a], scene.boxHigh[a] + 1e-4) << "axis " << a << ": a particle past level 0's box";
      highest[a] = std::max(highest[a], q[a]);
    }
  }
  // Clipped, not shrunk: the particles reach to within a level-0 voxel of the box's end.
  const glm::dvec3 spacing = scene.store->info().grid.spacing;
  for (int a = 0; a < 3; ++a) EXPECT_GT(highest[a], scene.boxHigh[a] - spacing[a]) << "axis " << a;
  // The count is rho's integral over level 0's box, not over level 2's larger one (1.30x):
  // Poisson, so within 5 standard deviations.
  const glm::dvec3 extent = scene.boxHigh - scene.boxLow;
  const double expected = expectedParticleCount(scene.layers[0].tf.extinction(200.0), extent.x * extent.y * extent.z, radius);
  const double n = static_cast<double>(set.particles.size());
  EXPECT_NEAR(n, expected, 5.0 * std::sqrt(expected)) << "expected " << expected;
}

} // namespace
