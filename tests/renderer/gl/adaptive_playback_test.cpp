// AdaptiveRenderer's particle caches and time-series playback on llvmpipe, O-PBR playback forced
// (where I-PBR fits, playback draws it: tests/renderer/adaptive/playback_method_test.cpp): the
// first playing frame waits, later ones never do (a step not ready shows the newest ready one and
// is counted), prefetched steps become ready, a played step's frame is the offline render of
// that step, a TF change of one layer regenerates only that layer's sets, the automatic radius is
// bucketed so a zoom in / out / in reuses sets, the disk cache serves a new renderer, and an
// unreadable brick fails its frame only.
#include "adaptive_series_scene.hpp"
#include "require_gpu.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "test_support.hpp"

#include <chrono>
#include <gtest/gtest.h>
#include <iostream>
#include <thread>

namespace apbr::renderer {
namespace {

constexpr int kSize = 32;
constexpr int kSets = 4; // Lr
constexpr std::int64_t kSteps = 4;

Camera viewFrom(double distance, double fov = 30.0) {
  Camera camera;
  camera.eye = glm::dvec3(0.0, 0.0, distance);
  camera.target = glm::dvec3(0.0);
  camera.fovYDegrees = fov;
  camera.nearPlane = 0.5;
  camera.farPlane = 1000.0;
  return camera;
}

AdaptiveRendererSettings settings() {
  AdaptiveRendererSettings s;
  s.policy.minDwellSeconds = 0.0;
  s.refinement.movingEnsembles = 1;
  s.refinement.stillEnsemblesPerFrame = kSets;
  s.refinement.targetEnsembles = kSets;
  s.refinement.maxEnsembles = 64;
  return s;
}

AdaptiveFrameRequest request(std::vector<FieldLayer> layers, const Camera& camera, std::int64_t step) {
  AdaptiveFrameRequest r;
  r.camera = camera;
  r.step = step;
  r.layers = std::move(layers);
  r.render.base.width = r.render.base.height = kSize;
  r.render.base.threads = 2;
  r.render.ensembles = kSets;
  r.render.particles.radius = 0.75;
  return r;
}

/// Waits (at most `limitSeconds`) until the renderer says `step` is ready; the bound only keeps
/// a broken generator from hanging the suite.
bool waitReady(const AdaptiveRenderer& renderer, const AdaptiveFrameRequest& r, std::int64_t step,
               double limitSeconds = 60.0) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::duration<double>(limitSeconds);
  while (!renderer.stepReady(r, step)) {
    if (std::chrono::steady_clock::now() > end) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
  }
  return true;
}

/// Renders the request until its refinement target is reached (O-PBR makes set e when ensemble
/// e is first drawn, so the sets of a view exist once it is refined); `t` advances the clock.
Image settle(AdaptiveRenderer& renderer, const AdaptiveFrameRequest& r, double& t, AdaptiveFrameStats& stats) {
  Image image = renderer.frame(r, t, &stats);
  for (int i = 0; i < 64 && !stats.refined; ++i) image = renderer.frame(r, t += 0.01, &stats);
  EXPECT_TRUE(stats.refined);
  return image;
}

struct Series {
  std::unique_ptr<MemoryDataset> data = makeSeries(32, kSteps);
  BrickCache cache{*data, std::int64_t{1} << 28};
  std::vector<FieldLayer> layers{{0, seriesTf(0.1)}};
};

TEST(AdaptivePlayback, AStepNotReadyShowsTheNewestReadyOneAndIsCounted) {
  REQUIRE_GPU();
  GpuContext context;
  Series series;
  GpuMemoryAccount account("playback", std::int64_t{256} << 20);
  AdaptiveRenderer renderer(context, account, series.cache, settings());
  AdaptiveFrameRequest r = request(series.layers, viewFrom(80.0), 0);
  r.playing = true;
  r.mode = ModeRequest::Opbr; // O-PBR playback: the sets the step generator makes
  AdaptiveFrameStats stats;
  renderer.frame(r, 0.0, &stats); // the first frame waits for its step
  EXPECT_EQ(stats.step, 0);
  EXPECT_EQ(stats.method, GpuMethod::Opbr);
  EXPECT_EQ(stats.stepsSkipped, 0);
  // The frame waits for set 0 only (set e is drawn when ensemble e is); the background job may
  // still be making the step's other sets.
  EXPECT_GE(stats.particleCacheMisses, 1);
  EXPECT_LE(stats.particleCacheMisses, kSets);

  // Step 3 was never asked for: not ready, so step 0 comes again and the skip is counted.
  r.step = 3;
  ASSERT_FALSE(renderer.stepReady(r, 3));
  renderer.frame(r, 0.1, &stats);
  EXPECT_EQ(stats.step, 0);
  EXPECT_EQ(stats.stepsSkipped, 1);
  // The background generator makes it; then it is shown.
  ASSERT_TRUE(waitReady(renderer, r, 3));
  // Step 0's later sets were made by the background job or by the frame that drew them first,
  // whichever came first (the cache makes each once): so only the total of misses is fixed, and
  // that the frame of step 3 took its sets from the cache.
  const std::int64_t hitsBefore = stats.particleCacheHits;
  renderer.frame(r, 0.2, &stats);
  EXPECT_EQ(stats.step, 3);
  EXPECT_EQ(stats.stepsSkipped, 1);
  EXPECT_EQ(stats.particleCacheMisses, 2 * kSets) << "each set of steps 0 and 3 made once";
  EXPECT_GE(stats.particleCacheHits, hitsBefore + 1) << "step 3's sets came from the cache";
}

TEST(AdaptivePlayback, PlayingThroughTheSeriesCountsEverySkipAndNeverShowsAStepNotAskedFor) {
  REQUIRE_GPU();
  GpuContext context;
  Series series;
  GpuMemoryAccount account("playback", std::int64_t{256} << 20);
  AdaptiveRendererSettings s = settings();
  s.prefetchSteps = 2;
  AdaptiveRenderer renderer(context, account, series.cache, s);
  AdaptiveFrameRequest r = request(series.layers, viewFrom(80.0), 0);
  r.playing = true;
  r.mode = ModeRequest::Opbr; // O-PBR playback: the sets the step generator makes
  std::int64_t skipped = 0, lastShown = -1;
  AdaptiveFrameStats stats;
  for (int frame = 0; frame < 12; ++frame) {
    r.step = std::min<std::int64_t>(frame / 2, kSteps - 1);
    r.upcomingSteps.clear();
    for (std::int64_t t = r.step + 1; t < kSteps; ++t) r.upcomingSteps.push_back(t);
    renderer.frame(r, 0.05 * frame, &stats);
    EXPECT_LE(stats.step, r.step);
    EXPECT_GE(stats.step, lastShown) << "playback never goes back";
    if (stats.step != r.step) ++skipped;
    lastShown = stats.step;
    EXPECT_EQ(stats.stepsSkipped, skipped);
    EXPECT_EQ(stats.method, GpuMethod::Opbr);
    EXPECT_LE(stats.used, stats.budget);
  }
  // The last step is made in the background and then shown; no set is ever made twice (a step
  // the clock passed before it was done may be dropped: stale work is dropped on purpose).
  ASSERT_TRUE(waitReady(renderer, r, kSteps - 1));
  renderer.frame(r, 1.0, &stats);
  EXPECT_EQ(stats.step, kSteps - 1);
  EXPECT_LE(stats.particleCacheMisses, kSteps * kSets);
  EXPECT_GE(stats.particleCacheMisses, 2 * kSets); // the first and the last step at least
  std::cout << "  12 playing frames: " << skipped << " showed an older step\n";
}

TEST(AdaptivePlayback, AReadyStepAheadOfTheRequestIsNotShownInstead) {
  REQUIRE_GPU();
  GpuContext context;
  Series series;
  GpuMemoryAccount account("playback", std::int64_t{256} << 20);
  AdaptiveRenderer renderer(context, account, series.cache, settings());
  AdaptiveFrameRequest r = request(series.layers, viewFrom(80.0), 0);
  r.playing = true;
  r.mode = ModeRequest::Opbr; // O-PBR playback: the sets the step generator makes
  r.upcomingSteps = {3};
  AdaptiveFrameStats stats;
  renderer.frame(r, 0.0, &stats);
  ASSERT_TRUE(waitReady(renderer, r, 3)); // made ahead, e.g. for a loop
  r.step = 1;                             // not ready: the newest ready step not after it is 0
  r.upcomingSteps.clear();
  renderer.frame(r, 0.1, &stats);
  EXPECT_EQ(stats.step, 0);
  EXPECT_EQ(stats.stepsSkipped, 1);
}

TEST(AdaptivePlayback, APlayedStepsFrameIsTheOfflineRenderOfThatStep) {
  REQUIRE_GPU();
  GpuContext context;
  Series series;
  GpuMemoryAccount account("playback", std::int64_t{256} << 20);
  AdaptiveRenderer renderer(context, account, series.cache, settings());
  AdaptiveFrameRequest r = request(series.layers, viewFrom(70.0), 0);
  r.playing = true;
  r.mode = ModeRequest::Opbr; // O-PBR playback: the sets the step generator makes
  r.upcomingSteps = {2};
  AdaptiveFrameStats stats;
  renderer.frame(r, 0.0, &stats);
  ASSERT_TRUE(waitReady(renderer, r, 2));
  r.step = 2;
  Image played;
  for (int frame = 0; frame < 4 && !stats.refined; ++frame) played = renderer.frame(r, 0.1 * (frame + 1), &stats);
  ASSERT_EQ(stats.step, 2);
  ASSERT_TRUE(stats.refined);
  ASSERT_EQ(stats.ensembles, kSets);

  // Offline: GpuRenderer's O-PBR with the same Lr and seed draws the same particles (generated
  // uncached, all layers at once), so only float rounding may differ.
  GpuMemoryAccount offlineAccount("offline", std::int64_t{256} << 20);
  GpuRenderer offline(context, offlineAccount);
  GpuRenderSettings g = r.render;
  g.method = GpuMethod::Opbr;
  const Image expected = offline.render(series.cache, 2, series.layers, {}, r.camera, g);
  const Image otherStep = offline.render(series.cache, 1, series.layers, {}, r.camera, g);
  g.seed = 99; // independent particles of the same step: the estimator's own noise
  const Image otherSeed = offline.render(series.cache, 2, series.layers, {}, r.camera, g);
  const double same = compareImages(played, expected).psnr;
  const double noise = compareImages(otherSeed, expected).psnr;
  const double step = compareImages(otherStep, expected).psnr;
  std::cout << "  played step 2 against offline step 2: PSNR " << same << " dB; another seed: " << noise
            << " dB; offline step 1: " << step << " dB\n";
  EXPECT_GT(same, 50.0) << "the cached sets are the generator's own";
  EXPECT_GT(same, noise + 10.0);
  EXPECT_LT(step, same - 10.0) << "the steps differ, so the comparison could fail";
}

TEST(AdaptiveCaches, ATfChangeOfOneLayerRegeneratesOnlyThatLayersSets) {
  REQUIRE_GPU();
  GpuContext context;
  Series series;
  GpuMemoryAccount account("caches", std::int64_t{256} << 20);
  AdaptiveRenderer renderer(context, account, series.cache, settings());
  std::vector<FieldLayer> layers{{0, seriesTf(0.1)}, {0, seriesTf(0.5, 0.5)}};
  AdaptiveFrameRequest r = request(layers, viewFrom(80.0), 0);
  r.mode = ModeRequest::Opbr;
  AdaptiveFrameStats stats;
  double t = 0.0;
  settle(renderer, r, t, stats);
  EXPECT_EQ(stats.particleCacheMisses, 2 * kSets);
  EXPECT_EQ(stats.particleCacheHits, 0);
  const std::int64_t particlesBefore = stats.particles;

  r.layers[1].tf = seriesTf(0.5, 0.8); // layer 1 denser: new sets for it only
  settle(renderer, r, t += 0.1, stats);
  EXPECT_EQ(stats.particleCacheMisses, 3 * kSets);
  EXPECT_EQ(stats.particleCacheHits, kSets);
  EXPECT_GT(stats.particles, particlesBefore);

  r.layers[1].tf = seriesTf(0.5, 0.5); // back: both layers cached
  settle(renderer, r, t += 0.1, stats);
  EXPECT_EQ(stats.particleCacheMisses, 3 * kSets);
  EXPECT_EQ(stats.particleCacheHits, 3 * kSets);
  EXPECT_EQ(stats.particles, particlesBefore);
}

TEST(AdaptiveCaches, AutoRadiusIsBucketedSoAZoomInOutInReusesTheSets) {
  REQUIRE_GPU();
  GpuContext context;
  Series series;
  GpuMemoryAccount account("caches", std::int64_t{256} << 20);
  AdaptiveRenderer renderer(context, account, series.cache, settings());
  AdaptiveFrameRequest r = request(series.layers, viewFrom(60.0), 0);
  r.mode = ModeRequest::Opbr;
  r.render.particles.radius = 0.0;
  const GridGeometry& grid = series.data->info().grid;
  AdaptiveFrameStats stats;
  std::int64_t misses = 0;
  std::vector<double> distances{60.0, 61.0, 130.0, 60.0, 130.0};
  std::vector<std::int64_t> expectedNew{kSets, -1, kSets, 0, 0}; // -1: depends on the bucket edge
  for (std::size_t i = 0; i < distances.size(); ++i) {
    r.camera = viewFrom(distances[i]);
    double t = double(i);
    settle(renderer, r, t, stats);
    const std::int64_t fresh = stats.particleCacheMisses - misses;
    misses = stats.particleCacheMisses;
    const double exact = defaultParticleRadius(r.camera, kSize, kSize, grid);
    if (expectedNew[i] >= 0) {
      EXPECT_EQ(fresh, expectedNew[i]) << "distance " << distances[i];
    } else {
      const bool sameBucket = bucketParticleRadius(exact) ==
                              bucketParticleRadius(defaultParticleRadius(viewFrom(60.0), kSize, kSize, grid));
      EXPECT_EQ(fresh, sameBucket ? 0 : kSets);
    }
  }
  EXPECT_EQ(stats.particleCacheHits, 2 * kSets) << "the returns to 60 and 130 found their sets";
}

TEST(AdaptiveCaches, TheDiskCacheServesANewRenderer) {
  REQUIRE_GPU();
  GpuContext context;
  Series series;
  test::TempDir dir;
  AdaptiveRendererSettings s = settings();
  s.particleCacheDirectory = (dir / "particles").string();
  s.particleDiskCacheBytes = std::int64_t{64} << 20;
  AdaptiveFrameRequest r = request(series.layers, viewFrom(80.0), 1);
  r.mode = ModeRequest::Opbr;
  Image first;
  {
    GpuMemoryAccount account("disk", std::int64_t{256} << 20);
    AdaptiveRenderer renderer(context, account, series.cache, s);
    AdaptiveFrameStats stats;
    double t = 0.0;
    first = settle(renderer, r, t, stats);
    EXPECT_EQ(stats.particleCacheMisses, kSets);
    EXPECT_GT(stats.particleCache.diskBytes, 0);
    EXPECT_LE(stats.particleCache.diskBytes, s.particleDiskCacheBytes);
  }
  GpuMemoryAccount account("disk", std::int64_t{256} << 20);
  AdaptiveRenderer renderer(context, account, series.cache, s);
  AdaptiveFrameStats stats;
  double t = 0.0;
  const Image again = settle(renderer, r, t, stats);
  EXPECT_EQ(stats.particleCacheMisses, 0);
  EXPECT_EQ(stats.particleCache.diskHits, kSets);
  EXPECT_GT(compareImages(first, again).psnr, 60.0) << "the same particles";
}

TEST(AdaptiveCaches, FramesBridgingASwitchToIpbrKeepTheResidentParticlesThroughAZoom) {
  REQUIRE_GPU();
  GpuContext context;
  Series series;
  GpuMemoryAccount account("caches", std::int64_t{256} << 20); // everything fits: I-PBR is wanted at once
  AdaptiveRendererSettings s = settings();
  s.uploadsPerFrame = 1; // so the switch takes a frame per brick, O-PBR frames in between
  AdaptiveRenderer renderer(context, account, series.cache, s);
  AdaptiveFrameRequest r = request(series.layers, viewFrom(60.0), 0);
  r.render.particles.radius = 0.0;
  AdaptiveFrameStats stats;
  renderer.frame(r, 0.0, &stats);
  ASSERT_EQ(stats.method, GpuMethod::Opbr);
  ASSERT_EQ(stats.preparing, GpuMethod::Ipbr);
  const std::int64_t misses = stats.particleCacheMisses;
  const GridGeometry& grid = series.data->info().grid;
  ASSERT_NE(bucketParticleRadius(defaultParticleRadius(viewFrom(60.0), kSize, kSize, grid)),
            bucketParticleRadius(defaultParticleRadius(viewFrom(130.0), kSize, kSize, grid)));
  int bridging = 0;
  for (int i = 1; i < 200 && stats.method == GpuMethod::Opbr; ++i) {
    r.camera = viewFrom(i % 2 ? 130.0 : 60.0); // zooming while the bricks stream in
    renderer.frame(r, 0.1 * i, &stats);
    if (stats.method == GpuMethod::Opbr) {
      ++bridging;
      EXPECT_EQ(stats.particleCacheMisses, misses) << "no new sets for a frame that only bridges the switch";
    }
  }
  EXPECT_EQ(stats.method, GpuMethod::Ipbr);
  EXPECT_GT(bridging, 2);
}

TEST(AdaptiveErrors, AnUnreadableBrickFailsThatFrameAndTheRendererStaysUsable) {
  REQUIRE_GPU();
  GpuContext context;
  auto data = makeSeries(32, 3);
  FlakySource flaky(*data);
  BrickCache cache(flaky, std::int64_t{1} << 28);
  GpuMemoryAccount account("errors", std::int64_t{256} << 20);
  AdaptiveRendererSettings s = settings();
  s.uploadsPerFrame = 1 << 20; // the forced switch to I-PBR completes in its first frame
  AdaptiveRenderer renderer(context, account, cache, s);
  const std::vector<FieldLayer> layers{{0, seriesTf(0.1)}};
  double now = 0.0;
  // Renders until the refinement target: images to compare whatever the frames before did.
  auto refined = [&](const AdaptiveFrameRequest& r, AdaptiveFrameStats& stats) {
    Image image;
    for (int i = 0; i < 16; ++i) {
      image = renderer.frame(r, now += 0.1, &stats);
      if (stats.refined) break;
    }
    EXPECT_TRUE(stats.refined);
    return image;
  };
  for (ModeRequest mode : {ModeRequest::Opbr, ModeRequest::Ipbr}) {
    AdaptiveFrameRequest r = request(layers, viewFrom(80.0), 0);
    r.mode = mode;
    r.render.estimator = IpbrEstimator::Expected;
    AdaptiveFrameStats stats;
    const Image good = refined(r, stats);
    const GpuMethod method = stats.method;
    // A step whose bricks the host cache never held (each mode its own), so the source is read.
    const std::int64_t failing = mode == ModeRequest::Opbr ? 1 : 2;
    EXPECT_EQ(method, mode == ModeRequest::Opbr ? GpuMethod::Opbr : GpuMethod::Ipbr);
    flaky.failingStep = failing;
    r.step = failing;
    try {
      renderer.frame(r, now += 0.1, &stats);
      ADD_FAILURE() << "a missing brick must fail the frame";
    } catch (const DataError& e) {
      EXPECT_NE(std::string(e.what()).find("step " + std::to_string(failing)), std::string::npos) << e.what();
      EXPECT_NE(std::string(e.what()).find("missing"), std::string::npos) << e.what();
    }
    EXPECT_LE(account.used(), account.limit());
    r.step = 0; // the renderer goes on with what it can read
    const Image after = refined(r, stats);
    EXPECT_EQ(stats.step, 0);
    EXPECT_EQ(stats.method, method);
    EXPECT_TRUE(stats.fallback.empty()) << stats.fallback;
    EXPECT_GT(compareImages(good, after).psnr, 50.0) << "the same frame as before the error";
    flaky.failingStep = -1; // and once the file is back, with the step that failed
    r.step = failing;
    const Image back = refined(r, stats);
    EXPECT_EQ(stats.step, failing);
    EXPECT_LT(compareImages(good, back).psnr, 40.0) << "that step differs from step 0";
  }
}

TEST(AdaptiveErrors, AStepWhoseBricksFailWhilePlayingReportsTheError) {
  REQUIRE_GPU();
  GpuContext context;
  auto data = makeSeries(32, 3);
  FlakySource flaky(*data);
  BrickCache cache(flaky, std::int64_t{1} << 28);
  GpuMemoryAccount account("errors", std::int64_t{256} << 20);
  AdaptiveRenderer renderer(context, account, cache, settings());
  AdaptiveFrameRequest r = request({{0, seriesTf(0.1)}}, viewFrom(80.0), 0);
  r.playing = true;
  r.mode = ModeRequest::Opbr; // O-PBR playback: the sets the step generator makes
  flaky.failingStep = 2;
  r.upcomingSteps = {2};
  AdaptiveFrameStats stats;
  renderer.frame(r, 0.0, &stats);
  // The generator fails on step 2 in the background; asking for it then names the problem.
  r.step = 2;
  r.upcomingSteps.clear();
  bool reported = false;
  for (int i = 0; i < 3000 && !reported; ++i) {
    try {
      renderer.frame(r, 0.1, &stats);
      EXPECT_EQ(stats.step, 0);
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    } catch (const DataError& e) {
      reported = true;
      EXPECT_NE(std::string(e.what()).find("step 2"), std::string::npos) << e.what();
    }
  }
  EXPECT_TRUE(reported);
  r.step = 1; // the other steps still play
  renderer.frame(r, 0.2, &stats);
  EXPECT_EQ(stats.step, 0);
  ASSERT_TRUE(waitReady(renderer, r, 1));
  renderer.frame(r, 0.3, &stats);
  EXPECT_EQ(stats.step, 1);
  flaky.failingStep = -1; // the file is back: step 2 is made again and plays
  r.step = 2;
  renderer.frame(r, 0.4, &stats);
  ASSERT_TRUE(waitReady(renderer, r, 2));
  renderer.frame(r, 0.5, &stats);
  EXPECT_EQ(stats.step, 2);
}

} // namespace
} // namespace apbr::renderer
