// O-PBR on the CPU back end (CpuRenderer, Method::Opbr) against closed forms and the reference,
// with the bounds of the GL back end's O-PBR tests (tests/renderer/gl/opbr_pass_test.cpp):
// coverage 1 - exp(-sigma L) within the Bernoulli variance, and convergence with Lr up to the
// footprint bias, which must stay below the noise at Lr = 64.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/cpu_renderer.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/particles.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "cpu/opbr_projector.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>

#include <bit>
#include <cmath>
#include <functional>
#include <iostream>
#include <memory>
#include <numbers>
#include <vector>

namespace apbr::renderer {
namespace {

using VoxelFunction = std::function<double(std::int64_t, std::int64_t, std::int64_t)>;

struct Volume {
  std::unique_ptr<MemoryDataset> data;
  std::unique_ptr<BrickCache> cache;

  Volume(Index3 dims, std::int64_t brickSize, const VoxelFunction& field) {
    DatasetInfo info;
    info.name = "cpu-opbr-test";
    info.grid.dims = dims;
    info.grid.spacing = glm::dvec3(1.0);
    for (int a = 0; a < 3; ++a) info.grid.origin[a] = -0.5 * static_cast<double>(dims[a] - 1);
    info.brickSize = brickSize;
    info.fields.push_back({"f0", ScalarType::Float32, 0.0, 1.0, std::nullopt, ""});
    data = std::make_unique<MemoryDataset>(info);
    for (std::int64_t z = 0; z < dims[2]; ++z)
      for (std::int64_t y = 0; y < dims[1]; ++y)
        for (std::int64_t x = 0; x < dims[0]; ++x) data->set(0, 0, {x, y, z}, field(x, y, z));
    data->updateValueRanges();
    cache = std::make_unique<BrickCache>(*data, std::int64_t{1} << 30);
  }
};

VoxelFunction gaussian(glm::dvec3 centre, double s) {
  return [=](std::int64_t x, std::int64_t y, std::int64_t z) {
    const glm::dvec3 d = glm::dvec3(double(x), double(y), double(z)) - centre;
    return std::exp(-glm::dot(d, d) / (2.0 * s * s));
  };
}

TransferFunction rampTf(double threshold, double top) {
  return TransferFunction({{threshold, {0.1, 0.3, 1.0}}, {1.0, {1.0, 0.6, 0.1}}}, {{0.0, 0.0}, {threshold, 0.0}, {1.0, top}}, 1.0);
}

TransferFunction constantTf(double alpha) { return TransferFunction({{0.0, {0.8, 0.5, 0.2}}}, {{0.0, alpha}, {1.0, alpha}}, 1.0); }

double meanChannel(const Image& image, int channel) {
  double sum = 0.0;
  for (std::size_t p = 0; p < image.pixelCount(); ++p) sum += image.rgba[4 * p + static_cast<std::size_t>(channel)];
  return sum / double(image.pixelCount());
}

struct Fixture {
  Volume volume;
  GpuMemoryAccount account{"cpu-opbr-test", std::int64_t{1} << 30};
  std::unique_ptr<CpuRenderer> renderer = std::make_unique<CpuRenderer>(account, 2);
  FrameRequest request;

