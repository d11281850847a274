// Frustum-limited I-PBR residency (renderer/src/gl/brick_residency.hpp): S_D as estimated is
// exactly what the residency charges, a zoomed-in view uploads only its visible bricks and still
// renders the reference's image, and bricks leaving the view stay resident for the next zoom.
#include "adaptive_test_scene.hpp"
#include "require_gpu.hpp"
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "gl/ipbr_pass.hpp"
#include "estimator_bounds.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>

#include <iostream>
#include <string>

namespace apbr::renderer {
namespace {

constexpr int kSize = 40;

std::vector<std::int64_t> visibleOf(const AdaptiveScene& scene, const Camera& camera, const BrickOccupancy& occupancy) {
  return FrustumQuery(camera, kSize, kSize, scene.data->info().grid).visibleBricks(occupancy);
}

TEST(AdaptiveResidency, EstimatedDataBytesAreTheBricksChargeOfAFreshResidency) {
  REQUIRE_GPU();
  GpuContext context;
  AdaptiveScene scene;
  const BrickOccupancy occupancy(*scene.data, 0, scene.layers);
  for (const Camera& camera : {AdaptiveScene::camera(150.0), AdaptiveScene::camera(40.0, 20.0), AdaptiveScene::camera(8.0, 40.0)}) {
    GpuMemoryAccount account("residency", std::int64_t{256} << 20);
    const FrustumQuery frustum(camera, kSize, kSize, scene.data->info().grid);
    const ResidencyEstimate estimate = estimateResidency(scene.data->info(), scene.layers, occupancy, frustum, account);
    gl::IpbrPass pass(account);
    GpuRenderStats stats;
    EXPECT_EQ(pass.prepareVisible(*scene.cache, 0, scene.layers, occupancy, frustum.visibleBricks(occupancy), -1, stats), 0);
    EXPECT_TRUE(pass.complete());
    EXPECT_EQ(account.used(GpuMemoryUse::Bricks), estimate.dataBytes) << "camera distance " << camera.eye.z;
    EXPECT_EQ(pass.bytes(), estimate.dataBytes);
    EXPECT_EQ(pass.residentBricks(), estimate.residentSlots);
  }
}

TEST(AdaptiveResidency, AZoomedInViewUploadsFewerBricksAndMatchesTheReference) {
  REQUIRE_GPU();
  GpuContext context;
  AdaptiveScene scene;
  const BrickOccupancy occupancy(*scene.data, 0, scene.layers);
  struct View {
    const char* name;
    Camera camera;
  };
  Camera oblique = AdaptiveScene::camera(30.0, 20.0);
  oblique.eye = glm::dvec3(25.0, 15.0, 20.0);
  oblique.target = glm::dvec3(5.0, -3.0, 2.0);
  // Zoomed in from outside; the eye inside the volume (the near plane cuts it); an oblique view
  // whose frustum edges cross bricks at every angle.
  for (const View& view : {View{"zoomed", AdaptiveScene::camera(30.0, 25.0)}, View{"inside", AdaptiveScene::camera(8.0, 40.0)},
                           View{"oblique", oblique}}) {
    GpuMemoryAccount account("residency", std::int64_t{256} << 20);
    AdaptiveRendererSettings settings;
    settings.refinement.movingEnsembles = settings.refinement.stillEnsemblesPerFrame = 1;
    settings.refinement.targetEnsembles = settings.refinement.maxEnsembles = 1;
    settings.uploadsPerFrame = 1 << 20;
    AdaptiveRenderer renderer(context, account, *scene.cache, settings);
    AdaptiveFrameRequest request;
    request.camera = view.camera;
    request.layers = scene.layers;
    request.mode = ModeRequest::Ipbr;
    request.render.base.width = request.render.base.height = kSize;
    request.render.base.threads = 2;
    request.render.estimator = IpbrEstimator::Expected;
    AdaptiveFrameStats stats;
    const Image actual = renderer.frame(request, 0.0, &stats);
    ASSERT_EQ(stats.method, GpuMethod::Ipbr) << stats.fallback;
    EXPECT_EQ(stats.residentBricks, stats.visibleBricks);
    EXPECT_EQ(stats.brickBytes, stats.dataBytes) << "S_D is what the render charged";
    EXPECT_EQ(account.used(GpuMemoryUse::Bricks), stats.dataBytes);
    EXPECT_LT(stats.residentBricks, occupancy.occupiedCount());
    if (std::string(view.name) == "zoomed") {
      EXPECT_LT(stats.residentBricks, occupancy.occupiedCount() / 2);
    }
    const Image expected = renderReference(*scene.cache, 0, scene.layers, {}, request.camera, request.render.base);
    const ImageDifference d = compareImages(actual, expected);
    std::cout << "  " << view.name << ": " << stats.residentBricks << " of " << occupancy.occupiedCount()
              << " occupied bricks resident; I-PBR against the reference: PSNR " << d.psnr << " dB\n";
    // The expected estimator: measured 131.2 to 134.3 dB over the three views.
    if (d.psnr < test::kExpectedEstimatorDb) {
      const std::string base = (test::testOutputDir() / (std::string("adaptive_") + view.name)).string();
      writeImage(actual, base + "_actual.exr");
      writeImage(expected, base + "_expected.exr");
      writeImage(differenceImage(actual, expected), base + "_difference.png");
      ADD_FAILURE() << view.name << ": PSNR " << d.psnr << " dB; images written to " << base << "_*";
    }
  }
}

TEST(AdaptiveResidency, ZoomingOutAndBackInReusesTheResidentBricks) {
  REQUIRE_GPU();
  GpuContext context;
  AdaptiveScene scene;
  GpuMemoryAccount account("residency", std::int64_t{256} << 20);
  const BrickOccupancy occupancy(*scene.data, 0, scene.layers);
  const std::vector<std::int64_t> zoomed = visibleOf(scene, AdaptiveScene::camera(30.0, 25.0), occupancy);
  const std::vector<std::int64_t> whole = visibleOf(scene, AdaptiveScene::camera(150.0), occupancy);
  ASSERT_LT(zoomed.size(), whole.size());
  gl::IpbrPass pass(account);
  GpuRenderStats stats;
  auto show = [&](const std::vector<std::int64_t>& visible) {
    const std::int64_t before = pass.uploadedBricks();
    EXPECT_EQ(pass.prepareVisible(*scene.cache, 0, scene.layers, occupancy, visible, -1, stats), 0);
    return pass.uploadedBricks() - before;
  };
  EXPECT_EQ(show(zoomed), static_cast<std::int64_t>(zoomed.size()));
  EXPECT_EQ(show(whole), static_cast<std::int64_t>(whole.size() - zoomed.size())) << "the zoomed-in bricks stay";
  EXPECT_EQ(show(zoomed), 0) << "zooming in again: all resident";
  EXPECT_EQ(show(whole), 0) << "and out again: the bricks that left the view stayed";
  EXPECT_EQ(pass.residentBricks(), static_cast<std::int64_t>(whole.size()));
  EXPECT_EQ(pass.bytes(), account.used(GpuMemoryUse::Bricks));
}

TEST(AdaptiveResidency, AFullGroupEvictsTheLeastRecentlyVisibleBricksFirst) {
  REQUIRE_GPU();
  GpuContext context;
  AdaptiveScene scene;
  GpuMemoryAccount account("residency", std::int64_t{256} << 20);
  const BrickOccupancy occupancy(*scene.data, 0, scene.layers);
  std::vector<std::int64_t> occupied;
  for (std::int64_t b = 0; b < occupancy.grid().count(); ++b)
    if (occupancy.occupied(occupancy.grid().fromLinear(b))) occupied.push_back(b);
  ASSERT_GE(occupied.size(), 12u);
  const std::vector<std::int64_t> a(occupied.begin(), occupied.begin() + 4), b(occupied.begin() + 4, occupied.begin() + 8),
      c(occupied.begin() + 8, occupied.begin() + 12);
  std::vector<std::int64_t> ab = a;
  ab.insert(ab.end(), b.begin(), b.end());
  gl::IpbrPass pass(account);
  GpuRenderStats stats;
  auto show = [&](const std::vector<std::int64_t>& visible) {
    const std::int64_t before = pass.uploadedBricks();
    pass.prepareVisible(*scene.cache, 0, scene.layers, occupancy, visible, -1, stats);
    return pass.uploadedBricks() - before;
  };
  EXPECT_EQ(show(ab), 8);  // eight slots
  EXPECT_EQ(show(b), 0);   // a is now the least recently visible
  EXPECT_EQ(show(a), 0);   // ... and now b
  EXPECT_EQ(show(c), 4);   // c takes the slots of b (last visible before a)
  EXPECT_EQ(show(a), 0) << "a stayed: b was evicted";
  EXPECT_EQ(show(b), 4) << "b was evicted";
  EXPECT_EQ(pass.residentBricks(), 8);
}

} // namespace
} // namespace apbr::renderer
