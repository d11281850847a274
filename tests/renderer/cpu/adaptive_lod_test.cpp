// Levels of detail in the adaptive controller on the CPU back end (issue 15 item 2): a zoomed-out
// view draws the coarse level that level_of_detail.hpp chooses, exactly as a renderer handed that
// level would; S_D and the resident bricks are that level's; the image stays within the issue's
// bound (the error against the full-resolution image no more than 1 dB above the level-0 frame's
// own noise at the same N); `lod.enabled = false` draws level 0.
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/cpu_renderer.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/level_of_detail.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/particle_radius.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "apbr/renderer/residency_estimate.hpp"
#include "apbr/renderer/zarr_store.hpp"
#include "cpu/progressive_cpu_backend.hpp"
#include "lod_scene.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <iostream>
#include <memory>

namespace apbr::renderer {
namespace {

using test_scenes::LodScene;

constexpr int kWidth = test_scenes::kLodWidth, kHeight = test_scenes::kLodHeight;
constexpr std::uint32_t kSeed = 77;
/// Float rounding of the same sums taken in another order (see progressive_cpu_backend_test).
constexpr double kRounding = 1e-6;

AdaptiveRendererSettings settingsWith(bool lod, int target) {
  AdaptiveRendererSettings s;
  s.policy.minDwellSeconds = 0.0;
  s.refinement.movingEnsembles = 1;
  s.refinement.stillEnsemblesPerFrame = 4;
  s.refinement.targetEnsembles = target;
  s.refinement.maxEnsembles = 64;
  s.lod.enabled = lod;
  return s;
}

AdaptiveFrameRequest requestFor(const LodScene& scene, ModeRequest mode, IpbrEstimator estimator, int ensembles) {
  return test_scenes::lodRequest(scene, mode, estimator, ensembles, kSeed);
}

/// Frames of one still view until `method` is refined.
Image refine(AdaptiveRenderer& renderer, const AdaptiveFrameRequest& r, Method method, AdaptiveFrameStats& stats) {
  Image image;
  for (int frame = 0; frame < 64; ++frame) {
    image = renderer.frame(r, 0.1 * frame, &stats);
    EXPECT_TRUE(stats.fallback.empty()) << stats.fallback;
    if (stats.refined && stats.method == method) break;
  }
  EXPECT_TRUE(stats.refined);
  EXPECT_EQ(stats.method, method);
  return image;
}

/// CpuRenderer's image of one level, handed that level's cache view.
Image levelImage(LodScene& scene, int level, const AdaptiveFrameRequest& r, Method method, int ensembles) {
  GpuMemoryAccount account("level", std::int64_t{512} << 20);
  CpuRenderer renderer(account, 2);
  FrameRequest f;
  f.scene.bricks = &scene.cache->level(level);
  f.scene.layers = scene.layers;
  f.camera = r.camera;
  f.settings = r.render;
  f.settings.method = method;
  f.settings.ensembles = ensembles;
  return renderer.render(f);
}

TEST(AdaptiveLod, AZoomedOutIpbrViewDrawsTheCoarseLevelAndCountsItsBricks) {
  LodScene scene;
  ASSERT_EQ(scene.store->levelCount(), 4);
  const AdaptiveFrameRequest r = requestFor(scene, ModeRequest::Ipbr, IpbrEstimator::Expected, 1);
  GpuMemoryAccount account("lod", std::int64_t{512} << 20);
  AdaptiveRenderer renderer(CpuBackendOptions{2}, account, *scene.cache, settingsWith(true, 1));
  AdaptiveFrameStats stats;
  const Image image = refine(renderer, r, Method::Ipbr, stats);
  EXPECT_EQ(stats.levelCount, 4);
  EXPECT_EQ(stats.ipbrLevel, 2);
  EXPECT_EQ(stats.level, 2);
  // What a renderer handed level 2 draws, sample for sample.
  const Image direct = levelImage(scene, 2, r, Method::Ipbr, 1);
  const ImageDifference same = compareImages(image, direct);
  EXPECT_LE(same.maxError, kRounding);
  // S_D is level 2's visible occupied bricks, as the residency estimate counts them there.
  const BrickSource& level2 = scene.cache->level(2).source();
  const BrickOccupancy occupancy(level2, 0, scene.layers);
  const FrustumQuery frustum(r.camera, kWidth, kHeight, level2.info().grid);
  GpuMemoryAccount probe("probe", std::int64_t{512} << 20);
  const cpu::ProgressiveCpuBackend layoutOf(probe, 1);
  const ResidencyEstimate expected =
      estimateResidency(level2.info(), scene.layers, occupancy, frustum, probe, -1, layoutOf.brickLayout());
  EXPECT_EQ(stats.dataBytes, expected.dataBytes);
  EXPECT_EQ(stats.visibleBricks, expected.visibleBricks);
  EXPECT_EQ(stats.residentBricks, expected.visibleBricks);

  // The same view with LOD off: level 0, and 8^2 times the voxels, so many more bytes.
  GpuMemoryAccount accountOff("lod off", std::int64_t{512} << 20);
  AdaptiveRenderer off(CpuBackendOptions{2}, accountOff, *scene.cache, settingsWith(false, 1));
  AdaptiveFrameStats statsOff;
  const Image full = refine(off, r, Method::Ipbr, statsOff);
  EXPECT_EQ(statsOff.level, 0);
  EXPECT_EQ(statsOff.ipbrLevel, 0);
  EXPECT_GT(statsOff.dataBytes, 16 * stats.dataBytes);
  const ImageDifference fullVsDirect = compareImages(full, levelImage(scene, 0, r, Method::Ipbr, 1));
  EXPECT_LE(fullVsDirect.maxError, kRounding);
  const ImageDifference lodVsFull = compareImages(image, full);
  std::cout << "  expected estimator, level 2 against level 0: PSNR " << lodVsFull.psnr << " dB, S_D "
            << stats.dataBytes << " against " << statsOff.dataBytes << " bytes\n";
  EXPECT_GT(lodVsFull.maxError, 0.0); // really another level
}

TEST(AdaptiveLod, AColdViewDrawsTheCoarsestLevelFirstAndSharpensToTheChosenOne) {
  LodScene scene;
  const AdaptiveFrameRequest r = requestFor(scene, ModeRequest::Ipbr, IpbrEstimator::Expected, 1);
  BrickCache cold(*scene.store, std::int64_t{512} << 20);
  GpuMemoryAccount account("coarse first", std::int64_t{512} << 20);
  AdaptiveRendererSettings settings = settingsWith(true, 1);
  settings.cost.warmupFrames = 0; // one frame measured is a prediction (below)
  settings.cost.minFrames = 1;
  AdaptiveRenderer renderer(CpuBackendOptions{2}, account, cold, settings);
  AdaptiveFrameStats stats;
  // The first frame: nothing cached, so the coarsest level (one brick) stands in at once.
  const Image first = renderer.frame(r, 0.0, &stats);
  EXPECT_EQ(stats.ipbrLevel, 2);
  EXPECT_EQ(stats.level, 3);
  EXPECT_TRUE(stats.streaming);
  EXPECT_FALSE(stats.refined); // not the view's final image
  EXPECT_EQ(stats.method, Method::Ipbr);
  EXPECT_LE(compareImages(first, levelImage(scene, 3, r, Method::Ipbr, 1)).maxError, kRounding);
  // Then frames of the same still view until the chosen level is in the cache and drawn.
  int frames = 1;
  Image image = first;
  while (stats.streaming && frames < 50) image = renderer.frame(r, 0.1 * frames++, &stats);
  EXPECT_FALSE(stats.streaming);
  EXPECT_TRUE(stats.refined);
  EXPECT_EQ(stats.level, 2);
  EXPECT_LE(compareImages(image, levelImage(scene, 2, r, Method::Ipbr, 1)).maxError, kRounding);
  // The cost model predicts the view's own frames: the coarse ones taught it nothing (the
  // prediction this frame's policy saw), the chosen level's first frame did.
  EXPECT_FALSE(stats.choice.predicted.ipbr.has_value());
  // Refined: the next frame is unchanged.
  (void)renderer.frame(r, 10.0, &stats);
  EXPECT_TRUE(stats.unchanged);
  EXPECT_EQ(stats.level, 2);
  EXPECT_TRUE(stats.choice.predicted.ipbr.has_value());
  std::cout << "  coarse first: level 3 at once, level 2 after " << frames << " frames\n";

  // Off: the first frame reads what it lacks and draws the chosen level.
  BrickCache cold2(*scene.store, std::int64_t{512} << 20);
  GpuMemoryAccount account2("at once", std::int64_t{512} << 20);
  AdaptiveRendererSettings off = settingsWith(true, 1);
  off.lod.coarseFirst = false;
  AdaptiveRenderer direct(CpuBackendOptions{2}, account2, cold2, off);
  (void)direct.frame(r, 0.0, &stats);
  EXPECT_EQ(stats.level, 2);
  EXPECT_FALSE(stats.streaming);
  EXPECT_TRUE(stats.refined);
}

TEST(AdaptiveLod, CoarseFirstEndsWithTheChosenLevelWhenTheHostCacheCannotHoldIt) {
  LodScene scene;
  const AdaptiveFrameRequest r = requestFor(scene, ModeRequest::Ipbr, IpbrEstimator::Expected, 1);
  // Room for one brick: level 2's bricks (and the coarser ones) evict each other, so the
  // read-ahead ends without the level all cached; the frame after it reads what it lacks.
  const std::int64_t oneBrick =
      static_cast<std::int64_t>(scene.cache->level(2).get({0, 0, {0, 0, 0}})->byteSize());
  BrickCache small(*scene.store, oneBrick);
  GpuMemoryAccount account("small cache", std::int64_t{512} << 20);
  AdaptiveRenderer renderer(CpuBackendOptions{2}, account, small, settingsWith(true, 1));
  AdaptiveFrameStats stats;
  Image image;
  int frames = 0;
  do {
    image = renderer.frame(r, 0.1 * frames++, &stats);
    if (frames == 1) {
      EXPECT_EQ(stats.level, 3); // coarse first all the same
    }
  } while (!stats.refined && frames < 50);
  EXPECT_TRUE(stats.refined);
  EXPECT_FALSE(stats.streaming);
  EXPECT_EQ(stats.level, 2);
  EXPECT_LE(compareImages(image, levelImage(scene, 2, r, Method::Ipbr, 1)).maxError, kRounding);
  EXPECT_LE(frames, 4); // a first coarse frame, at most two waits, then the level read at once
}

TEST(AdaptiveLod, TheStochasticLodFramesErrorIsWithinOneDecibelOfTheLevelZeroFramesNoise) {
  LodScene scene;
  const int n = 4;
  const AdaptiveFrameRequest r = requestFor(scene, ModeRequest::Ipbr, IpbrEstimator::Stochastic, 1);
  const Image truth = renderReference(*scene.cache, 0, scene.layers, {}, r.camera, r.render.base);
  double psnr[2] = {0.0, 0.0};
  for (const bool lod : {false, true}) {
    GpuMemoryAccount account("lod", std::int64_t{512} << 20);
    AdaptiveRenderer renderer(CpuBackendOptions{2}, account, *scene.cache, settingsWith(lod, n));
    AdaptiveFrameStats stats;
    const Image image = refine(renderer, r, Method::Ipbr, stats);
    ASSERT_EQ(stats.ensembles, n);
    EXPECT_EQ(stats.level, lod ? 2 : 0);
    psnr[lod ? 1 : 0] = compareImages(image, truth).psnr;
  }
  std::cout << "  stochastic N " << n << " against the level-0 reference: level 0 " << psnr[0] << " dB, LOD (level 2) "
            << psnr[1] << " dB\n";
  EXPECT_GE(psnr[1], psnr[0] - 1.0);
}

TEST(AdaptiveLod, OpbrGeneratesFromTheLevelMatchingTheParticleDiameter) {
  LodScene scene;
  const int lr = 2;
  AdaptiveFrameRequest r = requestFor(scene, ModeRequest::Opbr, IpbrEstimator::Stochastic, lr);
  // The automatic radius: half a pixel at the volume's centre, 2 voxels; diameter 4: level 2.
  GpuMemoryAccount account("lod", std::int64_t{512} << 20);
  AdaptiveRenderer renderer(CpuBackendOptions{2}, account, *scene.cache, settingsWith(true, lr));
  AdaptiveFrameStats stats;
  const Image image = refine(renderer, r, Method::Opbr, stats);
  EXPECT_EQ(stats.level, 2);
  EXPECT_GT(stats.particles, 0);
  // The sets are CpuRenderer's from level 2 at the same radius and seed.
  r.render.particles.radius = bucketParticleRadius(defaultParticleRadius(r.camera, kWidth, kHeight,
                                                                         scene.store->info().grid));
  EXPECT_DOUBLE_EQ(r.render.particles.radius, 2.0);
  const ImageDifference same = compareImages(image, levelImage(scene, 2, r, Method::Opbr, lr));
  EXPECT_LE(same.maxError, kRounding);

  GpuMemoryAccount accountOff("lod off", std::int64_t{512} << 20);
  AdaptiveRenderer off(CpuBackendOptions{2}, accountOff, *scene.cache, settingsWith(false, lr));
  AdaptiveFrameStats statsOff;
  (void)refine(off, requestFor(scene, ModeRequest::Opbr, IpbrEstimator::Stochastic, lr), Method::Opbr, statsOff);
  EXPECT_EQ(statsOff.level, 0);
  std::cout << "  O-PBR Lr " << lr << ": " << stats.particles << " particles from level 2, " << statsOff.particles
            << " from level 0\n";
}

} // namespace
} // namespace apbr::renderer
