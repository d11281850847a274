// The out-of-core demonstration (issue 4): a dataset whose single step is at least 4x the GPU
// budget and whose steps together are at least 2x the host brick cache renders without failure
// across a zoom-in / zoom-out / zoom-in path and playback, the accounting checked after every
// frame. Small in absolute size (a 256 KiB budget) so that it runs in seconds on llvmpipe.
#include "adaptive_series_scene.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "require_gpu.hpp"

#include <gtest/gtest.h>
#include <iostream>

namespace apbr::renderer {
namespace {

TEST(AdaptiveOutOfCore, AStepFourTimesTheBudgetRendersAcrossZoomsAndPlayback) {
  REQUIRE_GPU();
  constexpr std::int64_t kEdge = 64, kSteps = 4;
  constexpr int kSize = 32;
  const auto data = makeSeries(kEdge, kSteps);
  const std::int64_t stepBytes = kEdge * kEdge * kEdge * 4; // float32 voxels
  const std::int64_t budget = stepBytes / 4;
  const std::int64_t hostLimit = kSteps * stepBytes / 2;
  BrickCache cache(*data, hostLimit);
  ASSERT_GE(stepBytes, 4 * budget);
  ASSERT_GE(kSteps * stepBytes, 2 * hostLimit);

  GpuContext context;
  GpuMemoryAccount account("out-of-core", budget);
  AdaptiveRendererSettings settings;
  settings.policy.minDwellSeconds = 0.0;
  settings.refinement.movingEnsembles = 1;
  settings.refinement.stillEnsemblesPerFrame = 2;
  settings.refinement.targetEnsembles = 4;
  settings.particleCacheBytes = std::int64_t{8} << 20;
  AdaptiveRenderer renderer(context, account, cache, settings);

  AdaptiveFrameRequest r;
  r.layers = {{0, seriesTf(0.1)}};
  r.render.base.width = r.render.base.height = kSize;
  r.render.base.threads = 2;
  r.render.ensembles = 2;
  r.render.particles.radius = 0.0; // automatic, bucketed
  r.render.estimator = IpbrEstimator::Expected;
  // Outside the volume at `distance` (> 0) looking at its centre, or (distance 0) inside it near
  // the -z face looking out through it: the zoomed-in view, a small fraction of the bricks.
  auto camera = [](double distance) {
    Camera c;
    c.eye = glm::dvec3(0.0, 0.0, distance > 0.0 ? distance : -16.0);
    c.target = glm::dvec3(0.0, 0.0, distance > 0.0 ? 0.0 : -100.0);
    c.fovYDegrees = 30.0;
    c.nearPlane = 0.5;
    c.farPlane = 1000.0;
    return c;
  };
  const std::vector<double> path{260.0, 180.0, 120.0, 60.0, 0.0, 0.0, 0.0, // zoom in
                                 60.0,  120.0, 260.0,                      // out
                                 120.0, 60.0,  0.0,   0.0,  0.0};          // in again
  double now = 0.0;
  int frames = 0, ipbrFrames = 0, opbrFrames = 0, refused = 0;
  std::int64_t peak = 0;
  AdaptiveFrameStats stats;
  auto check = [&](const Image& image) {
    ++frames;
    ASSERT_EQ(image.width, kSize);
    EXPECT_LE(stats.used, stats.budget);
    EXPECT_LE(account.used(), budget);
    EXPECT_EQ(stats.budget, budget);
    EXPECT_LE(cache.stats().bytes, hostLimit);
    peak = std::max(peak, stats.used);
    (stats.method == GpuMethod::Ipbr ? ipbrFrames : opbrFrames)++;
    if (stats.fallback.find("refused by the budget") != std::string::npos) ++refused;
  };
  for (std::int64_t step : {std::int64_t{0}, std::int64_t{1}}) {
    r.step = step;
    for (double d : path) {
      r.camera = camera(d);
      check(renderer.frame(r, now += 0.1, &stats));
    }
  }
  // Playback over every step twice, zoomed out, then paused zoomed in on the last step.
  r.playing = true;
  r.camera = camera(260.0);
  for (int i = 0; i < 2 * kSteps; ++i) {
    r.step = i % kSteps;
    r.upcomingSteps = {(r.step + 1) % kSteps, (r.step + 2) % kSteps};
    check(renderer.frame(r, now += 0.1, &stats));
    EXPECT_EQ(stats.method, GpuMethod::Opbr);
  }
  r.playing = false;
  r.upcomingSteps.clear();
  for (double d : {120.0, 0.0, 0.0, 0.0, 0.0}) {
    r.camera = camera(d);
    check(renderer.frame(r, now += 0.1, &stats));
  }
  std::cout << "  " << frames << " frames (" << opbrFrames << " O-PBR, " << ipbrFrames << " I-PBR); budget " << budget
            << " B, peak charged " << peak << " B; step " << stepBytes << " B; host cache limit " << hostLimit << " B, "
            << cache.stats().evictions << " evictions; " << stats.stepsSkipped << " steps skipped; " << refused
            << " frames refused\n";
  EXPECT_GT(ipbrFrames, 0) << "the zoomed-in views stream their bricks to the GPU";
  EXPECT_GT(opbrFrames, 0);
  EXPECT_GT(cache.stats().evictions, 0) << "the host cache is smaller than the series";
  EXPECT_EQ(refused, 0) << "every frame rendered within the budget (coarser particles where needed)";
}

} // namespace
} // namespace apbr::renderer
