// I-PBR cut into slices of rows (IpbrPass, issue 16): the image does not depend on the slice
// size, not even when another frame on the same context binds its own program, images and
// buffers between two slices (what the server's GL turn does between sessions). The RNG is
// keyed per pixel, and the slices cover disjoint pixels, so "equal" here is bit for bit.
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "gl/ensemble_accumulator.hpp"
#include "gl/ensemble_loop.hpp"
#include "gl/ipbr_pass.hpp"
#include "gl/mesh_pass.hpp"
#include "gl/scene_buffers.hpp"
#include "gl/shader_shared.hpp"
#include "require_gpu.hpp"
#include "volume_scenes.hpp"

#include <gtest/gtest.h>

#include <cstring>
#include <functional>
#include <iostream>

namespace apbr::renderer {
namespace {

using namespace test_scenes;

// Neither side a multiple of the pixel group, so the last slice and the last group column are
// cut by the image.
constexpr int kWidth = 45, kHeight = 37;

struct Frame {
  Image image;
  int boundaries = 0; // betweenSlices calls
};

/// One frame of `ensembles` ensembles through an IpbrPass of `slicePixels` a slice (0: the
/// default), as ProgressiveGlBackend draws it; `atBoundary` runs at each slice boundary, after
/// which the frame's buffers are bound again.
Frame render(GpuMemoryAccount& account, TwoFieldScene& scene, IpbrEstimator estimator, int ensembles,
             std::int64_t slicePixels, std::uint32_t seed, const std::function<void()>& atBoundary = {}) {
  RenderSettings base;
  base.width = kWidth;
  base.height = kHeight;
  gl::IpbrPass pass(account, 0, slicePixels);
  const BrickOccupancy occupancy(scene.volume.cache->source(), 0, scene.layers);
  GpuRenderStats stats;
  pass.prepare(*scene.volume.cache, 0, scene.layers, occupancy, stats);
  gl::EnsembleAccumulator accumulator(account, kWidth, kHeight);
  accumulator.clear();
  gl::TransferFunctionBuffers tfBuffers(account, scene.layers);
  gl::FrameUniformBuffer uniforms(account);
  gl::MeshPass meshes(account, {});
  tfBuffers.bind();
  Frame frame;
  gl::drawEnsembles(accumulator, uniforms, meshes, scene.camera, scene.volume.cache->source().info().grid, base,
                    static_cast<int>(scene.layers.size()), gl::FrameKeys{seed, 0, 0, 0}, 0, ensembles, [&](int) {
                      pass.renderEnsemble(accumulator, meshes, estimator, [&] {
                        ++frame.boundaries;
                        if (atBoundary) atBoundary();
                        tfBuffers.bind();
                        uniforms.bind();
                      });
                    });
  frame.image = accumulator.resolve();
  return frame;
}

bool identical(const Image& a, const Image& b) {
  return a.width == b.width && a.height == b.height && a.rgba.size() == b.rgba.size() &&
         std::memcmp(a.rgba.data(), b.rgba.data(), a.rgba.size() * sizeof(float)) == 0;
}

class IpbrSlices : public ::testing::TestWithParam<IpbrEstimator> {};

TEST_P(IpbrSlices, ASlicedFrameEqualsTheUnslicedOneBitForBitWithAnotherFrameBetweenSlices) {
  REQUIRE_GPU();
  GpuContext context;
  GpuMemoryAccount account{"ipbr-slices-test", std::int64_t{256} << 20};
  TwoFieldScene scene;
  TwoFieldScene other(16); // another session's frame: its own bricks, buffers and images
  other.camera.fovYDegrees = 24.0;
  const IpbrEstimator estimator = GetParam();
  const int ensembles = estimator == IpbrEstimator::Stochastic ? 3 : 1;

  const Frame whole = render(account, scene, estimator, ensembles, 0, 7);
  EXPECT_EQ(whole.boundaries, 0) << "the default slice holds this small image whole";

  // One pixel group of rows a slice: 5 slices of 37 rows, 4 boundaries an ensemble.
  const std::int64_t onePixelGroupOfRows = std::int64_t{kWidth} * gl::kPixelGroupSize;
  int otherFrames = 0;
  const Frame sliced = render(account, scene, estimator, ensembles, onePixelGroupOfRows, 7, [&] {
    render(account, other, IpbrEstimator::Stochastic, 1, 0, 3);
    ++otherFrames;
  });
  const int slices = (kHeight + static_cast<int>(gl::kPixelGroupSize) - 1) / static_cast<int>(gl::kPixelGroupSize);
  EXPECT_EQ(sliced.boundaries, ensembles * (slices - 1));
  EXPECT_EQ(otherFrames, sliced.boundaries);
  EXPECT_TRUE(identical(sliced.image, whole.image)) << "slices and the frames between them changed the image";

  // A slice smaller than a row still covers whole pixel groups of rows: the same boundaries.
  EXPECT_EQ(render(account, scene, estimator, ensembles, 1, 7).boundaries, ensembles * (slices - 1));
  EXPECT_TRUE(identical(render(account, scene, estimator, ensembles, 1, 7).image, whole.image));

  // The test can fail: another seed gives another stochastic image.
  if (estimator == IpbrEstimator::Stochastic) {
    EXPECT_FALSE(identical(render(account, scene, estimator, ensembles, onePixelGroupOfRows, 8).image, whole.image));
  }
}

INSTANTIATE_TEST_SUITE_P(Estimators, IpbrSlices,
                         ::testing::Values(IpbrEstimator::Stochastic, IpbrEstimator::Expected),
                         [](const ::testing::TestParamInfo<IpbrEstimator>& param) {
                           return param.param == IpbrEstimator::Stochastic ? "Stochastic" : "Expected";
                         });

} // namespace
} // namespace apbr::renderer
