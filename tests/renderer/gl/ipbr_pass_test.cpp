// I-PBR through the public API (GpuRenderer::render, GpuMethod::Ipbr) against the CPU reference
// (renderReference), the ground truth. Stochastic results are checked statistically: every bound
// is derived in the test from the per-pixel error dispersion it measures (STYLE.md habit 11).
#include "apbr/renderer/brick_cache.hpp"
#include "require_gpu.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "gl/ipbr_pass.hpp"
#include "estimator_bounds.hpp"
#include "test_support.hpp"
#include "volume_scenes.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdlib>
#include <cstring>
#include <functional>
#include <iostream>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace apbr::renderer {
namespace {

using namespace test_scenes;

GpuRenderSettings settingsFor(int size, GpuMethod method, IpbrEstimator estimator, int ensembles, std::uint32_t seed = 1) {
  GpuRenderSettings s;
  s.base.width = size;
  s.base.height = size;
  s.base.threads = 2;
  s.method = method;
  s.estimator = estimator;
  s.ensembles = ensembles;
  s.seed = seed;
  return s;
}

/// One GL context, account and renderer per test.
struct Gpu {
  GpuContext context;
  GpuMemoryAccount account{"ipbr-test", std::int64_t{512} << 20};
  std::unique_ptr<GpuRenderer> renderer = std::make_unique<GpuRenderer>(context, account);

