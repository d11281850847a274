// O-PBR through the public API (GpuRenderer::render, GpuMethod::Opbr) against closed forms and
// the CPU reference (renderReference). Stochastic results are checked statistically, with bounds
// derived from the variance of the quantity checked or, where the test says so, measured.
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/particles.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "gl/opbr_pass.hpp"
#include "opbr_test_scenes.hpp"

#include <spdlog/sinks/ringbuffer_sink.h>
#include <spdlog/spdlog.h>

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstdlib>
#include <iostream>
#include <limits>
#include <numbers>
#include <optional>

namespace apbr::renderer {
namespace {

using namespace opbr_test;

constexpr double kPi = std::numbers::pi;

/// One GPU renderer over one volume with the O-PBR defaults of the tests.
struct OpbrFixture {
  GpuContext context;
  GpuMemoryAccount account{"opbr-test", std::int64_t{1} << 30};
  std::optional<GpuRenderer> renderer;
  Volume volume;
  std::vector<FieldLayer> layers;
  std::vector<TriangleMesh> meshes;
  Camera camera;
  GpuRenderSettings settings;

  OpbrFixture(Volume v, std::vector<FieldLayer> l) : volume(std::move(v)), layers(std::move(l)) {
    renderer.emplace(context, account);
    camera = volume.framingCamera();
    settings.method = GpuMethod::Opbr;
    settings.base.width = 48;
    settings.base.height = 48;
    settings.ensembles = 16;
  }
  Image render(GpuRenderStats* stats = nullptr) {
    return renderer->render(*volume.cache, 0, layers, meshes, camera, settings, stats);
  }
  Image reference() const { return renderReference(*volume.cache, 0, layers, meshes, camera, settings.base); }
};

/// A slab 24 x 24 x 8 of constant alpha, seen from above by an orthographic camera that sees only
/// its interior (no side faces inside the view, where a particle straddling the face would count).
std::unique_ptr<OpbrFixture> slabFixture(double alpha, double pixelRadius) {
  auto fixture = std::make_unique<OpbrFixture>(Volume({24, 24, 8}, 8, {constant(0.5)}), std::vector{FieldLayer{0, constantTf(alpha)}});
  OpbrFixture& f = *fixture;
  f.camera = Camera{};
  f.camera.projection = Projection::Orthographic;
  f.camera.eye = {0.0, 0.0, 20.0};
  f.camera.target = {0.0, 0.0, 0.0};
  f.camera.orthoHeight = 12.0;
  f.camera.nearPlane = 1.0;
  f.camera.farPlane = 100.0;
  f.settings.base.width = 32;
  f.settings.base.height = 32;
  f.settings.particles.radius = pixelRadius * f.camera.orthoHeight / f.settings.base.height;
  return fixture;
}

/// Sum over pixels of (a - b)^2 per channel, as an RMSE.
double rmse(const Image& a, const Image& b) { return compareImages(a, b).rmse; }

TEST(OpbrPass, ASlabCoversEachPixelWithProbabilityOneMinusExpSigmaL) {
  REQUIRE_GPU();
  // Sub-pixel particles (r = 0.45 px: pi r^2 = 0.64 of a pixel, the Bernoulli footprint) and
  // pixel-covering discs (r = 1.8 px) must both give coverage 1 - exp(-sigma L), L = 8.
  for (double pixelRadius : {0.45, 1.8}) {
    const auto fixture = slabFixture(0.1, pixelRadius);
    OpbrFixture& f = *fixture;
    f.settings.ensembles = 64;
    GpuRenderStats stats;
    const Image image = f.render(&stats);
    const double sigma = -std::log1p(-0.1), coverage = 1.0 - std::exp(-sigma * 8.0);
    // Each pixel is a Bernoulli(coverage) per ensemble; a disc correlates the pixels it covers,
    // so the effective count of independent samples is divided by the disc's area in pixels
    // (at least 1), doubled for the overlap of neighbouring discs.
    const double footprint = 2.0 * std::max(1.0, kPi * pixelRadius * pixelRadius);
    const double samples = double(image.pixelCount()) * f.settings.ensembles / footprint;
    const double alpha = meanChannel(image, 3);
    EXPECT_NEAR(alpha, coverage, 5.0 * std::sqrt(coverage * (1.0 - coverage) / samples)) << "r = " << pixelRadius << " px";
    // A constant field has no gradient: every particle is c (ambient + diffuse) = 0.9 c, alpha 1.
    EXPECT_NEAR(meanChannel(image, 0), 0.9 * 0.8 * alpha, 1e-4);
    EXPECT_NEAR(meanChannel(image, 2), 0.9 * 0.2 * alpha, 1e-4);
    // The reference's homogeneous slab is exact (rule 3): the same closed form.
    EXPECT_NEAR(meanChannel(f.reference(), 3), coverage, 1e-6);
    // Particles: Lr sets of Poisson(sigma V / (pi r^2)), V = 24 * 24 * 8.
    const double expected = f.settings.ensembles * expectedParticleCount(sigma, 24.0 * 24.0 * 8.0, f.settings.particles.radius);
    EXPECT_NEAR(double(stats.particles), expected, 5.0 * std::sqrt(expected));
    EXPECT_EQ(stats.cappedCells, 0);
    if (testing::Test::HasFailure()) writeComparison("opbr_slab_" + std::to_string(pixelRadius), image, f.reference());
  }
}

TEST(OpbrPass, CpuAndGpuGenerationGiveTheSameImage) {
  REQUIRE_GPU();
  // Both generators draw the same random numbers in the same order, so their sets (and images)
  // differ only where float rounding flips a comparison: a handful of particles per set.
  OpbrFixture f(Volume({24, 24, 24}, 8, {gaussian({11.5, 12.0, 11.0}, 5.0)}), {FieldLayer{0, rampTf(0.2, 0.5)}});
  f.settings.ensembles = 4;
  GpuRenderStats gpuStats, cpuStats;
  f.settings.particles.generator = ParticleGenerator::Gpu;
  const Image gpu = f.render(&gpuStats);
  f.settings.particles.generator = ParticleGenerator::Cpu;
  const Image cpu = f.render(&cpuStats);
  ASSERT_GT(cpuStats.particles, 1000);
  EXPECT_NEAR(double(gpuStats.particles), double(cpuStats.particles), 1e-3 * double(cpuStats.particles) + 4.0);
  const ImageDifference d = compareImages(gpu, cpu);
  EXPECT_LT(d.differingPixels, std::int64_t(gpu.pixelCount() / 100)) << "rmse " << d.rmse;
  if (HasFailure()) writeComparison("opbr_cpu_gpu", gpu, cpu);
}

TEST(OpbrPass, ConvergesWithLrToTheReferenceUpToTheFootprintBias) {
  REQUIRE_GPU();
  OpbrFixture f(Volume({32, 32, 32}, 16, {gaussian({15.5, 15.0, 16.0}, 6.0)}), {FieldLayer{0, rampTf(0.15, 0.4)}});
  f.camera.fovYDegrees = 16.0; // the blob fills most of the view
  const Image expected = f.reference();
  f.settings.ensembles = 4;
  const Image four = f.render();
  f.settings.ensembles = 64;
  const Image a = f.render();
  f.settings.seed = 2;
  const Image b = f.render();
  // a and b are independent estimates of one expectation: their difference is noise alone
  // (per-pixel variance 2 v / 64), their mean carries the whole bias plus noise v / 128.
  Image mean = a;
  for (std::size_t i = 0; i < mean.rgba.size(); ++i) mean.rgba[i] = 0.5f * (a.rgba[i] + b.rgba[i]);
  const double e4 = rmse(four, expected), e64 = rmse(a, expected);
  const double noise64 = rmse(a, b) / std::sqrt(2.0);
  const double biasSquared = std::pow(rmse(mean, expected), 2) - 0.5 * noise64 * noise64;
  // Both terms are means over K pixel channels of squares of noise: each has a standard error
  // of about sqrt(2 / K) times its size, which limits how small a bias this can resolve.
  const double resolution = 2.0 * std::sqrt(2.0 / (4.0 * double(a.pixelCount()))) * noise64 * noise64;
  const double bias = std::sqrt(std::max(0.0, biasSquared));
  const double biasBound = std::sqrt(std::max(0.0, biasSquared) + resolution);
  std::cout << "[ measured ] O-PBR RMSE Lr=4 " << e4 << ", Lr=64 " << e64 << " (noise alone " << noise64
            << "); footprint-bias plateau RMSE " << bias << ", below " << biasBound << " (PSNR > "
            << -20.0 * std::log10(biasBound) << " dB) at 2 standard errors; mean alpha " << meanChannel(mean, 3)
            << " vs reference " << meanChannel(expected, 3) << "\n";
  // Noise alone falls 4x from Lr = 4 to 64; a bias would keep e64 above e4 / 4. Measured here
  // (llvmpipe): e4 0.065, e64 0.0175, noise alone 0.0172: the bias is below the resolution,
  // under 0.004 (PSNR > 48 dB). e64 < e4 / 2 leaves room for a bias of 0.028; PSNR >= 32 dB at
  // Lr = 64 (measured 35) is the noise bound with a margin of 1.4x in RMSE.
  EXPECT_LT(e64, 0.5 * e4);
  EXPECT_GT(-20.0 * std::log10(e64), 32.0) << "PSNR at Lr = 64";
  EXPECT_LT(biasBound, 0.5 * e64) << "at Lr = 64 the error is still mostly noise";
  if (HasFailure() || std::getenv("OPBR_WRITE")) writeComparison("opbr_convergence", a, expected);
}

TEST(OpbrPass, TheSameSeedGivesTheSameImageAndAnotherSeedAnother) {
  REQUIRE_GPU();
  OpbrFixture f(Volume({16, 16, 16}, 8, {gaussian({7.5, 7.5, 7.5}, 4.0)}), {FieldLayer{0, rampTf(0.2, 0.6)}});
  f.settings.ensembles = 3;
  for (bool gpu : {true, false}) {
    f.settings.particles.generator = gpu ? ParticleGenerator::Gpu : ParticleGenerator::Cpu;
    f.settings.seed = 1;
    const Image a = f.render();
    f.renderer.emplace(f.context, f.account); // a fresh renderer: nothing cached
    const Image b = f.render();
    f.settings.seed = 2;
    const Image c = f.render();
    EXPECT_EQ(a.rgba, b.rgba) << (gpu ? "GPU" : "CPU") << " generation";
    EXPECT_NE(a.rgba, c.rgba) << (gpu ? "GPU" : "CPU") << " generation";
  }
}

TEST(OpbrPass, AlphaZeroEverywhereDrawsTheBackgroundAndNoParticles) {
  REQUIRE_GPU();
  OpbrFixture f(Volume({8, 8, 8}, 4, {constant(0.5)}), {FieldLayer{0, constantTf(0.0)}});
  f.settings.base.background = {0.1, 0.2, 0.3, 1.0};
  GpuRenderStats stats;
  const Image image = f.render(&stats);
  EXPECT_EQ(stats.particles, 0);
  EXPECT_EQ(stats.particleBytes, 0);
  for (std::size_t p = 0; p < image.pixelCount(); ++p) {
    ASSERT_FLOAT_EQ(image.rgba[4 * p + 0], 0.1f);
    ASSERT_FLOAT_EQ(image.rgba[4 * p + 2], 0.3f);
    ASSERT_TRUE(std::isinf(image.depth[p]));
  }
}

/// Counts the warnings logged while it lives.
struct WarningCounter {
  std::shared_ptr<spdlog::sinks::ringbuffer_sink_mt> sink = std::make_shared<spdlog::sinks::ringbuffer_sink_mt>(64);
  WarningCounter() {
    sink->set_level(spdlog::level::warn);
    spdlog::default_logger()->sinks().push_back(sink);
  }
  ~WarningCounter() {
    auto& sinks = spdlog::default_logger()->sinks();
    sinks.erase(std::remove(sinks.begin(), sinks.end(), sink), sinks.end());
  }
  std::size_t count() const { return sink->last_raw().size(); }
};

TEST(OpbrPass, AlphaOneIsCappedFiniteAndWarnedOncePerRender) {
  REQUIRE_GPU();
  OpbrFixture f(Volume({12, 12, 12}, 4, {constant(0.5)}), {FieldLayer{0, constantTf(1.0)}});
  f.settings.particles.radius = 0.1;
  f.settings.particles.maxPerCell = 6;
  f.settings.ensembles = 2;
  for (bool gpu : {true, false}) {
    f.settings.particles.generator = gpu ? ParticleGenerator::Gpu : ParticleGenerator::Cpu;
    WarningCounter warnings;
    GpuRenderStats stats;
    const Image image = f.render(&stats);
    EXPECT_EQ(stats.cappedCells, 2 * 12 * 12 * 12) << "every cell, in both sets";
    EXPECT_EQ(stats.particles, 2 * 12 * 12 * 12 * 6);
    EXPECT_EQ(warnings.count(), 1u);
    for (float v : image.rgba) ASSERT_TRUE(std::isfinite(v));
    // Six particles of r = 0.1 per unit cell cover a ray through 12 cells with probability
    // 1 - exp(-12 * 6 * pi 0.01) = 0.90, so the centre of the image is mostly covered.
    const std::size_t centre = (24 * 48 + 24) * 4 + 3;
    EXPECT_GT(image.rgba[centre], 0.5f);
  }
  f.settings.particles.maxParticles = 1000;
  WarningCounter warnings;
  GpuRenderStats stats;
  f.render(&stats);
  EXPECT_TRUE(stats.particleCapReached);
  EXPECT_EQ(stats.particles, 2 * 1000);
  EXPECT_EQ(warnings.count(), 1u);
}

TEST(OpbrPass, TwoFieldsAndATranslucentMeshAgreeWithTheReference) {
  REQUIRE_GPU();
  OpbrFixture f(Volume({32, 32, 32}, 16, {gaussian({11.0, 15.5, 15.5}, 5.0), gaussian({20.0, 15.5, 15.5}, 5.0)}),
                {FieldLayer{0, rampTf(0.2, 0.4, {0.2, 0.4, 1.0}, {0.3, 0.9, 1.0})},
                 FieldLayer{1, rampTf(0.2, 0.4, {1.0, 0.3, 0.1}, {1.0, 0.9, 0.3})}});
  // A square through the volume's middle, facing the camera's side (z = 0), 30% opaque.
  TriangleMesh square;
  square.positions = {{-20, -20, 0}, {20, -20, 0}, {20, 20, 0}, {-20, 20, 0}};
  square.triangles = {{0, 1, 2}, {0, 2, 3}};
  square.colour = {0.9f, 0.9f, 0.9f};
  square.opacity = 0.3f;
  f.meshes = {square};
  f.settings.ensembles = 64;
  const Image image = f.render();
  const Image expected = f.reference();
  const ImageDifference d = compareImages(image, expected);
  std::cout << "[ measured ] fusion RMSE at Lr = 64: " << d.rmse << " (PSNR " << d.psnr << " dB)\n";
  // The mesh adds Bernoulli(0.3) noise per ensemble, sqrt(0.21 / 64) = 0.057 per pixel where it
  // is alone, less behind volume; measured here 0.02-0.025. The mean over all pixels has the
  // variance of the per-pixel error divided by the pixel count (independent across pixels).
  EXPECT_LT(d.rmse, 0.04);
  for (int c = 0; c < 4; ++c)
    EXPECT_NEAR(meanChannel(image, c), meanChannel(expected, c), 5.0 * d.rmse / std::sqrt(double(image.pixelCount())) + 0.004)
        << "channel " << c << ": the footprint bias is at most a few 1e-3 of the mean";
  if (HasFailure() || std::getenv("OPBR_WRITE")) writeComparison("opbr_fusion", image, expected);
}

TEST(OpbrPass, ACameraInsideTheVolumeRendersWhatSurroundsIt) {
  REQUIRE_GPU();
  OpbrFixture f(Volume({20, 20, 20}, 8, {constant(0.5)}), {FieldLayer{0, constantTf(0.05)}});
  f.camera = Camera{};
  f.camera.eye = {0.0, 0.0, 0.0};
  f.camera.target = {1.0, 0.2, 0.1};
  f.camera.nearPlane = 0.05;
  f.camera.fovYDegrees = 60.0;
  f.settings.ensembles = 32;
  f.settings.particles.radius = 0.05;
  const Image image = f.render();
  const Image expected = f.reference();
  for (float v : image.rgba) ASSERT_TRUE(std::isfinite(v));
  // Each ray leaves the box after about 10 units: coverage 1 - exp(-0.051 * 10) = 0.4. The
  // particles near the eye cover many pixels each, so the mean alpha is noisy: over seeds 3..8
  // it measured 0.427 .. 0.444 (standard deviation 0.006) against the reference's 0.440; 0.03
  // is five of those. (Footprints are clamped at 32 px only within 0.07 of the eye.)
  const double a = meanChannel(image, 3), e = meanChannel(expected, 3);
  std::cout << "[ measured ] camera inside: mean alpha " << a << " vs reference " << e << ", RMSE "
            << compareImages(image, expected).rmse << "\n";
  EXPECT_GT(e, 0.3);
  EXPECT_NEAR(a, e, 0.03);
  if (HasFailure() || std::getenv("OPBR_WRITE")) writeComparison("opbr_inside", image, expected);
}

TEST(OpbrPass, AOneVoxelGridRendersItsCell) {
  REQUIRE_GPU();
  OpbrFixture f(Volume({1, 1, 1}, 4, {constant(0.5)}, glm::dvec3(4.0)), {FieldLayer{0, constantTf(0.3)}}); // 4^3 world units
  f.settings.ensembles = 64;
  f.settings.particles.radius = 0.5; // about 29 particles per set: under maxPerCell
  GpuRenderStats stats;
  const Image image = f.render(&stats);
  EXPECT_EQ(stats.cappedCells, 0);
  const double expected = 64 * expectedParticleCount(-std::log1p(-0.3), 64.0, 0.5);
  EXPECT_NEAR(double(stats.particles), expected, 5.0 * std::sqrt(expected));
  const Image reference = f.reference();
  std::cout << "[ measured ] one voxel: mean alpha " << meanChannel(image, 3) << " vs reference " << meanChannel(reference, 3)
            << "\n";
  // Measured over seeds 3..10: 0.243 .. 0.254, mean 0.2495 against the reference's 0.2437: the
  // footprint bias (particles of r = 0.5 near the faces also cover rays that pass just outside
  // the cube, which the reference leaves empty) of +0.006, and noise of 0.004. 0.02 holds both.
  EXPECT_NEAR(meanChannel(image, 3), meanChannel(reference, 3), 0.02);
  if (HasFailure()) writeComparison("opbr_one_voxel", image, reference);
}

TEST(OpbrPass, ParticleBytesAreTheAccountsParticleUseAndAllIsFreedAfter) {
  REQUIRE_GPU();
  OpbrFixture f(Volume({16, 16, 16}, 8, {gaussian({7.5, 7.5, 7.5}, 4.0)}), {FieldLayer{0, rampTf(0.2, 0.6)}});
  for (bool gpu : {true, false}) {
    f.settings.particles.generator = gpu ? ParticleGenerator::Gpu : ParticleGenerator::Cpu;
    GpuRenderStats stats;
    f.render(&stats);
    EXPECT_GT(stats.particles, 0);
    EXPECT_EQ(stats.particleBytes, stats.particles * std::int64_t(sizeof(Particle)));
    EXPECT_EQ(stats.particleBytes, f.account.used(GpuMemoryUse::Particles));
    EXPECT_EQ(f.account.used(GpuMemoryUse::Bricks), 0) << "brick staging is freed after generation";
  }
  f.settings.method = GpuMethod::Ipbr; // switching frees the particles
  f.render();
  EXPECT_EQ(f.account.used(GpuMemoryUse::Particles), 0);
  f.renderer.reset();
  EXPECT_EQ(f.account.used(), 0);
}

TEST(OpbrPass, ReleaseFreesEverythingThePassHolds) {
  REQUIRE_GPU();
  GpuContext context;
  GpuMemoryAccount account("opbr-release", std::int64_t{1} << 28);
  Volume volume({16, 16, 16}, 8, {gaussian({7.5, 7.5, 7.5}, 4.0)});
  const std::vector<FieldLayer> layers{FieldLayer{0, rampTf(0.2, 0.6)}};
  const BrickOccupancy occupancy(*volume.data, 0, layers);
  gl::OpbrPass pass(account);
  GpuRenderStats stats;
  ParticleSettings particles;
  pass.prepare(*volume.cache, 0, layers, occupancy, particles, 0.5, 4, 1, stats);
  EXPECT_GT(account.used(GpuMemoryUse::Particles), 0);
  pass.release();
  EXPECT_EQ(account.used(), 0);
}

TEST(OpbrPass, SetsThatDoNotFitAreGeneratedPerEnsembleWithTheSameImage) {
  REQUIRE_GPU();
  OpbrFixture f(Volume({24, 24, 24}, 8, {gaussian({11.5, 11.5, 11.5}, 5.0)}), {FieldLayer{0, rampTf(0.2, 0.5)}});
  f.settings.ensembles = 8;
  f.settings.particles.radius = 0.1; // sets of about 230 KiB, large next to the 256 KiB below
  for (bool gpu : {true, false}) {
    f.settings.particles.generator = gpu ? ParticleGenerator::Gpu : ParticleGenerator::Cpu;
    f.renderer.emplace(f.context, f.account);
    GpuRenderStats resident;
    const Image a = f.render(&resident);
    const std::int64_t oneSet = resident.particleBytes / f.settings.ensembles;
    // Room for the render targets, the brick staging and about two sets, not eight.
    // Everything but the sets, plus about three sets and 256 KiB for the mesh targets and the
    // brick staging: resident would need 8 sets and 8 x 4096 particles of margin.
    GpuMemoryAccount tight("opbr-tight", f.account.used() - resident.particleBytes + 3 * oneSet + (256 << 10));
    GpuRenderer renderer(f.context, tight);
    GpuRenderStats perEnsemble;
    const Image b = renderer.render(*f.volume.cache, 0, f.layers, f.meshes, f.camera, f.settings, &perEnsemble);
    EXPECT_EQ(a.rgba, b.rgba) << (gpu ? "GPU" : "CPU") << ": the same sets, made at another time";
    EXPECT_EQ(perEnsemble.particles, resident.particles);
    EXPECT_LT(perEnsemble.particleBytes, 2 * oneSet);
    EXPECT_EQ(perEnsemble.particleBytes, tight.used(GpuMemoryUse::Particles));
  }
}

TEST(OpbrPass, ABudgetBelowOneSetThrowsAndHoldsNothing) {
  REQUIRE_GPU();
  OpbrFixture f(Volume({24, 24, 24}, 8, {gaussian({11.5, 11.5, 11.5}, 5.0)}), {FieldLayer{0, rampTf(0.2, 0.5)}});
  f.settings.ensembles = 2;
  GpuRenderStats stats;
  f.render(&stats);
  const std::int64_t oneSet = stats.particleBytes / 2;
  for (bool gpu : {true, false}) {
    f.settings.particles.generator = gpu ? ParticleGenerator::Gpu : ParticleGenerator::Cpu;
    // The targets and TF buffers fit, the staging perhaps, one set not.
    GpuMemoryAccount tiny("opbr-tiny", f.account.used() - stats.particleBytes + oneSet / 4);
    GpuRenderer renderer(f.context, tiny);
    EXPECT_THROW(renderer.render(*f.volume.cache, 0, f.layers, f.meshes, f.camera, f.settings), GpuBudgetExceeded);
    EXPECT_EQ(tiny.used(GpuMemoryUse::Particles), 0);
    EXPECT_EQ(tiny.used(GpuMemoryUse::Bricks), 0);
  }
}

TEST(OpbrPass, AColourOnlyTfEditReusesTheParticles) {
  REQUIRE_GPU();
  OpbrFixture f(Volume({16, 16, 16}, 8, {gaussian({7.5, 7.5, 7.5}, 4.0)}), {FieldLayer{0, rampTf(0.2, 0.6)}});
  f.settings.ensembles = 2;
  const Image before = f.render();
  const BrickCacheStats read = f.volume.cache->stats();
  f.layers[0].tf = rampTf(0.2, 0.6, {1.0, 0.0, 0.0}, {0.0, 1.0, 0.0});
  const Image recoloured = f.render();
  const BrickCacheStats after = f.volume.cache->stats();
  EXPECT_EQ(after.hits + after.misses, read.hits + read.misses) << "no brick was read: nothing regenerated";
  EXPECT_NE(before.rgba, recoloured.rgba);
  for (std::size_t p = 0; p < before.pixelCount(); ++p) ASSERT_EQ(before.rgba[4 * p + 3], recoloured.rgba[4 * p + 3]);
  f.layers[0].tf = rampTf(0.2, 0.3); // opacity changed: new particles
  f.render();
  EXPECT_GT(f.volume.cache->stats().hits + f.volume.cache->stats().misses, after.hits + after.misses);
}

} // namespace
} // namespace apbr::renderer
