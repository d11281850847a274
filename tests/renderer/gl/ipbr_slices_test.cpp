// I-PBR cut into slices of rows (IpbrPass, issue 16): the image does not depend on the slice
// size, not even when another frame on the same context binds its own program, images and
// buffers between two slices (what the server's GL turn does between sessions), nor when the
// strips' heights vary, sized by their time to a deadline (StripPlanner). The RNG is keyed per
// pixel, and the slices cover disjoint pixels, so "equal" here is bit for bit.
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "gl/ensemble_accumulator.hpp"
#include "gl/ensemble_loop.hpp"
#include "gl/ipbr_pass.hpp"
#include "gl/mesh_pass.hpp"
#include "gl/scene_buffers.hpp"
#include "gl/shader_shared.hpp"
#include "core/strip_planner.hpp"
#include "require_gpu.hpp"
#include "volume_scenes.hpp"

#include <gtest/gtest.h>

#include <algorithm>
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

/// Timed strips: the deadline, and the seconds each strip counts as (IpbrPass::setStripCost).
struct Timing {
  double deadline = 0.0;
  gl::StripClock clock = gl::StripClock::Fence;
  gl::IpbrPass::StripCost cost;
};

/// One frame of `ensembles` ensembles through an IpbrPass of `slicePixels` a slice (0: the
/// default), as ProgressiveGlBackend draws it; `atBoundary` runs at each slice boundary, after
/// which the frame's buffers are bound again.
Frame render(GpuMemoryAccount& account, TwoFieldScene& scene, IpbrEstimator estimator, int ensembles,
             std::int64_t slicePixels, std::uint32_t seed, const std::function<void()>& atBoundary = {},
             const Timing& timing = {}) {
  RenderSettings base;
  base.width = kWidth;
  base.height = kHeight;
  gl::IpbrPass pass(account, 0, slicePixels, timing.deadline, timing.clock);
  pass.setStripCost(timing.cost);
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

TEST_P(IpbrSlices, StripsOfVaryingHeightsSizedByTheirTimeEqualTheUnslicedFrameBitForBit) {
  REQUIRE_GPU();
  GpuContext context;
  GpuMemoryAccount account{"ipbr-slices-test", std::int64_t{256} << 20};
  TwoFieldScene scene;
  TwoFieldScene other(16);
  other.camera.fovYDegrees = 24.0;
  const IpbrEstimator estimator = GetParam();
  const int ensembles = estimator == IpbrEstimator::Stochastic ? 3 : 1;
  const Frame whole = render(account, scene, estimator, ensembles, 0, 7);

  // Bands of rows of known, uneven costs (1, 3, 0.5 and 2 ms a band, repeating), a 4 ms
  // deadline: the strips are 1, 2 or 3 bands high, never cut inside a band.
  const double bandCost[] = {1e-3, 3e-3, 0.5e-3, 2e-3};
  std::vector<int> heights;
  double measuredSum = 0.0;
  Timing timing;
  timing.deadline = 4e-3;
  timing.clock = context.info().software ? gl::StripClock::Fence : gl::StripClock::TimerQuery;
  timing.cost = [&](int firstRow, int rows, double measured) {
    EXPECT_GT(measured, 0.0) << "the strip's own time was measured";
    measuredSum += measured;
    EXPECT_EQ(firstRow % static_cast<int>(gl::kPixelGroupSize), 0);
    heights.push_back(rows);
    double seconds = 0.0;
    for (int y = firstRow; y < std::min(firstRow + rows, kHeight); y += static_cast<int>(gl::kPixelGroupSize))
      seconds += bandCost[(y / static_cast<int>(gl::kPixelGroupSize)) % 4];
    return seconds;
  };
  int otherFrames = 0;
  const Frame sliced = render(
      account, scene, estimator, ensembles, 0, 7,
      [&] {
        render(account, other, IpbrEstimator::Stochastic, 1, 0, 3);
        ++otherFrames;
      },
      timing);
  ASSERT_FALSE(heights.empty());
  std::cout << "  " << heights.size() << " strips of " << *std::min_element(heights.begin(), heights.end()) << " to "
            << *std::max_element(heights.begin(), heights.end()) << " rows; their dispatches measured "
            << measuredSum * 1e3 << " ms together\n";
  EXPECT_EQ(static_cast<int>(heights.size()), sliced.boundaries + ensembles) << "one boundary between strips";
  EXPECT_EQ(otherFrames, sliced.boundaries);
  EXPECT_NE(*std::min_element(heights.begin(), heights.end()), *std::max_element(heights.begin(), heights.end()))
      << "the strips' heights vary with their cost";
  EXPECT_TRUE(identical(sliced.image, whole.image)) << "strips of varying heights changed the image";
}

TEST(StripPlanner, AStripFillsTheDeadlineWithTheBandsMeasuredCosts) {
  StripPlanner planner(0.05, 8);
  planner.begin(100, 80); // 10 bands
  EXPECT_EQ(planner.rows(0), 8) << "nothing measured at this size: one band, to measure";
  planner.measured(0, 8, 0.008);
  // Bands not measured are taken at the costliest measured (8 ms), and a strip into them at
  // most doubles the last strip's rows.
  EXPECT_EQ(planner.rows(8), 16);
  planner.measured(8, 16, 0.04); // 20 ms a band
  EXPECT_EQ(planner.rows(24), 16) << "two bands at the costliest, 20 ms, fit 50 ms";
  planner.measured(24, 16, 0.01);  // 5 ms a band
  planner.measured(40, 40, 0.025); // 5 ms a band
  // Everything measured: from the top, 8 + 20 + 20 ms, then the next band would pass 50 ms.
  EXPECT_EQ(planner.rows(0), 24);
  // From row 24: ten 5 ms bands would fit, the image has seven left.
  EXPECT_EQ(planner.rows(24), 56);
  // A band slower than the deadline is a strip of its own.
  planner.measured(8, 8, 0.2);
  EXPECT_EQ(planner.rows(8), 8);
  EXPECT_EQ(planner.rows(0), 8);
}

TEST(StripPlanner, ASizeNotKeptStartsFromTheOtherSizesCostsScaledToIt) {
  StripPlanner planner(0.05, 8);
  planner.begin(64, 64); // a moving frame's size
  EXPECT_EQ(planner.rows(0), 8) << "nothing measured at any size: one band";
  planner.measured(0, 32, 0.004); // the top half background: 1 ms a band
  planner.measured(32, 32, 0.08); // the bottom half the volume: 20 ms a band
  EXPECT_EQ(planner.rows(32), 16);
  // The still frame, twice the size: a band of 8 rows covers 4 of the moving frame's rows at
  // twice the width, so 2 ms a band is estimated at the top and 40 ms at the bottom. A strip
  // into bands not measured at this size at most doubles the last one measured here.
  planner.begin(128, 128);
  EXPECT_EQ(planner.rows(0), 8) << "one band first, whatever the estimates";
  planner.measured(0, 8, 0.002);
  EXPECT_EQ(planner.rows(8), 16);
  planner.measured(8, 16, 0.004);
  EXPECT_EQ(planner.rows(24), 32);
  planner.measured(24, 32, 0.008);
  // The cap would allow 64 rows; the estimates stop the strip after the first 40 ms band.
  EXPECT_EQ(planner.rows(56), 16);
  // Measured twice the estimates: the rest are predicted at twice theirs, 80 ms a band.
  planner.measured(56, 16, 0.084);
  EXPECT_EQ(planner.rows(72), 8);
  EXPECT_EQ(planner.rows(8), 56) << "bands measured here keep their costs: 2 ms each, 4 ms, then the 80 ms one";
  planner.begin(64, 64);
  EXPECT_EQ(planner.rows(32), 16) << "the moving size's own costs were kept";
}

INSTANTIATE_TEST_SUITE_P(Estimators, IpbrSlices,
                         ::testing::Values(IpbrEstimator::Stochastic, IpbrEstimator::Expected),
                         [](const ::testing::TestParamInfo<IpbrEstimator>& param) {
                           return param.param == IpbrEstimator::Stochastic ? "Stochastic" : "Expected";
                         });

} // namespace
} // namespace apbr::renderer
