// The compute-shader particle generator against the CPU one: the same random numbers in the same
// order make (nearly) the same particles, so the sets are compared as one stream: identical
// particles but for the few that float rounding flips, counts and means within what those few
// can change; each must match the integral of rho. Batching the bricks must not change the
// GPU's set.
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/particles.hpp"
#include "gl/opbr_generator.hpp"
#include "gl/scene_buffers.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "lod_scene.hpp"
#include "opbr_test_scenes.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <iostream>
#include <tuple>

namespace apbr::renderer {
namespace {

using namespace opbr_test;

/// A field rising linearly along x from 0 to 1 (voxel centres 0 .. n - 1), second field falling.
Volume rampVolume(std::int64_t n, std::int64_t brickSize) {
  return Volume({n, 10, 9}, brickSize,
                {[n](std::int64_t x, std::int64_t, std::int64_t) { return double(x) / double(n - 1); },
                 [n](std::int64_t x, std::int64_t, std::int64_t) { return 1.0 - double(x) / double(n - 1); }},
                {1.0, 0.8, 1.25});
}

std::vector<FieldLayer> rampLayers() {
  return {FieldLayer{0, TransferFunction({{0.0, {0.0, 0.0, 1.0}}, {1.0, {1.0, 0.0, 0.0}}}, {{0.0, 0.0}, {1.0, 0.6}}, 1.0)},
          FieldLayer{1, TransferFunction({{0.0, {0.0, 1.0, 0.0}}, {1.0, {1.0, 1.0, 1.0}}}, {{0.2, 0.0}, {1.0, 0.3}}, 1.0)}};
}

/// The expected particles of a layer whose field is linear along x (over index [-0.5, n - 0.5],
/// clamped to the edge voxels) and constant across: the integral of sigma / (pi r^2).
double expectedRampCount(const FieldLayer& layer, std::int64_t n, bool rising, double crossSection, double spacingX,
                         double radius) {
  double integral = 0.0;
  constexpr int steps = 200000;
  for (int i = 0; i < steps; ++i) {
    const double x = -0.5 + (i + 0.5) * double(n) / steps;
    const double u = std::clamp(x, 0.0, double(n - 1)) / double(n - 1);
    integral += layer.tf.extinction(rising ? u : 1.0 - u) * double(n) / steps;
  }
  return expectedParticleCount(1.0, integral * spacingX * crossSection, radius);
}

struct GeneratorFixture {
  GpuContext context;
  GpuMemoryAccount account{"opbr-generator-test", std::int64_t{1} << 28};
  Volume volume;
  std::vector<FieldLayer> layers;
  particles::GenerationPlan plan;
  ParticleGenerationSettings settings;