  Fixture(Volume v, TransferFunction tf) : volume(std::move(v)) {
    request.scene.bricks = volume.cache.get();
    request.scene.layers = {{0, std::move(tf)}};
    glm::dvec3 lo, hi;
    volume.data->info().grid.worldBounds(lo, hi);
    request.camera = frameBox(lo, hi, 1.0);
    request.settings.method = Method::Opbr;
    request.settings.base.width = 48;
    request.settings.base.height = 48;
    request.settings.base.threads = 2;
    request.settings.ensembles = 16;
  }
  Image render(FrameStats* stats = nullptr) { return renderer->render(request, stats); }
  Image reference() const {
    return renderReference(*request.scene.bricks, 0, request.scene.layers, {}, request.camera, request.settings.base);
  }
};

TEST(CpuOpbr, ASlabCoversEachPixelWithProbabilityOneMinusExpSigmaL) {
  // Sub-pixel particles (r = 0.45 px: the Bernoulli footprint) and pixel-covering discs (1.8 px).
  for (double pixelRadius : {0.45, 1.8}) {
    Fixture f(Volume({24, 24, 8}, 8, [](std::int64_t, std::int64_t, std::int64_t) { return 0.5; }), constantTf(0.1));
    Camera& c = f.request.camera;
    c = Camera{};
    c.projection = Projection::Orthographic;
    c.eye = {0.0, 0.0, 20.0};
    c.target = {0.0, 0.0, 0.0};
    c.orthoHeight = 12.0;
    c.nearPlane = 1.0;
    c.farPlane = 100.0;
    f.request.settings.base.width = 32;
    f.request.settings.base.height = 32;
    f.request.settings.particles.radius = pixelRadius * c.orthoHeight / 32.0;
    f.request.settings.ensembles = 64;
    FrameStats stats;
    const Image image = f.render(&stats);
    const double sigma = -std::log1p(-0.1), coverage = 1.0 - std::exp(-sigma * 8.0);
    // Each pixel is Bernoulli(coverage) per set; a disc correlates the pixels it covers, so the
    // independent count is divided by its area in pixels (at least 1), doubled for overlaps.
    const double footprint = 2.0 * std::max(1.0, std::numbers::pi * pixelRadius * pixelRadius);
    const double samples = double(image.pixelCount()) * 64.0 / footprint;
    const double alpha = meanChannel(image, 3);
    EXPECT_NEAR(alpha, coverage, 5.0 * std::sqrt(coverage * (1.0 - coverage) / samples)) << "r = " << pixelRadius << " px";
    // A constant field has no gradient: every particle is c (ambient + diffuse) = 0.9 c.
    EXPECT_NEAR(meanChannel(image, 0), 0.9 * 0.8 * alpha, 1e-4);
    const double expected = 64.0 * expectedParticleCount(sigma, 24.0 * 24.0 * 8.0, f.request.settings.particles.radius);
    EXPECT_NEAR(double(stats.particles), expected, 5.0 * std::sqrt(expected));
    EXPECT_EQ(stats.particleBytes, f.account.used(GpuMemoryUse::Particles));
    EXPECT_EQ(f.account.used(GpuMemoryUse::Bricks), 0) << "O-PBR holds no voxel copies";
  }
}

TEST(CpuOpbr, ConvergesWithLrToTheReferenceUpToTheFootprintBias) {
  Fixture f(Volume({32, 32, 32}, 16, gaussian({15.5, 15.0, 16.0}, 6.0)), rampTf(0.15, 0.4));
  f.request.camera.fovYDegrees = 16.0;
  const Image expected = f.reference();
  f.request.settings.ensembles = 4;
  const Image four = f.render();
  f.request.settings.ensembles = 64;
  const Image a = f.render();
  f.request.settings.seed = 2;
  const Image b = f.render();
  // a and b are independent estimates of one expectation: their difference is noise alone
  // (per-pixel variance 2 v / 64), their mean carries the whole bias plus noise v / 128.
  Image mean = a;
  for (std::size_t i = 0; i < mean.rgba.size(); ++i) mean.rgba[i] = 0.5f * (a.rgba[i] + b.rgba[i]);
  const double e4 = compareImages(four, expected).rmse, e64 = compareImages(a, expected).rmse;
  const double noise64 = compareImages(a, b).rmse / std::sqrt(2.0);
  const double biasSquared = std::pow(compareImages(mean, expected).rmse, 2) - 0.5 * noise64 * noise64;
  const double resolution = 2.0 * std::sqrt(2.0 / (4.0 * double(a.pixelCount()))) * noise64 * noise64;
  const double biasBound = std::sqrt(std::max(0.0, biasSquared) + resolution);
  std::cout << "  O-PBR RMSE Lr=4 " << e4 << ", Lr=64 " << e64 << " (noise alone " << noise64 << "); bias below "
            << biasBound << "\n";
  EXPECT_LT(e64, 0.5 * e4);
  EXPECT_GT(-20.0 * std::log10(e64), 32.0) << "PSNR at Lr = 64";
  EXPECT_LT(biasBound, 0.5 * e64) << "at Lr = 64 the error is still mostly noise";
}

TEST(CpuOpbr, TheImageDependsOnTheSeedButNotOnTheThreadCount) {
  Fixture f(Volume({16, 16, 16}, 8, gaussian({7.5, 7.5, 7.5}, 4.0)), rampTf(0.2, 0.6));
  f.request.settings.ensembles = 3;
  f.request.settings.base.threads = 1;
  const Image a = f.render();
  f.renderer = std::make_unique<CpuRenderer>(f.account, 2); // nothing cached
  f.request.settings.base.threads = 2;
  const Image b = f.render();
  f.request.settings.seed = 2;
  const Image c = f.render();
  EXPECT_EQ(a.rgba, b.rgba);
  EXPECT_NE(a.rgba, c.rgba);
}

TEST(CpuOpbr, AlphaZeroEverywhereDrawsTheBackgroundAndNoParticles) {
  Fixture f(Volume({8, 8, 8}, 4, [](std::int64_t, std::int64_t, std::int64_t) { return 0.5; }), constantTf(0.0));
  f.request.settings.base.background = {0.1, 0.2, 0.3, 1.0};
  FrameStats stats;
  const Image image = f.render(&stats);
  EXPECT_EQ(stats.particles, 0);
  for (std::size_t p = 0; p < image.pixelCount(); ++p) {
    ASSERT_FLOAT_EQ(image.rgba[4 * p + 0], 0.1f);
    ASSERT_FLOAT_EQ(image.rgba[4 * p + 2], 0.3f);
    ASSERT_TRUE(std::isinf(image.depth[p]));
  }
}

TEST(CpuOpbr, ABudgetBelowOneSetThrowsAndHoldsNothing) {
  Fixture f(Volume({16, 16, 16}, 8, gaussian({7.5, 7.5, 7.5}, 4.0)), rampTf(0.2, 0.6));
  GpuMemoryAccount small("small", 1024);
  CpuRenderer renderer(small, 1);
  EXPECT_THROW(renderer.render(f.request), GpuBudgetExceeded);
  EXPECT_EQ(small.used(), 0);
}

TEST(CpuOpbr, TheProjectionChargesItsBuffersAsScratchForTheFrameOnly) {
  Fixture f(Volume({16, 16, 16}, 8, gaussian({7.5, 7.5, 7.5}, 4.0)), rampTf(0.2, 0.6));
  FrameStats stats;
  f.render(&stats);
  ASSERT_GT(stats.particles, 0);
  EXPECT_EQ(f.account.used(GpuMemoryUse::Scratch), 0) << "released with the frame";
  // While projecting, the sets and at least the rays' columns (24 bytes a pixel), the resolve's
  // sum, depth and depth keys (28) and one layer's colour table (2^16 colours) were held.
  const auto pixels = static_cast<std::int64_t>(f.request.settings.base.width * f.request.settings.base.height);
  const std::int64_t scratch = 52 * pixels + (std::int64_t{1} << 16) * static_cast<std::int64_t>(sizeof(glm::vec3));
  EXPECT_GE(f.account.peak(), stats.particleBytes + scratch);
}

TEST(CpuOpbr, AProjectionOverTheBudgetThrowsAndHoldsNoScratch) {
  Fixture f(Volume({16, 16, 16}, 8, gaussian({7.5, 7.5, 7.5}, 4.0)), rampTf(0.2, 0.6));
  FrameStats stats;
  f.render(&stats);
  // Room for the sets but not for the projection's buffers.
  GpuMemoryAccount tight("tight", stats.particleBytes + 1024);
  CpuRenderer renderer(tight, 2);
  EXPECT_THROW(renderer.render(f.request), GpuBudgetExceeded);
  EXPECT_EQ(tight.used(GpuMemoryUse::Scratch), 0);
  EXPECT_EQ(tight.used(), tight.used(GpuMemoryUse::Particles)) << "only the sets stay, charged as before";
}

TEST(CpuOpbr, ABudgetWithoutRoomForTheColourTablesGivesTheSameImageWithoutThem) {
  // The tables (2^16 colours a layer, 768 KiB) only save time: under a budget that holds the
  // frame's other buffers but not them, the TF is evaluated per particle, the same colours.
  Fixture f(Volume({16, 16, 16}, 8, gaussian({7.5, 7.5, 7.5}, 4.0)), rampTf(0.2, 0.6));
  f.request.settings.base.shading.enabled = true;
  const Image withTables = f.render();
  const std::int64_t tables = (std::int64_t{1} << 16) * static_cast<std::int64_t>(sizeof(glm::vec3));
  GpuMemoryAccount tight("no room for the tables", f.account.peak() - tables / 2);
  CpuRenderer renderer(tight, 2);
  const Image without = renderer.render(f.request);
  EXPECT_EQ(without.rgba, withTables.rgba);
  EXPECT_LE(tight.peak(), f.account.peak() - tables) << "the tables were made after all";
  EXPECT_EQ(tight.used(GpuMemoryUse::Scratch), 0);
}

TEST(CpuOpbr, TheSimdSplatGivesTheScalarSplatsImage) {
  // Radii under a pixel (splatSubPixel's fragments) and over it (splatLarge's rows; at 9 px
  // footprints reach past the image's edges), in perspective and orthographic views: the SIMD
  // path must give the scalar path's image bit for bit (the same float operations in the same
  // order).
  for (const double pixelRadius : {0.3, 0.9, 2.5, 9.0}) {
    for (const bool orthographic : {false, true}) {
      SCOPED_TRACE(testing::Message() << "radius " << pixelRadius << " px, orthographic " << orthographic);
      Fixture f(Volume({24, 20, 18}, 8, gaussian({11.0, 9.5, 8.0}, 5.0)), rampTf(0.2, 0.7));
      f.request.settings.ensembles = 4;
      f.request.settings.base.width = 61; // not a multiple of the tiles
      f.request.settings.base.height = 47;
      f.request.settings.base.shading.enabled = true;
      if (orthographic) {
        f.request.camera.projection = Projection::Orthographic;
        f.request.camera.orthoHeight = 30.0;
      }
      f.request.settings.particles.radius =
          pixelRadius * (orthographic ? 30.0 / 47.0
                                      : 2.0 * glm::length(f.request.camera.eye - f.request.camera.target) *
                                            std::tan(glm::radians(f.request.camera.fovYDegrees) * 0.5) / 47.0);
      FrameStats stats;
      const Image simd = f.render(&stats);
      // The count falls as 1 / r^2: at 9 px a few tens of particles, each over hundreds of pixels.
      ASSERT_GT(stats.particles, pixelRadius > 5.0 ? 10 : 150);
      CpuRenderer scalar(f.account, 2, false);
      const Image reference = scalar.render(f.request);
      EXPECT_EQ(simd.rgba, reference.rgba);
      std::size_t differentDepths = 0, covered = 0;
      for (std::size_t p = 0; p < simd.pixelCount(); ++p) {
        covered += std::isfinite(reference.depth[p]) ? 1 : 0;
        if (std::bit_cast<std::uint32_t>(simd.depth[p]) != std::bit_cast<std::uint32_t>(reference.depth[p])) {
          if (differentDepths++ == 0) ADD_FAILURE() << "pixel " << p << ": " << simd.depth[p] << " against " << reference.depth[p];
        }
      }
      EXPECT_EQ(differentDepths, 0u);
      EXPECT_GT(covered, 20u) << "the last set covers pixels";
    }
  }
}

TEST(CpuOpbr, SetsKeptForEarlierKeysGiveTheImageOfAFreshRender) {
  // A path that leaves a key (another radius, another step of the same data) and comes back
  // finds its sets: no generation, and the image a renderer with nothing cached makes.
  Fixture f(Volume({16, 16, 16}, 8, gaussian({7.5, 7.5, 7.5}, 4.0)), rampTf(0.2, 0.6));
  f.request.settings.ensembles = 4;
  f.request.settings.particles.radius = 0.4;
  FrameStats first, other, back;
  const Image a = f.render(&first);
  EXPECT_GT(first.particles, 0);
  f.request.settings.particles.radius = 0.55;
  (void)f.render(&other);
  EXPECT_GT(other.generationSeconds, 0.0);
  f.request.settings.particles.radius = 0.4;
  f.request.camera.eye += glm::dvec3(0.5, -0.3, 0.2); // the camera moved: sets are view-independent
  const Image moved = f.render(&back);
  EXPECT_EQ(back.generationSeconds, 0.0) << "the radius-0.4 sets were kept";
  EXPECT_EQ(back.particles, first.particles);
  EXPECT_EQ(back.particleBytes, f.account.used(GpuMemoryUse::Particles)) << "both keys' sets are charged";
  CpuRenderer fresh(f.account, 2);
  EXPECT_EQ(moved.rgba, fresh.render(f.request).rgba);
  f.request.camera.eye -= glm::dvec3(0.5, -0.3, 0.2);
  EXPECT_EQ(f.render().rgba, a.rgba);
}

TEST(CpuOpbr, TheSetCacheKeepsAtMostFourKeysAndFitsTheBudget) {
  Fixture f(Volume({16, 16, 16}, 8, gaussian({7.5, 7.5, 7.5}, 4.0)), rampTf(0.2, 0.6));
  f.request.settings.ensembles = 2;
  f.request.settings.particles.radius = 0.5;
  // Each seed's bytes alone, from renderers with nothing cached, and what its frame held at most
  // (the sets and the projection's scratch).
  std::vector<std::int64_t> bytes, frame;
  for (std::uint32_t seed = 0; seed < 6; ++seed) {
    f.request.settings.seed = seed;
    GpuMemoryAccount alone("alone", std::int64_t{1} << 30);
    CpuRenderer renderer(alone, 2);
    FrameStats stats;
    (void)renderer.render(f.request, &stats);
    ASSERT_GT(stats.particleBytes, 0);
    bytes.push_back(stats.particleBytes);
    frame.push_back(alone.peak());
  }
  for (std::uint32_t seed = 0; seed < 6; ++seed) {
    f.request.settings.seed = seed;
    (void)f.render();
  }
  EXPECT_EQ(f.account.used(GpuMemoryUse::Particles), bytes[2] + bytes[3] + bytes[4] + bytes[5])
      << "the four most recent keys, the two oldest dropped";
  // A budget for one key's frame but not for a frame beside the other key's sets: the new key
  // drops the old one's sets (when its sets are charged, or when its projection's are).
  GpuMemoryAccount narrow("narrow", std::max(frame[0], frame[1]) + std::min(bytes[0], bytes[1]) / 2);
  ASSERT_GT(bytes[0] + frame[1], narrow.limit());
  CpuRenderer renderer(narrow, 2);
  f.request.settings.seed = 0;
  (void)renderer.render(f.request);
  f.request.settings.seed = 1;
  FrameStats stats;
  (void)renderer.render(f.request, &stats);
  EXPECT_EQ(narrow.used(GpuMemoryUse::Particles), bytes[1]);
  EXPECT_EQ(stats.particleBytes, bytes[1]);
}

TEST(CpuOpbr, TheSetCacheDropsOlderKeysPastItsByteLimit) {
  Fixture f(Volume({16, 16, 16}, 8, gaussian({7.5, 7.5, 7.5}, 4.0)), rampTf(0.2, 0.6));
  f.request.settings.particles.radius = 0.5;
  const BrickOccupancy occupancy(*f.volume.data, 0, f.request.scene.layers);
  auto prepare = [&](cpu::ParticleSets& sets, std::uint32_t seed) {
    f.request.settings.seed = seed;
    FrameStats stats;
    sets.prepare(f.request, occupancy, 0.5, 2, 2, stats);
  };
  std::vector<std::int64_t> bytes; // each seed's sets alone
  for (std::uint32_t seed = 0; seed < 3; ++seed) {
    GpuMemoryAccount alone("alone", std::int64_t{1} << 30);
    cpu::ParticleSets sets(alone);
    prepare(sets, seed);
    ASSERT_GT(sets.bytes(), 0);
    bytes.push_back(sets.bytes());
  }
  // Room for two keys' sets, not three: the third key drops the oldest.
  cpu::ParticleSets sets(f.account, bytes[0] + bytes[1] + bytes[2] / 2);
  prepare(sets, 0);
  prepare(sets, 1);
  EXPECT_EQ(sets.keys(), 2u);
  prepare(sets, 2);
  EXPECT_EQ(sets.keys(), 2u);
  EXPECT_EQ(sets.bytes(), bytes[1] + bytes[2]);
  EXPECT_EQ(f.account.used(GpuMemoryUse::Particles), bytes[1] + bytes[2]) << "dropped sets are released";
  sets.release();
  // The current key's sets are bounded by the account alone, whatever the limit.
  cpu::ParticleSets none(f.account, 0);
  prepare(none, 0);
  EXPECT_EQ(none.keys(), 1u);
  EXPECT_EQ(none.bytes(), bytes[0]);
  prepare(none, 1);
  EXPECT_EQ(none.keys(), 1u);
  EXPECT_EQ(none.bytes(), bytes[1]);
}

} // namespace
} // namespace apbr::renderer
