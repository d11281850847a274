// Stress: the ensemble bound (4096 accepted, 4097 refused) and the particle caps, where a set is
// clipped by maxParticles or a cell by maxPerCell: finite output, the clip reported in the stats.
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/particles.hpp"
#include "particles/cell_sampler.hpp"
#include "stress_scene.hpp"

namespace apbr::renderer::stress {
namespace {

const Index3 kSmall{4, 4, 4};

StressScene smallScene() {
  return StressScene(kSmall, glm::dvec3(1.0), [](const Index3& v) { return StressScene::blob(v, kSmall); });
}

/// Per channel value, the variance of one ensemble, estimated from `batches` renders of
/// `perBatch` ensembles each (seeds 1000, 1001, ...): perBatch times the sample variance of the
/// batch means.
std::vector<double> oneEnsembleVariance(Renderer& renderer, const StressScene& scene, const Camera& camera,
                                        GpuRenderSettings s, int batches, int perBatch) {
  s.ensembles = perBatch;
  std::vector<double> sum, sumSquares;
  for (int k = 0; k < batches; ++k) {
    s.seed = static_cast<std::uint32_t>(1000 + k);
    const Image image = renderOn(renderer, *scene.cache, scene.layers, {}, camera, s);
    sum.resize(image.rgba.size());
    sumSquares.resize(image.rgba.size());
    for (std::size_t i = 0; i < image.rgba.size(); ++i) {
      sum[i] += image.rgba[i];
      sumSquares[i] += double(image.rgba[i]) * image.rgba[i];
    }
  }
  std::vector<double> v(sum.size());
  for (std::size_t i = 0; i < v.size(); ++i) {
    const double mean = sum[i] / batches;
    v[i] = perBatch * std::max(0.0, (sumSquares[i] - batches * mean * mean) / (batches - 1));
  }
  return v;
}

class EnsembleStress : public BackendStress {};

TEST_P(EnsembleStress, FourThousandNinetySixEnsemblesOfEachMethodAgreeWithTheReference) {
  Renderer* renderer = stressRenderer(GetParam());
  APBR_REQUIRE_RESOURCE(renderer != nullptr, "no EGL/GL 4.5 here: " << gpuUnavailableReason());
  StressScene scene = smallScene();
  const Camera camera = scene.framingCamera();
  RenderSettings base;
  base.width = base.height = 4;
  const Image reference = renderReference(*scene.cache, 0, scene.layers, {}, camera, base);
  constexpr int kEnsembles = 4096;
  // APBR_TEST_OPACITY_SCALE: the deliberately biased renderer (estimator_bounds.hpp).
  const std::vector<FieldLayer> layers = scaledOpacity(scene.layers, ::apbr::test::opacityScale());
  for (const auto method : {GpuMethod::Ipbr, GpuMethod::Opbr}) {
    const char* name = method == GpuMethod::Opbr ? "O-PBR" : "I-PBR";
    GpuRenderSettings s;
    s.base = base;
    s.method = method;
    // The spread: 16 batches of 16 ensembles give each channel's one-ensemble variance v to
    // within about 35% (sqrt(2 / 15)), and their mean over the 64 channels far better.
    const std::vector<double> v = oneEnsembleVariance(*renderer, scene, camera, s, 16, 16);
    double meanVariance = 0.0;
    for (double x : v) meanVariance += x / double(v.size());
    // The noise of the 4096-ensemble mean: E[mse] = mean(v) / N, so its RMSE is sigma / sqrt(N)
    // with sigma^2 = mean(v). k = 3 on that RMSE is an mse 9 times its expectation, which a
    // chi-square of the 16 pixels' (correlated channels') errors exceeds with odds below 1e-9,
    // with room for the 35% of the spread's own estimate.
    const double noise = std::sqrt(meanVariance / kEnsembles);
    constexpr double k = 3.0;
    // O-PBR's footprint bias on this scene (4 x 4 pixels of a 4^3 blob at the default radius):
    // the plateau measured as sqrt(mse - mean(v) / N) at N = 4096 is
    // 0.0097 on average (0.0092 to 0.0104 over 20 seeds, llvmpipe, 2026-12-21). The seeds'
    // spread about it is the noise term's, so the bound adds the mean plateau to k * sigma.
    constexpr double kOpbrPlateau = 0.0097;
    const double bias = method == GpuMethod::Opbr ? kOpbrPlateau : 0.0;
    ::apbr::test::WorstMargin margin(std::string("EnsembleStress ") + name + " (" + backendLabel(GetParam()) + ")");
    for (int seed = 1; seed <= ::apbr::test::seedCount(); ++seed) {
      s.ensembles = kEnsembles;
      s.seed = static_cast<std::uint32_t>(seed);
      GpuRenderStats stats;
      const Image image = renderOn(*renderer, *scene.cache, layers, {}, camera, s, &stats);
      EXPECT_EQ(stats.ensembles, kEnsembles);
      EXPECT_TRUE(finiteAndInRange(image));
      const double rmse = compareImages(image, reference).rmse;
      const double bound = k * noise + bias;
      margin.add(rmse, bound);
      std::printf("[ measured ] %s seed %d: RMSE %.3g at N = %d; sigma / sqrt(N) %.3g; bias estimate %.3g; bound %.3g\n",
                  name, seed, rmse, kEnsembles, noise, std::sqrt(std::max(0.0, rmse * rmse - noise * noise)), bound);
      EXPECT_LE(rmse, bound) << name << " seed " << seed;
    }
  }
}

TEST_P(EnsembleStress, MoreThanFourThousandNinetySixIsRefused) {
  Renderer* renderer = stressRenderer(GetParam());
  APBR_REQUIRE_RESOURCE(renderer != nullptr, "no EGL/GL 4.5 here: " << gpuUnavailableReason());
  StressScene scene = smallScene();
  for (const int n : {0, 4097, -1}) {
    GpuRenderSettings s;
    s.base.width = s.base.height = 4;
    s.ensembles = n;
    EXPECT_THROW(renderOn(*renderer, *scene.cache, scene.layers, {}, scene.framingCamera(), s), RequestError) << n;
  }
}

APBR_STRESS_BACKENDS(EnsembleStress);

class ParticleCapRenderStress : public BackendStress {};

TEST_P(ParticleCapRenderStress, TheSetCapClipsAndSaysSo) {
  StressScene scene(Index3{8, 8, 8}, glm::dvec3(1.0), [](const Index3&) { return 0.7; });
  scene.layers[0].tf = StressScene::constantTf(0.5, 1.0);
  const BrickOccupancy occupancy(*scene.data, 0, scene.layers);
  ParticleGenerationSettings settings;
  settings.radius = 0.05;
  settings.maxParticles = 1000;
  const ParticleSet set = generateParticles(*scene.cache, 0, scene.layers, occupancy, 0, settings);
  EXPECT_TRUE(set.capReached);
  EXPECT_LE(std::int64_t(set.particles.size()), settings.maxParticles);
  for (const Particle& p : set.particles)
    for (int a = 0; a < 3; ++a) ASSERT_TRUE(std::isfinite(p.position[a]));

  if (Renderer* renderer = stressRenderer(GetParam())) {
    GpuRenderSettings s;
    s.base.width = s.base.height = 16;
    s.method = GpuMethod::Opbr;
    s.ensembles = 2;
    s.particles.radius = 0.05;
    s.particles.maxParticles = 1000;
    GpuRenderStats stats;
    const Image image = renderOn(*renderer, *scene.cache, scene.layers, {}, scene.framingCamera(), s, &stats);
    EXPECT_TRUE(stats.particleCapReached);
    EXPECT_LE(stats.particles, 2 * s.particles.maxParticles);
    EXPECT_TRUE(finiteAndInRange(image));
  }
}

TEST(ParticleCapStress, TheCellCapClipsOpaqueCellsAndSaysSo) {
  // Alpha 1: extinction -ln(1e-6) per voxel, about 4.4 particles per cell at radius 1 and far
  // more at 0.1; one per cell is kept.
  StressScene scene(Index3{8, 8, 8}, glm::dvec3(1.0), [](const Index3&) { return 0.7; });
  scene.layers[0].tf = StressScene::constantTf(1.0, 1.0);
  const BrickOccupancy occupancy(*scene.data, 0, scene.layers);
  ParticleGenerationSettings settings;
  settings.radius = 0.1;
  settings.maxPerCell = 1;
  const ParticleSet set = generateParticles(*scene.cache, 0, scene.layers, occupancy, 0, settings);
  EXPECT_GT(set.cappedCells, 0);
  EXPECT_LE(std::int64_t(set.particles.size()), std::int64_t{8 * 8 * 8});
  EXPECT_FALSE(set.capReached);
}

TEST(ParticleCapStress, BadCapsAreRefusedByName) {
  StressScene scene = smallScene();
  const BrickOccupancy occupancy(*scene.data, 0, scene.layers);
  for (const auto& [perCell, total, radius] :
       std::vector<std::tuple<std::int64_t, std::int64_t, double>>{{0, 1000, 1.0}, {64, 0, 1.0}, {64, 1000, 0.0}, {64, 1000, kNaN}}) {
    ParticleGenerationSettings settings;
    settings.maxPerCell = perCell;
    settings.maxParticles = total;
    settings.radius = radius;
    EXPECT_THROW(generateParticles(*scene.cache, 0, scene.layers, occupancy, 0, settings), RequestError)
        << perCell << " " << total << " " << radius;
  }
}

} // namespace
} // namespace apbr::renderer::stress