  GeneratorFixture(Volume v, std::vector<FieldLayer> l, double radius) : volume(std::move(v)), layers(std::move(l)) {
    settings.radius = radius;
    const BrickOccupancy occupancy(*volume.data, 0, layers);
    plan = particles::makeGenerationPlan(*volume.data, 0, layers, occupancy, radius, settings.maxPerCell, settings.maxParticles);
  }
  ParticleSet cpu(int ensemble) { return particles::generateSet(*volume.cache, 0, plan, ensemble, settings.seed, 0); }
  /// The GPU set, read back, with `account` deciding how many bricks go in a batch.
  ParticleSet gpu(int ensemble, GpuMemoryAccount& budget, int* batchBricks = nullptr) {
    gl::TransferFunctionBuffers tf(budget, layers);
    tf.bind();
    gl::OpbrGpuGenerator generator(budget);
    gl::ParticleBuffer buffer;
    const gl::SetLayout layout = generator.generate(*volume.cache, 0, plan, ensemble, settings.seed, buffer);
    if (batchBricks) *batchBricks = generator.batchBricks();
    ParticleSet set;
    set.particles.resize(static_cast<std::size_t>(layout.count));
    if (layout.count > 0)
      glGetNamedBufferSubData(buffer.get(), 0, layout.count * std::int64_t(sizeof(Particle)), set.particles.data());
    set.layerBegin = layout.layerBegin;
    set.quantisation = layout.quantisation;
    set.candidates = layout.candidates;
    set.cappedCells = layout.cappedCells;
    set.capReached = layout.capReached;
    return set;
  }
  ParticleSet gpu(int ensemble) { return gpu(ensemble, account); }
};

struct LayerStatistics {
  double count = 0.0;
  glm::dvec3 meanPosition{0.0}, positionVariance{0.0};
  glm::dvec3 meanColour{0.0}, colourVariance{0.0};
};

LayerStatistics statistics(const ParticleSet& set, std::size_t layer, const TransferFunction& tf) {
  LayerStatistics s;
  const auto begin = set.layerBegin[layer], end = set.layerBegin[layer + 1];
  s.count = double(end - begin);
  glm::dvec3 sumP(0.0), sumP2(0.0), sumC(0.0), sumC2(0.0);
  for (auto i = begin; i < end; ++i) {
    const Particle& p = set.particles[static_cast<std::size_t>(i)];
    const glm::dvec3 x(p.position);
    const glm::dvec3 c = tf.colour(set.quantisation[layer].decode(particleScalarCode(p.attributes)));
    sumP += x;
    sumP2 += x * x;
    sumC += c;
    sumC2 += c * c;
  }
  s.meanPosition = sumP / s.count;
  s.positionVariance = sumP2 / s.count - s.meanPosition * s.meanPosition;
  s.meanColour = sumC / s.count;
  s.colourVariance = sumC2 / s.count - s.meanColour * s.meanColour;
  return s;
}

/// Particles of `a` with a twin in `b` (same position within 1e-4, same attributes), in order.
std::size_t twins(const ParticleSet& a, const ParticleSet& b) {
  auto sorted = [](const ParticleSet& s) {
    std::vector<Particle> v = s.particles;
    std::sort(v.begin(), v.end(), [](const Particle& x, const Particle& y) {
      return std::tie(x.position.x, x.position.y, x.position.z) < std::tie(y.position.x, y.position.y, y.position.z);
    });
    return v;
  };
  const std::vector<Particle> sa = sorted(a), sb = sorted(b);
  std::size_t matched = 0, j = 0;
  for (const Particle& p : sa) {
    while (j < sb.size() && sb[j].position.x < p.position.x - 1e-4f) ++j;
    for (std::size_t k = j; k < sb.size() && sb[k].position.x <= p.position.x + 1e-4f; ++k)
      if (glm::length(sb[k].position - p.position) < 1e-4f && (sb[k].attributes >> 16) == (p.attributes >> 16) &&
          std::abs(int(sb[k].attributes & 0xffffu) - int(p.attributes & 0xffffu)) <= 1) {
        ++matched;
        break;
      }
  }
  return matched;
}

TEST(OpbrGenerator, GpuAndCpuSetsAreTheSameUpToFloatRounding) {
  REQUIRE_GPU();
  GeneratorFixture f(rampVolume(24, 8), rampLayers(), 0.25);
  for (int e : {0, 5}) {
    const ParticleSet cpu = f.cpu(e), gpu = f.gpu(e);
    ASSERT_GT(cpu.particles.size(), 5000u);
    const std::size_t matched = twins(cpu, gpu);
    std::cout << "[ measured ] set " << e << ": CPU " << cpu.particles.size() << ", GPU " << gpu.particles.size()
              << " particles, " << matched << " identical\n";
    // A flipped comparison (exp, log and FMA differ in the last bit) changes one cell's draw; it
    // happens for a few particles in a thousand at most.
    EXPECT_GT(double(matched), 0.995 * double(cpu.particles.size()));
    EXPECT_NEAR(double(cpu.candidates), double(gpu.candidates), 1e-3 * double(cpu.candidates));
  }
}

TEST(OpbrGenerator, GpuAndCpuSetsShareTheirStreamAndMatchTheIntegralOfRho) {
  REQUIRE_GPU();
  // Both generators draw from the same stream, so their sets are not independent samples and a
  // bound for independent means could not see a difference. Instead: each set alone against the
  // integral of rho (its count is Poisson), and the two sets against each other as the same set
  // up to float rounding: at most 0.5% of either side without an identical twin, so the counts
  // differ by at most that, and each mean differs by at most the unmatched fractions times the
  // largest spread a particle can add (the box for positions, [0, 1] for colours).
  constexpr std::int64_t n = 24;
  GeneratorFixture f(rampVolume(n, 8), rampLayers(), 0.35);
  const double crossSection = 10.0 * 0.8 * 9.0 * 1.25;
  glm::dvec3 lo, hi;
  f.volume.data->info().grid.worldBounds(lo, hi);
  for (int e = 0; e < 4; ++e) {
    const ParticleSet cpuSet = f.cpu(e), gpuSet = f.gpu(e);
    const double matched = double(twins(cpuSet, gpuSet));
    const double unmatchedCpu = double(cpuSet.particles.size()) - matched;
    const double unmatchedGpu = double(gpuSet.particles.size()) - matched;
    EXPECT_LE(unmatchedCpu, 0.005 * double(cpuSet.particles.size())) << "set " << e;
    EXPECT_LE(unmatchedGpu, 0.005 * double(gpuSet.particles.size())) << "set " << e;
    for (std::size_t l = 0; l < 2; ++l) {
      const double expected = expectedRampCount(f.layers[l], n, l == 0, crossSection, 1.0, 0.35);
      const LayerStatistics c = statistics(cpuSet, l, f.layers[l].tf), g = statistics(gpuSet, l, f.layers[l].tf);
      EXPECT_NEAR(c.count, expected, 5.0 * std::sqrt(expected)) << "CPU layer " << l;
      EXPECT_NEAR(g.count, expected, 5.0 * std::sqrt(expected)) << "GPU layer " << l;
      EXPECT_LE(std::abs(c.count - g.count), std::max(unmatchedCpu, unmatchedGpu)) << "layer " << l;
      const double fraction = unmatchedCpu / c.count + unmatchedGpu / g.count;
      for (int a = 0; a < 3; ++a) {
        EXPECT_LE(std::abs(c.meanPosition[a] - g.meanPosition[a]), fraction * (hi[a] - lo[a]) + 1e-5)
            << "layer " << l << " axis " << a;
        EXPECT_LE(std::abs(c.meanColour[a] - g.meanColour[a]), fraction + 1e-6) << "layer " << l << " channel " << a;
      }
    }
  }
}

TEST(OpbrGenerator, ACoarseLevelOverhangingTheBoxKeepsItsParticlesInsideItLikeTheCpu) {
  test_scenes::OverhangLevels scene;
  BrickCache& level2 = scene.cache->level(2);
  ASSERT_TRUE(level2.source().info().grid.boxEnd.has_value());
  GpuContext context;
  GpuMemoryAccount account("overhang", std::int64_t{1} << 28);
  const double radius = 1.0;
  const BrickOccupancy occupancy(level2.source(), 0, scene.layers);
  const particles::GenerationPlan plan =
      particles::makeGenerationPlan(level2.source(), 0, scene.layers, occupancy, radius, 64, std::int64_t{1} << 24);
  const ParticleSet cpu = particles::generateSet(level2, 0, plan, 0, 9, 2);
  gl::TransferFunctionBuffers tf(account, scene.layers);
  tf.bind();
  gl::OpbrGpuGenerator generator(account);
  gl::ParticleBuffer buffer;
  const gl::SetLayout layout = generator.generate(level2, 0, plan, 0, 9, buffer);
  ParticleSet gpu;
  gpu.particles.resize(static_cast<std::size_t>(layout.count));
  ASSERT_GT(layout.count, 0);
  glGetNamedBufferSubData(buffer.get(), 0, layout.count * std::int64_t(sizeof(Particle)), gpu.particles.data());
  for (const Particle& p : gpu.particles)
    for (int a = 0; a < 3; ++a) {
      ASSERT_GE(double(p.position[a]), scene.boxLow[a] - 1e-4) << "axis " << a;
      ASSERT_LE(double(p.position[a]), scene.boxHigh[a] + 1e-4) << "axis " << a << ": a particle past level 0's box";
    }
  // The same stream as the CPU's, clipped the same: (nearly) the same particles.
  const std::size_t matched = twins(gpu, cpu);
  std::cout << "  overhanging level 2: " << gpu.particles.size() << " GPU particles, " << cpu.particles.size()
            << " CPU, " << matched << " twins\n";
  EXPECT_GT(double(matched), 0.995 * double(cpu.particles.size()));
  EXPECT_NEAR(double(gpu.particles.size()), double(cpu.particles.size()), 0.005 * double(cpu.particles.size()));
}

TEST(OpbrGenerator, BrickBatchesOfAnySizeMakeTheSameSet) {
  REQUIRE_GPU();
  GeneratorFixture f(rampVolume(24, 4), rampLayers(), 0.35);
  int allBricks = 0, fewBricks = 0;
  const ParticleSet all = f.gpu(2, f.account, &allBricks);
  // A budget a few bricks' staging wide: many batches, the particle buffer growing between them.
  GpuMemoryAccount narrow("opbr-narrow", 3 * std::int64_t(all.particles.size()) * 16 + 24000);
  const ParticleSet few = f.gpu(2, narrow, &fewBricks);
  EXPECT_GT(allBricks, 2 * fewBricks) << "the narrow budget takes several batches per layer";
  ASSERT_EQ(all.particles.size(), few.particles.size());
  EXPECT_EQ(all.layerBegin, few.layerBegin);
  for (std::size_t i = 0; i < all.particles.size(); ++i) {
    ASSERT_EQ(all.particles[i].position, few.particles[i].position) << i;
    ASSERT_EQ(all.particles[i].attributes, few.particles[i].attributes) << i;
  }
  EXPECT_EQ(narrow.used(), 0);
}

TEST(OpbrGenerator, TheGpuSetCapKeepsThePrefixAndCapsCellsLikeTheCpu) {
  REQUIRE_GPU();
  GeneratorFixture f(rampVolume(16, 8), rampLayers(), 0.1);
  f.settings.maxPerCell = 12;
  f.settings.maxParticles = 10000;
  const BrickOccupancy occupancy(*f.volume.data, 0, f.layers);
  f.plan = particles::makeGenerationPlan(*f.volume.data, 0, f.layers, occupancy, f.settings.radius, f.settings.maxPerCell,
                                         f.settings.maxParticles);
  const ParticleSet cpu = f.cpu(0), gpu = f.gpu(0);
  EXPECT_TRUE(cpu.capReached);
  EXPECT_TRUE(gpu.capReached);
  ASSERT_EQ(gpu.particles.size(), 10000u);
  // Capped cells are counted over what was generated: whole bricks (CPU) or batches (GPU).
  EXPECT_GT(gpu.cappedCells, 0);
  EXPECT_GT(cpu.cappedCells, 0);
  EXPECT_GT(double(twins(cpu, gpu)), 0.99 * 10000.0);
}

TEST(OpbrGenerator, AnExtremeReferenceStepCapsEveryCellOnTheGpuLikeOnTheCpu) {
  REQUIRE_GPU();
  // dtRef 1e-30 makes the candidate means pass 2^32 (uint() of such a float is undefined: the
  // cells came out empty); 1e-300 is 0 as a float, so the extinction itself is inf and the
  // thinning test must not compare inf with inf. Either way every occupied cell is capped.
  for (const double dtRef : {1e-30, 1e-300}) {
    SCOPED_TRACE(dtRef);
    std::vector<FieldLayer> layers = rampLayers();
    layers.resize(1);
    layers[0].tf = TransferFunction({{0.0, {0.0, 0.0, 1.0}}, {1.0, {1.0, 0.0, 0.0}}}, {{0.0, 0.3}, {1.0, 0.6}}, dtRef);
    GeneratorFixture f(rampVolume(16, 8), layers, 0.25);
    f.settings.maxPerCell = 4;
    const BrickOccupancy occupancy(*f.volume.data, 0, f.layers);
    f.plan = particles::makeGenerationPlan(*f.volume.data, 0, f.layers, occupancy, f.settings.radius,
                                           f.settings.maxPerCell, f.settings.maxParticles);
    const ParticleSet cpu = f.cpu(0), gpu = f.gpu(0);
    const std::int64_t cells = 16 * 10 * 9;
    EXPECT_EQ(cpu.cappedCells, cells);
    EXPECT_EQ(gpu.cappedCells, cells);
    EXPECT_EQ(std::int64_t(gpu.particles.size()), cells * f.settings.maxPerCell);
    EXPECT_EQ(gpu.particles.size(), cpu.particles.size());
  }
}

} // namespace
} // namespace apbr::renderer