  Image render(Volume& v, const std::vector<FieldLayer>& layers, const std::vector<TriangleMesh>& meshes,
               const Camera& camera, const GpuRenderSettings& s, GpuRenderStats* stats = nullptr) {
    return renderer->render(*v.cache, 0, layers, meshes, camera, s, stats);
  }
};

Image reference(Volume& v, const std::vector<FieldLayer>& layers, const std::vector<TriangleMesh>& meshes,
                const Camera& camera, const RenderSettings& s) {
  return renderReference(*v.cache, 0, layers, meshes, camera, s);
}

/// Writes actual, expected and difference images into testOutputDir() and returns where.
std::string writeFailureImages(const std::string& name, const Image& actual, const Image& expected) {
  const auto dir = test::testOutputDir();
  const std::string a = (dir / (name + "_actual.png")).string(), e = (dir / (name + "_expected.png")).string(),
                    d = (dir / (name + "_difference.png")).string();
  writeImage(actual, a);
  writeImage(expected, e);
  writeImage(differenceImage(actual, expected), d);
  return a + ", " + e + ", " + d;
}

void expectPsnrAtLeast(const std::string& name, const Image& actual, const Image& expected, double minimumDb) {
  const ImageDifference d = compareImages(actual, expected);
  std::cout << "  [" << name << "] PSNR " << d.psnr << " dB, RMSE " << d.rmse << ", max error " << d.maxError << "\n";
  if (d.psnr >= minimumDb) return;
  ADD_FAILURE() << name << ": PSNR " << d.psnr << " dB below " << minimumDb << " dB; images: "
                << writeFailureImages(name, actual, expected);
}

bool identical(const Image& a, const Image& b) {
  return a.rgba.size() == b.rgba.size() && std::memcmp(a.rgba.data(), b.rgba.data(), a.rgba.size() * sizeof(float)) == 0;
}

// ---------------------------------------------------------------------------------------------

TEST(IpbrExpected, OneEnsembleMatchesTheReferenceOnAVolumeOnlyScene) {
  REQUIRE_GPU();
  TwoFieldScene scene;
  const GpuRenderSettings s = settingsFor(64, GpuMethod::Ipbr, IpbrEstimator::Expected, 1);
  Gpu gpu;
  GpuRenderStats stats;
  const Image actual = gpu.render(scene.volume, scene.layers, {}, scene.camera, s, &stats);
  const Image expected = reference(scene.volume, scene.layers, {}, scene.camera, s.base);
  EXPECT_GT(stats.skippedBricks, 0) << "the scene is meant to have empty bricks";
  EXPECT_GT(stats.residentBricks, 0);
  // Float arithmetic against double: measured 128.8 dB (RMSE 3.6e-7, max error 6.8e-6; llvmpipe,
  // 2026-12-21). 100 dB (RMSE 1e-5) leaves a factor 28 for float rounding on other drivers, and
  // fails one pixel off by 1e-3 in 64 x 64 (estimator_bounds.hpp).
  expectPsnrAtLeast("ipbr_expected_volume", actual, expected, test::kExpectedEstimatorDb);
}

TEST(IpbrExpected, DepthIsWhereTheOpacityReachesOneHalf) {
  REQUIRE_GPU();
  TwoFieldScene scene;
  const GpuRenderSettings s = settingsFor(48, GpuMethod::Ipbr, IpbrEstimator::Expected, 1);
  Gpu gpu;
  const Image actual = gpu.render(scene.volume, scene.layers, {}, scene.camera, s);
  const Image expected = reference(scene.volume, scene.layers, {}, scene.camera, s.base);
  int both = 0, mismatched = 0;
  for (std::size_t p = 0; p < actual.pixelCount(); ++p) {
    const bool a = std::isfinite(actual.depth[p]), e = std::isfinite(expected.depth[p]);
    // Pixels whose opacity lies within float rounding of 0.5 may fall either side.
    if (a != e && std::abs(expected.rgba[4 * p + 3] - 0.5f) > 1e-3f) ++mismatched;
    if (a && e) {
      ++both;
      EXPECT_NEAR(actual.depth[p], expected.depth[p], 1e-3 * (1.0 + expected.depth[p])) << "pixel " << p;
    }
  }
  EXPECT_EQ(mismatched, 0);
  EXPECT_GT(both, 20);
}

TEST(IpbrStochastic, ErrorFallsAsOneOverRootNAndReaches40DbAt256) {
  REQUIRE_GPU();
  TwoFieldScene scene;
  Gpu gpu;
  const GpuRenderSettings base = settingsFor(48, GpuMethod::Ipbr, IpbrEstimator::Stochastic, 1);
  const Image expected = reference(scene.volume, scene.layers, {}, scene.camera, base.base);
  const int counts[] = {4, 16, 64, 256};
  double x[4], y[4], sy[4];
  Image last;
  for (int i = 0; i < 4; ++i) {
    // Independent runs (different seeds), so the four errors are independent estimates.
    GpuRenderSettings s = base;
    s.ensembles = counts[i];
    s.seed = 1000u + static_cast<std::uint32_t>(i);
    last = gpu.render(scene.volume, scene.layers, {}, scene.camera, s);
    const ErrorStats e = errorStats(last, expected);
    x[i] = std::log(double(counts[i]));
    y[i] = 0.5 * std::log(e.mse);     // log RMSE
    sy[i] = 0.5 * e.relativeStandardError; // its standard error (delta method)
    std::cout << "  N = " << counts[i] << ": RMSE " << std::sqrt(e.mse) << " (relative s.e. of MSE "
              << e.relativeStandardError << ")\n";
  }
  // Least-squares slope of log RMSE on log N, and its standard error propagated from the
  // measured standard errors of the four points.
  const double mx = (x[0] + x[1] + x[2] + x[3]) / 4.0, my = (y[0] + y[1] + y[2] + y[3]) / 4.0;
  double sxx = 0.0, sxy = 0.0, var = 0.0;
  for (int i = 0; i < 4; ++i) {
    sxx += (x[i] - mx) * (x[i] - mx);
    sxy += (x[i] - mx) * (y[i] - my);
  }
  for (int i = 0; i < 4; ++i) var += (x[i] - mx) * (x[i] - mx) * sy[i] * sy[i];
  const double slope = sxy / sxx, slopeError = std::sqrt(var) / sxx;
  std::cout << "  slope " << slope << " +- " << slopeError << "\n";
  // An unbiased estimator has slope -0.5 exactly in expectation. The bias is float rounding (the
  // expected estimator, the same samples, matches the reference to an RMSE of about 1e-6 here),
  // a thousandth of the noise at N = 256: it flattens the slope by far less than the 0.01 allowed.
  // Five standard errors of the fit around -0.5; the fixed band [-0.65, -0.35] is the coarse bound.
  EXPECT_NEAR(slope, -0.5, 5.0 * slopeError + 0.01);
  EXPECT_GE(slope, -0.65);
  EXPECT_LE(slope, -0.35);
  expectPsnrAtLeast("ipbr_stochastic_256", last, expected, 40.0);
}

TEST(IpbrFusion, BothEstimatorsConvergeWithATranslucentMeshAndExpectedIsCloser) {
  REQUIRE_GPU();
  TwoFieldScene scene;
  const std::vector<TriangleMesh> meshes{halfPlane(0.4f)};
  Gpu gpu;
  const GpuRenderSettings base = settingsFor(48, GpuMethod::Ipbr, IpbrEstimator::Stochastic, 1);
  const Image expected = reference(scene.volume, scene.layers, meshes, scene.camera, base.base);
  // The one bias I-PBR has here: it knows only the surviving surface, so where the surface does
  // not survive it samples the whole interval in one piece, while the reference cuts it at the
  // surface (moving the midpoints). That bias is at most the difference between the reference
  // with an invisible (opacity 0) surface, which only cuts, and without one.
  const Image cut = reference(scene.volume, scene.layers, {halfPlane(0.0f)}, scene.camera, base.base);
  const Image uncut = reference(scene.volume, scene.layers, {}, scene.camera, base.base);
  const double biasBound = errorStats(cut, uncut).mse;
  std::cout << "  bias bound (MSE of cut vs uncut segments) " << biasBound << "\n";

  const int counts[] = {8, 128};
  ErrorStats at[2][2]; // [stochastic, expected][N = 8, 128]
  for (int i = 0; i < 2; ++i) {
    // The same seed for both estimators: the mesh pass then keeps the same surfaces in each
    // ensemble, and the paired difference of the errors is the volume's noise alone, which the
    // expected estimator removes (its image is the stochastic one's expectation given the
    // surfaces, so its error is lower in expectation: Rao-Blackwell).
    Image images[2];
    for (int e = 0; e < 2; ++e) {
      GpuRenderSettings s = base;
      s.estimator = e == 0 ? IpbrEstimator::Stochastic : IpbrEstimator::Expected;
      s.ensembles = counts[i];
      s.seed = 77u + static_cast<std::uint32_t>(i);
      images[e] = gpu.render(scene.volume, scene.layers, meshes, scene.camera, s);
      at[e][i] = errorStats(images[e], expected);
      std::cout << "  " << (e == 0 ? "stochastic" : "expected") << " N = " << counts[i] << ": RMSE "
                << std::sqrt(at[e][i].mse) << " (relative s.e. of MSE " << at[e][i].relativeStandardError << ")\n";
    }
    double sum = 0.0, sumSquares = 0.0;
    for (std::size_t p = 0; p < expected.pixelCount(); ++p) {
      double difference = 0.0;
      for (int c = 0; c < 4; ++c) {
        const double es = double(images[0].rgba[4 * p + c]) - double(expected.rgba[4 * p + c]);
        const double ex = double(images[1].rgba[4 * p + c]) - double(expected.rgba[4 * p + c]);
        difference += 0.25 * (es * es - ex * ex);
      }
      sum += difference;
      sumSquares += difference * difference;
    }
    const double n = double(expected.pixelCount()), mean = sum / n;
    const double standardError = std::sqrt(std::max(sumSquares / n - mean * mean, 0.0) / n);
    std::cout << "  N = " << counts[i] << ": stochastic minus expected MSE " << mean << " (" << mean / standardError
              << " standard errors)\n";
    EXPECT_GT(mean, 3.0 * standardError) << "the expected estimator is closer at N = " << counts[i];
  }
  for (int e = 0; e < 2; ++e) {
    // MSE(N) = sigma^2 / N + b^2 with 0 <= b^2 <= biasBound, so MSE(128) - MSE(8) / 16 lies in
    // [0, biasBound] (15/16 of b^2); each measured MSE carries its relative standard error, and
    // five (combined) of those widen the band.
    const double predicted = at[e][0].mse / 16.0;
    const double tolerance = 5.0 * std::hypot(at[e][0].relativeStandardError, at[e][1].relativeStandardError);
    EXPECT_GT(at[e][1].mse, predicted * (1.0 - tolerance)) << (e == 0 ? "stochastic" : "expected");
    EXPECT_LT(at[e][1].mse, predicted * (1.0 + tolerance) + biasBound) << (e == 0 ? "stochastic" : "expected");
  }
}

TEST(IpbrDeterminism, TheSameSeedGivesTheSameImageAndAnotherSeedOrFrameAnother) {
  REQUIRE_GPU();
  TwoFieldScene scene;
  Gpu gpu;
  GpuRenderSettings s = settingsFor(48, GpuMethod::Ipbr, IpbrEstimator::Stochastic, 4, 7);
  const Image a = gpu.render(scene.volume, scene.layers, {}, scene.camera, s);
  const Image b = gpu.render(scene.volume, scene.layers, {}, scene.camera, s);
  EXPECT_TRUE(identical(a, b));
  s.seed = 8;
  const Image c = gpu.render(scene.volume, scene.layers, {}, scene.camera, s);
  s.seed = 7;
  s.frame = 1;
  const Image d = gpu.render(scene.volume, scene.layers, {}, scene.camera, s);
  // Pixels where the ray's opacity is well inside (0, 1) are random; with 4 ensembles two
  // independent runs agree on such a pixel only by chance, so most of them must differ.
  const Image exact = gpu.render(scene.volume, scene.layers, {}, scene.camera,
                                 settingsFor(48, GpuMethod::Ipbr, IpbrEstimator::Expected, 1));
  std::size_t random = 0;
  for (std::size_t p = 0; p < a.pixelCount(); ++p)
    random += exact.rgba[4 * p + 3] > 0.1f && exact.rgba[4 * p + 3] < 0.9f ? 1 : 0;
  ASSERT_GT(random, 30u);
  for (const Image* other : {&c, &d}) {
    std::size_t differing = 0;
    for (std::size_t p = 0; p < a.pixelCount(); ++p)
      for (int ch = 0; ch < 4; ++ch)
        if (a.rgba[4 * p + ch] != other->rgba[4 * p + ch]) {
          ++differing;
          break;
        }
    EXPECT_GT(differing, random / 2) << (other == &c ? "another seed" : "another frame");
  }
  // With meshes the same seed still repeats exactly (the mesh pass's survival is keyed too).
  const std::vector<TriangleMesh> meshes{halfPlane(0.4f)};
  s.frame = 0;
  EXPECT_TRUE(identical(gpu.render(scene.volume, scene.layers, meshes, scene.camera, s),
                        gpu.render(scene.volume, scene.layers, meshes, scene.camera, s)));
}

TEST(IpbrSkipping, EmptyBricksChangeNoBitOfEitherEstimator) {
  REQUIRE_GPU();
  // The same data with brick size 8 (empty bricks skipped) and 64 (one brick: nothing skipped).
  TwoFieldScene bricked(8), whole(64);
  Gpu gpu;
  for (IpbrEstimator estimator : {IpbrEstimator::Expected, IpbrEstimator::Stochastic}) {
    const GpuRenderSettings s = settingsFor(48, GpuMethod::Ipbr, estimator, 4, 3);
    GpuRenderStats skipping, full;
    const Image a = gpu.render(bricked.volume, bricked.layers, {}, bricked.camera, s, &skipping);
    const Image b = gpu.render(whole.volume, whole.layers, {}, whole.camera, s, &full);
    EXPECT_GT(skipping.skippedBricks, 0);
    EXPECT_EQ(full.skippedBricks, 0);
    if (!identical(a, b))
      ADD_FAILURE() << "skipping changed the image: " << writeFailureImages("ipbr_skipping", a, b);
  }
}

TEST(IpbrEdgeCases, ACameraInsideTheVolumeMatchesTheReference) {
  REQUIRE_GPU();
  TwoFieldScene scene;
  Camera camera;
  camera.eye = {1.0, 0.5, 0.0}; // the box spans about [-18, 18] x [-14.4, 14.4] x [-16.8, 16.8]
  camera.target = {-10.0, -2.0, 3.0};
  camera.fovYDegrees = 70.0;
  camera.nearPlane = 0.05;
  camera.farPlane = 200.0;
  const GpuRenderSettings s = settingsFor(48, GpuMethod::Ipbr, IpbrEstimator::Expected, 1);
  Gpu gpu;
  const Image actual = gpu.render(scene.volume, scene.layers, {}, camera, s);
  const Image expected = reference(scene.volume, scene.layers, {}, camera, s.base);
  expectPsnrAtLeast("ipbr_inside", actual, expected, test::kExpectedEstimatorDb); // measured 136.1 dB
}

TEST(IpbrEdgeCases, AlphaZeroEverywhereGivesExactlyTheBackground) {
  REQUIRE_GPU();
  TwoFieldScene scene;
  const TransferFunction clear({{0.0, {1.0, 1.0, 1.0}}}, {{0.0, 0.0}}, 1.0);
  const std::vector<FieldLayer> layers{{0, clear}, {1, clear}};
  Gpu gpu;
  for (IpbrEstimator estimator : {IpbrEstimator::Expected, IpbrEstimator::Stochastic}) {
    GpuRenderSettings s = settingsFor(32, GpuMethod::Ipbr, estimator, 4);
    s.base.background = {0.05, 0.1, 0.15, 0.5};
    GpuRenderStats stats;
    const Image image = gpu.render(scene.volume, layers, {}, scene.camera, s, &stats);
    EXPECT_EQ(stats.residentBricks, 0);
    for (std::size_t p = 0; p < image.pixelCount(); ++p)
      for (int c = 0; c < 4; ++c) ASSERT_EQ(image.rgba[4 * p + c], static_cast<float>(s.base.background[c])) << p;
    for (float depth : image.depth) ASSERT_TRUE(std::isinf(depth));
  }
}

TEST(IpbrEdgeCases, AlphaOneGivesFiniteOpaqueOutputMatchingTheReference) {
  REQUIRE_GPU();
  TwoFieldScene scene;
  const std::vector<FieldLayer> layers{
      {0, TransferFunction({{0.0, {0.2, 0.4, 0.9}}, {1.0, {0.9, 0.6, 0.1}}}, {{0.0, 1.0}}, 1.0)}};
  Gpu gpu;
  const GpuRenderSettings s = settingsFor(48, GpuMethod::Ipbr, IpbrEstimator::Expected, 1);
  const Image expected = reference(scene.volume, layers, {}, scene.camera, s.base);
  const Image exact = gpu.render(scene.volume, layers, {}, scene.camera, s);
  GpuRenderSettings st = s;
  st.estimator = IpbrEstimator::Stochastic;
  st.ensembles = 4;
  const Image stochastic = gpu.render(scene.volume, layers, {}, scene.camera, st);
  int opaque = 0;
  for (std::size_t p = 0; p < exact.pixelCount(); ++p) {
    for (int c = 0; c < 4; ++c) {
      ASSERT_TRUE(std::isfinite(exact.rgba[4 * p + c]));
      ASSERT_TRUE(std::isfinite(stochastic.rgba[4 * p + c]));
    }
    if (expected.rgba[4 * p + 3] == 1.0f) {
      ++opaque;
      EXPECT_EQ(exact.rgba[4 * p + 3], 1.0f);
      EXPECT_EQ(stochastic.rgba[4 * p + 3], 1.0f);
    }
  }
  EXPECT_GT(opaque, 100);
  expectPsnrAtLeast("ipbr_alpha_one_expected", exact, expected, test::kExpectedEstimatorDb); // measured 128.4 dB
  // Alpha 1 at the first sample: every ensemble's birth is there, so no noise is left and the
  // stochastic estimator is held to the expected one's bound (measured the same 128.4 dB).
  expectPsnrAtLeast("ipbr_alpha_one_stochastic", stochastic, expected, test::kExpectedEstimatorDb);
}

TEST(IpbrEdgeCases, AOneVoxelGridMatchesTheReference) {
  REQUIRE_GPU();
  Volume volume({1, 1, 1}, {2.0, 2.0, 2.0}, 8, {{ScalarType::Float32, [](auto, auto, auto) { return 0.7; }, {}}});
  const std::vector<FieldLayer> layers{{0, TransferFunction({{0.0, {0.9, 0.5, 0.2}}}, {{0.0, 0.6}}, 0.5)}};
  const Camera camera = volume.framingCamera();
  Gpu gpu;
  for (IpbrEstimator estimator : {IpbrEstimator::Expected, IpbrEstimator::Stochastic}) {
    const GpuRenderSettings s = settingsFor(32, GpuMethod::Ipbr, estimator, estimator == IpbrEstimator::Expected ? 1 : 256);
    GpuRenderStats stats;
    const Image actual = gpu.render(volume, layers, {}, camera, s, &stats);
    EXPECT_EQ(stats.residentBricks, 1);
    const Image expected = reference(volume, layers, {}, camera, s.base);
    // Stochastic at N = 256: per-pixel standard deviation at most 0.5 / 16 on a pixel of alpha
    // about 0.5, over the few pixels the voxel covers; 30 dB (RMSE 0.032) holds that.
    expectPsnrAtLeast(estimator == IpbrEstimator::Expected ? "ipbr_one_voxel_expected" : "ipbr_one_voxel_stochastic",
                      actual, expected, estimator == IpbrEstimator::Expected ? test::kExpectedEstimatorDb : 30.0); // expected: measured 135.4 dB
  }
}

/// The scene's fields stored as every scalar type (and with integer missing values), rendered
/// with an orthographic camera: every atlas format and the missing-value path match the reference.
TEST(IpbrFormats, EveryScalarTypeAndMissingValuesMatchTheReference) {
  REQUIRE_GPU();
  struct Case {
    const char* name;
    ScalarType type;
    double scale;
    std::optional<double> missing;
  };
  const Case cases[] = {{"uint8", ScalarType::UInt8, 255.0, {}},
                        {"uint16", ScalarType::UInt16, 65535.0, {}},
                        {"int16", ScalarType::Int16, 32767.0, {}},
                        {"float32", ScalarType::Float32, 1.0, {}},
                        {"uint8_missing", ScalarType::UInt8, 254.0, 255.0},
                        {"float32_nan", ScalarType::Float32, 1.0, {}},
                        {"float32_inf", ScalarType::Float32, 1.0, {}}};
  Gpu gpu;
  for (const Case& c : cases) {
    const bool nan = std::string(c.name) == "float32_nan", inf = std::string(c.name) == "float32_inf";
    const double missingValue = c.missing ? *c.missing : std::numeric_limits<double>::quiet_NaN();
    // A slab of missing voxels through the blob (z in 18..20, x < 24) exercises the renormalised
    // weights, for the integer missing value and for NaN.
    const bool withHole = c.missing.has_value() || nan;
    Volume volume({40, 40, 36}, {1.0, 1.0, 1.0}, 8,
                  {{c.type,
                    [&](std::int64_t x, std::int64_t y, std::int64_t z) {
                      if (withHole && z >= 18 && z <= 20 && x < 24) return missingValue;
                      // Scattered infinite voxels stand for the TF's end values (reference rule 4).
                      if (inf && (x + 2 * y + 3 * z) % 23 == 0)
                        return (x % 2 == 0 ? 1.0 : -1.0) * std::numeric_limits<double>::infinity();
                      // Integers are stored rounded; float data stays smooth (a binary float
                      // volume has gradients that are zero in double and 1e-8 in float, whose
                      // arbitrary directions the shading then shows).
                      const double v = blob(x, y, z) * c.scale;
                      return c.type == ScalarType::Float32 ? v : std::round(v);
                    },
                    c.missing}});
    const TransferFunction tf({{0.0, {1.0, 0.2, 0.1}}, {c.scale, {1.0, 0.9, 0.2}}},
                              {{0.0, 0.0}, {0.2 * c.scale, 0.0}, {c.scale, 0.5}}, 1.0);
    const std::vector<FieldLayer> layers{{0, tf}};
    Camera camera = volume.framingCamera();
    camera.projection = Projection::Orthographic;
    const GpuRenderSettings s = settingsFor(48, GpuMethod::Ipbr, IpbrEstimator::Expected, 1);
    const Image actual = gpu.render(volume, layers, {}, camera, s);
    const Image expected = reference(volume, layers, {}, camera, s.base);
    // Measured 118.9 dB (float32 with infinities) to 137.5 dB.
    expectPsnrAtLeast(std::string("ipbr_format_") + c.name, actual, expected, test::kExpectedEstimatorDb);
  }
}

TEST(IpbrResidency, BrickBytesAreTheAccountsAndEverythingIsReleased) {
  REQUIRE_GPU();
  TwoFieldScene scene;
  GpuContext context;
  GpuMemoryAccount account{"ipbr-residency", std::int64_t{256} << 20};
  {
    GpuRenderer renderer(context, account);
    GpuRenderStats stats;
    renderer.render(*scene.volume.cache, 0, scene.layers, {}, scene.camera,
                    settingsFor(32, GpuMethod::Ipbr, IpbrEstimator::Expected, 1), &stats);
    EXPECT_GT(stats.brickBytes, 0);
    EXPECT_EQ(stats.brickBytes, account.used(GpuMemoryUse::Bricks));
    // Resident: each field's bricks occupied under its layer, fewer than all of them.
    const BrickOccupancy occupancy(*scene.volume.data, 0, scene.layers);
    std::int64_t occupiedPairs = 0;
    for (std::int64_t b = 0; b < occupancy.grid().count(); ++b)
      for (std::size_t l = 0; l < 2; ++l) occupiedPairs += occupancy.occupied(l, occupancy.grid().fromLinear(b)) ? 1 : 0;
    EXPECT_EQ(stats.residentBricks, occupiedPairs);
    EXPECT_LT(stats.residentBricks, 2 * occupancy.grid().count());
  }
  EXPECT_EQ(account.used(), 0) << "the renderer's destruction frees everything";

  // IpbrPass::release() on its own (the dispatcher calls it when switching to O-PBR).
  gl::IpbrPass pass(account);
  const BrickOccupancy occupancy(*scene.volume.data, 0, scene.layers);
  GpuRenderStats stats;
  pass.prepare(*scene.volume.cache, 0, scene.layers, occupancy, stats);
  EXPECT_EQ(stats.brickBytes, account.used(GpuMemoryUse::Bricks));
  pass.release();
  EXPECT_EQ(account.used(GpuMemoryUse::Bricks), 0);
}

TEST(IpbrResidency, AnUnchangedSceneIsNotUploadedAgainAndAChangedOneIs) {
  REQUIRE_GPU();
  TwoFieldScene scene;
  Gpu gpu;
  const GpuRenderSettings s = settingsFor(32, GpuMethod::Ipbr, IpbrEstimator::Expected, 1);
  auto gets = [&] {
    const BrickCacheStats c = scene.volume.cache->stats();
    return c.hits + c.misses;
  };
  gpu.render(scene.volume, scene.layers, {}, scene.camera, s);
  const auto afterFirst = gets();
  EXPECT_GT(afterFirst, 0);
  Camera moved = scene.camera;
  moved.eye += glm::dvec3(3.0, -2.0, 1.0); // a new view, same bricks
  GpuRenderStats stats;
  gpu.render(scene.volume, scene.layers, {}, moved, s, &stats);
  EXPECT_EQ(gets(), afterFirst) << "kept residency reads no brick";
  EXPECT_EQ(stats.brickBytes, gpu.account.used(GpuMemoryUse::Bricks));
  // A TF that opens more bricks changes the occupancy: upload again, and the image still matches.
  std::vector<FieldLayer> wider = scene.layers;
  wider[0].tf = TransferFunction({{0.0, {1.0, 0.2, 0.1}}, {1.0, {1.0, 0.9, 0.2}}}, {{0.0, 0.0}, {0.05, 0.0}, {1.0, 0.35}}, 1.0);
  const Image actual = gpu.render(scene.volume, wider, {}, scene.camera, s);
  EXPECT_GT(gets(), afterFirst);
  expectPsnrAtLeast("ipbr_residency_wider", actual, reference(scene.volume, wider, {}, scene.camera, s.base),
                    test::kExpectedEstimatorDb); // measured 129.5 dB
}

TEST(IpbrResidency, ABudgetTooSmallForTheBricksThrowsAndHoldsNoBricks) {
  REQUIRE_GPU();
  TwoFieldScene scene;
  GpuContext context;
  // Enough for the 32 x 32 targets and buffers (about 45 kB), far from enough for the bricks.
  GpuMemoryAccount account{"ipbr-small", 96 << 10};
  GpuRenderer renderer(context, account);
  EXPECT_THROW(renderer.render(*scene.volume.cache, 0, scene.layers, {}, scene.camera,
                               settingsFor(32, GpuMethod::Ipbr, IpbrEstimator::Expected, 1)),
               GpuBudgetExceeded);
  EXPECT_EQ(account.used(GpuMemoryUse::Bricks), 0);
}

/// Figures for the report, not a check (times are never asserted), so not run by the suite:
/// `test_renderer_gl --gtest_also_run_disabled_tests --gtest_filter='*IpbrTiming*'`.
TEST(IpbrTiming, DISABLED_OneEnsembleAt512x512Through181x217x181) {
  REQUIRE_GPU();
  // A head-sized uint8 volume: a noisy ellipsoid shell and core, like a T1 MRI under a ramp TF.
  Volume volume({181, 217, 181}, {1.0, 1.0, 1.0}, 64,
                {{ScalarType::UInt8, [](std::int64_t x, std::int64_t y, std::int64_t z) {
                    const double dx = (double(x) - 90) / 80, dy = (double(y) - 108) / 100, dz = (double(z) - 90) / 80;
                    const double r = std::sqrt(dx * dx + dy * dy + dz * dz);
                    if (r > 1.0) return 0.0;
                    const double noise = 20.0 * std::sin(0.3 * double(x)) * std::cos(0.2 * double(y) + 0.1 * double(z));
                    return std::clamp(r > 0.9 ? 200.0 : 90.0 + noise + 40.0 * std::sin(8.0 * r), 0.0, 255.0);
                  },
                  {}}});
  const std::vector<FieldLayer> layers{
      {0, TransferFunction({{0.0, {0.2, 0.3, 0.9}}, {255.0, {1.0, 0.9, 0.7}}}, {{0.0, 0.0}, {60.0, 0.0}, {255.0, 0.08}}, 1.0)}};
  const Camera camera = volume.framingCamera();
  Gpu gpu;
  for (IpbrEstimator estimator : {IpbrEstimator::Stochastic, IpbrEstimator::Expected}) {
    const GpuRenderSettings s = settingsFor(512, GpuMethod::Ipbr, estimator, 1);
    GpuRenderStats warm, timed;
    gpu.render(volume, layers, {}, camera, s, &warm); // uploads bricks, links the program
    gpu.render(volume, layers, {}, camera, s, &timed);
    std::cout << "  " << gpu.context.info().renderer << ", "
              << (estimator == IpbrEstimator::Stochastic ? "stochastic" : "expected")
              << ": first render (upload + link) " << warm.seconds << " s, one ensemble " << timed.seconds
              << " s; resident bricks " << timed.residentBricks << ", brick bytes " << timed.brickBytes << "\n";
  }
}

} // namespace
} // namespace apbr::renderer
