// Levels of detail on the GL back end (issue 15 item 2): the adaptive controller on GL draws the
// level the choice names (the same as on the CPU back end) with that level's bricks and box, so
// its exact (expected-estimator) image is the reference's image of that level; O-PBR generates
// from the level of the particle's diameter.
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "estimator_bounds.hpp"
#include "lod_scene.hpp"

#include <gtest/gtest.h>

#include <iostream>

namespace apbr::renderer {
namespace {

using test_scenes::kLodHeight;
using test_scenes::kLodWidth;
using test_scenes::LodScene;

AdaptiveRendererSettings lodSettings(bool lod) {
  AdaptiveRendererSettings s;
  s.policy.minDwellSeconds = 0.0;
  s.refinement.targetEnsembles = 1;
  s.lod.enabled = lod;
  return s;
}

AdaptiveFrameRequest lodRequest(const LodScene& scene, ModeRequest mode, IpbrEstimator estimator) {
  return test_scenes::lodRequest(scene, mode, estimator, 1, 5);
}

Image refined(AdaptiveRenderer& renderer, const AdaptiveFrameRequest& r, Method method, AdaptiveFrameStats& stats) {
  Image image;
  for (int frame = 0; frame < 32; ++frame) {
    image = renderer.frame(r, 0.1 * frame, &stats);
    if (stats.refined && stats.method == method) break;
  }
  EXPECT_EQ(stats.method, method);
  return image;
}

TEST(AdaptiveLodOnGl, AZoomedOutIpbrViewIsTheReferencesImageOfTheCoarseLevel) {
  LodScene scene;
  GpuContext context;
  GpuMemoryAccount account("lod", std::int64_t{512} << 20);
  AdaptiveRenderer renderer(context, account, *scene.cache, lodSettings(true));
  const AdaptiveFrameRequest r = lodRequest(scene, ModeRequest::Ipbr, IpbrEstimator::Expected);
  AdaptiveFrameStats stats;
  const Image image = refined(renderer, r, Method::Ipbr, stats);
  EXPECT_EQ(stats.backend, Backend::Gl);
  EXPECT_EQ(stats.level, 2);
  const Image level2 = renderReference(scene.cache->level(2), 0, scene.layers, {}, r.camera, r.render.base);
  const Image level0 = renderReference(*scene.cache, 0, scene.layers, {}, r.camera, r.render.base);
  const double toLevel2 = compareImages(image, level2).psnr, toLevel0 = compareImages(image, level0).psnr;
  std::cout << "  GL expected estimator with LOD: " << toLevel2 << " dB to level 2's reference, " << toLevel0
            << " dB to level 0's\n";
  EXPECT_GE(toLevel2, test::kExpectedEstimatorDb);
  EXPECT_LT(toLevel0, test::kExpectedEstimatorDb); // another level: not level 0's image

  GpuMemoryAccount accountOff("lod off", std::int64_t{512} << 20);
  AdaptiveRenderer off(context, accountOff, *scene.cache, lodSettings(false));
  AdaptiveFrameStats statsOff;
  const Image full = refined(off, r, Method::Ipbr, statsOff);
  EXPECT_EQ(statsOff.level, 0);
  EXPECT_GE(compareImages(full, level0).psnr, test::kExpectedEstimatorDb);
  EXPECT_GT(statsOff.dataBytes, 16 * stats.dataBytes);
}

TEST(AdaptiveLodOnGl, OpbrGeneratesFromTheLevelOfTheParticleDiameter) {
  LodScene scene;
  GpuContext context;
  GpuMemoryAccount account("lod", std::int64_t{512} << 20);
  AdaptiveRenderer renderer(context, account, *scene.cache, lodSettings(true));
  AdaptiveFrameStats stats;
  (void)refined(renderer, lodRequest(scene, ModeRequest::Opbr, IpbrEstimator::Stochastic), Method::Opbr, stats);
  EXPECT_EQ(stats.level, 2);
  EXPECT_GT(stats.particles, 0);
}

} // namespace
} // namespace apbr::renderer