namespace apbr::renderer::stress {
namespace {

TEST(ParticleCapStress, PoissonCountsOfHugeMeansSaturateInsteadOfWrapping) {
  // Means past 2^32 once converted out of range (0 on x86): the densest cells drew nothing.
  RandomStream rng(particles::cellKey(12345, 0, 0, 1));
  for (const float mean : {5e9f, 1e20f, 3e38f}) EXPECT_EQ(particles::poissonCount(mean, rng), 0xFFFFFFFFu) << mean;
  EXPECT_EQ(particles::poissonCount(std::numeric_limits<float>::infinity(), rng), 0xFFFFFFFFu);
  // Below 2^32 the count is the Poisson draw: within 6 standard deviations of the mean.
  for (const float mean : {1e3f, 1e6f, 1e9f}) {
    const double k = particles::poissonCount(mean, rng);
    EXPECT_NEAR(k, mean, 6.0 * std::sqrt(double(mean)) + 1e-7 * mean) << mean; // + float rounding of k
  }
  EXPECT_EQ(particles::saturatingCount(std::numeric_limits<float>::quiet_NaN()), 0u);
  EXPECT_EQ(particles::saturatingCount(-3.0f), 0u);
}

TEST_P(ParticleCapRenderStress, AnExtremeReferenceStepKeepsTheCountsBounded) {
  // dtRef 1e-30 and 1e-300 (valid: positive and finite) give extinctions of about 7e29 and 7e299
  // per unit: candidate means past 2^32 and past float's range. The densest medium came out with
  // no particles at all (the count wrapped to 0, and inf < inf failed every thinning test); now
  // every cell is capped at maxPerCell and says so.
  for (const double dtRef : {1e-30, 1e-300}) {
    SCOPED_TRACE(dtRef);
    StressScene scene(Index3{4, 4, 4}, glm::dvec3(1.0), [](const Index3& v) { return StressScene::blob(v, kSmall); });
    scene.layers[0].tf = StressScene::constantTf(0.5, dtRef);
    const BrickOccupancy occupancy(*scene.data, 0, scene.layers);
    ParticleGenerationSettings settings;
    settings.radius = 0.5;
    const ParticleSet set = generateParticles(*scene.cache, 0, scene.layers, occupancy, 0, settings);
    EXPECT_EQ(set.cappedCells, 64);
    EXPECT_EQ(std::int64_t(set.particles.size()), 64 * settings.maxPerCell);
    for (const Particle& p : set.particles)
      for (int a = 0; a < 3; ++a) ASSERT_TRUE(std::isfinite(p.position[a]));
    StressOptions o;
    o.opbr = OpbrCheck::Clamped;
    renderEveryWay(GetParam(), scene, scene.framingCamera(), o);
  }
  // The same overflow from the other factor of the mean: a radius of 1e-25 makes V / (pi r^2)
  // about 3e49, past float.
  StressScene scene(Index3{4, 4, 4}, glm::dvec3(1.0), [](const Index3& v) { return StressScene::blob(v, kSmall); });
  scene.layers[0].tf = StressScene::constantTf(0.5, 1.0);
  const BrickOccupancy occupancy(*scene.data, 0, scene.layers);
  ParticleGenerationSettings settings;
  settings.radius = 1e-25;
  const ParticleSet set = generateParticles(*scene.cache, 0, scene.layers, occupancy, 0, settings);
  EXPECT_EQ(set.cappedCells, 64);
  EXPECT_EQ(std::int64_t(set.particles.size()), 64 * settings.maxPerCell);
}

APBR_STRESS_BACKENDS(ParticleCapRenderStress);

} // namespace
} // namespace apbr::renderer::stress
