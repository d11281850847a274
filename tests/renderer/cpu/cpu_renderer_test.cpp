// The CPU back end (CpuRenderer, I-PBR) against the double-precision reference (renderReference),
// the ground truth. The expected estimator follows the reference's sampling rule in float, so it
// must match it to 100 dB; the stochastic one is checked statistically, with bounds derived in
// the test from the estimator's variance (STYLE.md habit 11).
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/cpu_renderer.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "cpu/dense_tf.hpp"
#include "cpu/simd_samples.hpp"
#include "test_support.hpp"
#include "volume_scenes.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <functional>
#include <iostream>
#include <limits>
#include <memory>
#include <optional>
#include <random>
#include <string>
#include <vector>

namespace apbr::renderer {
namespace {

using namespace test_scenes;

FrameRequest requestFor(Volume& v, const std::vector<FieldLayer>& layers, const Camera& camera, int size,
                        IpbrEstimator estimator, int ensembles, bool shading = true) {
  FrameRequest r;
  r.scene.bricks = v.cache.get();
  r.scene.layers = layers;
  r.camera = camera;
  r.settings.base.width = size;
  r.settings.base.height = size;
  r.settings.base.threads = 2;
  r.settings.base.shading.enabled = shading;
  r.settings.method = Method::Ipbr;
  r.settings.estimator = estimator;
  r.settings.ensembles = ensembles;
  return r;
}

Image reference(const FrameRequest& r) {
  return renderReference(*r.scene.bricks, r.scene.step, r.scene.layers, r.scene.meshes, r.camera, r.settings.base);
}

/// One account and renderer per test.
struct Cpu {
  GpuMemoryAccount account{"cpu-test", std::int64_t{512} << 20};
  std::unique_ptr<CpuRenderer> renderer = std::make_unique<CpuRenderer>(account, 2);
};

/// Writes actual, expected and difference images into testOutputDir() and returns where.
std::string writeFailureImages(const std::string& name, const Image& actual, const Image& expected) {
  const auto dir = test::testOutputDir();
  const std::string a = (dir / (name + "_actual.exr")).string(), e = (dir / (name + "_expected.exr")).string(),
                    d = (dir / (name + "_difference.png")).string();
  writeImage(actual, a);
  writeImage(expected, e);
  writeImage(differenceImage(actual, expected, 1000.0f), d);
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
  return a.rgba.size() == b.rgba.size() && std::memcmp(a.rgba.data(), b.rgba.data(), a.rgba.size() * sizeof(float)) == 0 &&
         std::memcmp(a.depth.data(), b.depth.data(), a.depth.size() * sizeof(float)) == 0;
}

// --- the expected estimator against the reference -----------------------------------------------

TEST(CpuExpected, TwoFusedLayersMatchTheReferenceTo100DbShadedAndUnshaded) {
  TwoFieldScene scene;
  Cpu cpu;
  for (bool shading : {false, true}) {
    const FrameRequest r = requestFor(scene.volume, scene.layers, scene.camera, 64, IpbrEstimator::Expected, 1, shading);
    FrameStats stats;
    const Image actual = cpu.renderer->render(r, &stats);
    EXPECT_EQ(stats.backend, Backend::Cpu);
    EXPECT_GT(stats.skippedBricks, 0) << "the scene is meant to have empty bricks";
    EXPECT_GT(stats.skippedSamples, 0) << "empty bricks are skipped by the march";
    EXPECT_GT(stats.samples, 0);
    EXPECT_EQ(stats.brickBytes, cpu.account.used(GpuMemoryUse::Bricks));
    expectPsnrAtLeast(shading ? "cpu_expected_two_layers_shaded" : "cpu_expected_two_layers", actual, reference(r), 100.0);
  }
}

TEST(CpuExpected, EachLayerAloneMatchesTheReferenceTo100Db) {
  TwoFieldScene scene;
  Cpu cpu;
  for (std::size_t i = 0; i < 2; ++i) {
    const FrameRequest r = requestFor(scene.volume, {scene.layers[i]}, scene.camera, 48, IpbrEstimator::Expected, 1);
    expectPsnrAtLeast("cpu_expected_layer_" + std::to_string(i), cpu.renderer->render(r), reference(r), 100.0);
  }
}

TEST(CpuExpected, BricksOfOneVoxelLayerAndTheGridsFacesMatchTheReference) {
  // Brick size 16 on a grid that is not a multiple of it (edge bricks are partial), seen from
  // close up so rays run along faces and through the partial bricks.
  TwoFieldScene scene(16);
  scene.camera.fovYDegrees = 40.0;
  Cpu cpu;
  const FrameRequest r = requestFor(scene.volume, scene.layers, scene.camera, 48, IpbrEstimator::Expected, 1);
  expectPsnrAtLeast("cpu_expected_brick16", cpu.renderer->render(r), reference(r), 100.0);
}

TEST(CpuExpected, EveryScalarTypeAndMissingValuesMatchTheReference) {
  const auto nan = std::numeric_limits<double>::quiet_NaN();
  const auto inf = std::numeric_limits<double>::infinity();
  // Holes of missing voxels in the blob, and infinities (which count as the TF's end values).
  auto holed = [&](double missing) {
    return [=](std::int64_t x, std::int64_t y, std::int64_t z) {
      if ((x + 2 * y + 3 * z) % 11 == 0) return missing;
      return blob(x, y, z);
    };
  };
  auto scaled = [](double scale, double missing) {
    return [=](std::int64_t x, std::int64_t y, std::int64_t z) {
      if ((x + 2 * y + 3 * z) % 11 == 0) return missing;
      return std::round(scale * blob(x, y, z));
    };
  };
  struct Case {
    std::string name;
    FieldSpec field;
    double scale;
  };
  const std::vector<Case> cases{
      {"float_nan", {ScalarType::Float32, holed(nan), {}}, 1.0},
      {"float_inf", {ScalarType::Float32, [&](std::int64_t x, std::int64_t y, std::int64_t z) {
                       return (x + y + z) % 13 == 0 ? (x % 2 ? inf : -inf) : blob(x, y, z);
                     }, {}}, 1.0},
      {"uint16_missing", {ScalarType::UInt16, scaled(60000.0, 65535.0), 65535.0}, 60000.0},
      {"int16_missing", {ScalarType::Int16, scaled(30000.0, -32768.0), -32768.0}, 30000.0},
      {"uint8", {ScalarType::UInt8, scaled(250.0, 0.0), {}}, 250.0},
  };
  for (const Case& c : cases) {
    Volume v({40, 40, 36}, {1.0, 1.0, 1.0}, 8, {c.field});
    const TransferFunction tf({{0.0, {1.0, 0.2, 0.1}}, {c.scale, {1.0, 0.9, 0.2}}},
                              {{0.0, 0.0}, {0.25 * c.scale, 0.0}, {c.scale, 0.35}}, 1.0);
    Camera camera = v.framingCamera();
    camera.fovYDegrees = 20.0;
    Cpu cpu;
    const FrameRequest r = requestFor(v, {{0, tf}}, camera, 48, IpbrEstimator::Expected, 1);
    expectPsnrAtLeast("cpu_expected_" + c.name, cpu.renderer->render(r), reference(r), 100.0);
  }
}

TEST(CpuExpected, RaysAlongTheAxesAndAnEyeInsideTheVolumeMatchTheReference) {
  // The cell walk with a ray direction of zero along two axes (orthographic views down z and
  // down x: the walk never steps along those), and from an eye inside the volume (the box's
  // bound on screen is then off: every pixel takes the box test). Brick size 16, partial bricks
  // at the far faces, 8^3 skip cells.
  TwoFieldScene scene(16);
  glm::dvec3 lo, hi;
  scene.volume.grid().worldBounds(lo, hi);
  const glm::dvec3 centre = 0.5 * (lo + hi);
  Camera downZ;
  downZ.projection = Projection::Orthographic;
  downZ.eye = centre + glm::dvec3(0.0, 0.0, 100.0);
  downZ.target = centre;
  downZ.up = {0.0, 1.0, 0.0};
  downZ.orthoHeight = 1.3 * (hi.y - lo.y);
  Camera downX = downZ;
  downX.eye = centre + glm::dvec3(100.0, 0.0, 0.0);
  downX.up = {0.0, 0.0, 1.0};
  Camera inside;
  inside.eye = centre + glm::dvec3(3.0, -2.0, 4.0);
  inside.target = centre + glm::dvec3(-6.0, 4.0, -9.0);
  inside.fovYDegrees = 70.0;
  inside.nearPlane = 0.01;
  Cpu cpu;
  for (const auto& [name, camera] : {std::pair{std::string("down_z"), downZ}, std::pair{std::string("down_x"), downX},
                                     std::pair{std::string("inside"), inside}})
    for (std::size_t layers : {std::size_t{1}, std::size_t{2}}) {
      const std::vector<FieldLayer> used(scene.layers.begin(), scene.layers.begin() + static_cast<std::ptrdiff_t>(layers));
      const FrameRequest r = requestFor(scene.volume, used, camera, 40, IpbrEstimator::Expected, 1);
      expectPsnrAtLeast("cpu_expected_" + name + "_" + std::to_string(layers), cpu.renderer->render(r), reference(r), 100.0);
    }
}

TEST(CpuRenderer, PixelsBesideTheVolumeAreExactlyTheBackground) {
  // A wide view: most pixels miss the volume's box, and those outside its bound on screen skip
  // the ray set-up. Every pixel the reference leaves at the background is that background, to
  // the bit, with no depth, under either estimator.
  TwoFieldScene scene;
  scene.camera.fovYDegrees = 70.0;
  Cpu cpu;
  for (IpbrEstimator estimator : {IpbrEstimator::Expected, IpbrEstimator::Stochastic}) {
    FrameRequest r = requestFor(scene.volume, scene.layers, scene.camera, 48, estimator, 4);
    r.settings.base.background = {0.125, 0.25, 0.375, 0.5};
    const Image expected = reference(r);
    const Image actual = cpu.renderer->render(r);
    const float bg[4] = {0.125f, 0.25f, 0.375f, 0.5f};
    std::size_t background = 0;
    for (std::size_t p = 0; p < expected.pixelCount(); ++p) {
      if (!std::equal(bg, bg + 4, &expected.rgba[4 * p])) continue;
      ++background;
      EXPECT_TRUE(std::equal(bg, bg + 4, &actual.rgba[4 * p])) << "pixel " << p;
      EXPECT_TRUE(std::isinf(actual.depth[p])) << "pixel " << p;
    }
    EXPECT_GT(background, expected.pixelCount() / 2);
  }
}

TEST(CpuExpected, DepthIsWhereTheOpacityReachesOneHalf) {
  TwoFieldScene scene;
  Cpu cpu;
  const FrameRequest r = requestFor(scene.volume, scene.layers, scene.camera, 48, IpbrEstimator::Expected, 1);
  const Image actual = cpu.renderer->render(r);
  const Image expected = reference(r);
  int both = 0, mismatched = 0;
  for (std::size_t p = 0; p < actual.pixelCount(); ++p) {
    const bool a = std::isfinite(actual.depth[p]), e = std::isfinite(expected.depth[p]);
    if (a != e && std::abs(expected.rgba[4 * p + 3] - 0.5f) > 1e-4f) ++mismatched;
    if (a && e) {
      ++both;
      EXPECT_NEAR(actual.depth[p], expected.depth[p], 1e-4 * (1.0 + expected.depth[p])) << "pixel " << p;
    }
  }
  EXPECT_EQ(mismatched, 0);
  EXPECT_GT(both, 20);
}

TEST(CpuExpected, TheImageIsTheSameForAnyThreadCount) {
  TwoFieldScene scene;
  Cpu cpu;
  FrameRequest r = requestFor(scene.volume, scene.layers, scene.camera, 40, IpbrEstimator::Expected, 1);
  r.settings.base.threads = 1;
  const Image one = cpu.renderer->render(r);
  for (int threads : {2, 3}) {
    r.settings.base.threads = threads;
    EXPECT_TRUE(identical(one, cpu.renderer->render(r))) << threads << " threads";
  }
  r.settings.estimator = IpbrEstimator::Stochastic;
  r.settings.ensembles = 4;
  r.settings.base.threads = 1;
  const Image stochasticOne = cpu.renderer->render(r);
  r.settings.base.threads = 3;
  EXPECT_TRUE(identical(stochasticOne, cpu.renderer->render(r))) << "stochastic, 3 threads";
}

TEST(CpuSkipping, EmptyBricksAndCellsChangeNoBitOfEitherEstimator) {
  // Brick size 32: 8^3 skip cells, 4 per brick side, so the walk crosses empty and occupied
  // cells inside occupied bricks. One layer (the SIMD path) and two (the scalar one).
  TwoFieldScene scene(32);
  Cpu cpu;
  for (std::size_t layers : {std::size_t{1}, std::size_t{2}})
    for (IpbrEstimator estimator : {IpbrEstimator::Expected, IpbrEstimator::Stochastic}) {
      const std::vector<FieldLayer> used(scene.layers.begin(), scene.layers.begin() + static_cast<std::ptrdiff_t>(layers));
      FrameRequest r = requestFor(scene.volume, used, scene.camera, 48, estimator, 4);
      FrameStats skipping, full;
      const Image a = cpu.renderer->render(r, &skipping);
      r.settings.base.skipEmptyBricks = false;
      const Image b = cpu.renderer->render(r, &full);
      EXPECT_TRUE(identical(a, b)) << layers << " layers, " << (estimator == IpbrEstimator::Expected ? "expected" : "stochastic");
      EXPECT_GT(skipping.skippedSamples, 0);
      EXPECT_EQ(full.skippedSamples, 0);
      EXPECT_LT(skipping.samples, full.samples);
      if (estimator == IpbrEstimator::Expected) expectPsnrAtLeast("cpu_skipping_" + std::to_string(layers), a, reference(r), 100.0);
    }
}

TEST(CpuExpected, ACoarsestStepGivesTheReferencesImageAtThatStepAndIsOffByDefault) {
  // CpuRenderer::setCoarsestExpectedStep changes the expected estimator's step and nothing else:
  // its image is the reference's at the coarser step (to 100 dB, as at the request's step), so
  // its distance from the reference at the request's step is that of the reference's own two
  // steps, to within their 100 dB distance (RMSE is a norm: the triangle inequality bounds it).
  TwoFieldScene scene(32);
  Cpu cpu;
  for (bool shading : {false, true}) {
    const std::string name = shading ? "cpu_expected_coarsest_step_shaded" : "cpu_expected_coarsest_step";
    FrameRequest r = requestFor(scene.volume, {scene.layers[0]}, scene.camera, 48, IpbrEstimator::Expected, 1, shading);
    const Image fine = reference(r); // the request's step, 0.5
    FrameStats atRequest, atCoarse;
    const Image plain = cpu.renderer->render(r, &atRequest);
    cpu.renderer->setCoarsestExpectedStep(1.0);
    const Image coarse = cpu.renderer->render(r, &atCoarse);
    FrameRequest c = r;
    c.settings.base.stepFraction = 1.0;
    const Image coarseReference = reference(c);
    expectPsnrAtLeast(name, coarse, coarseReference, 100.0);
    const double own = compareImages(coarseReference, fine).rmse, ours = compareImages(coarse, fine).rmse;
    const double between = compareImages(coarse, coarseReference).rmse;
    EXPECT_GT(own, 0.0) << name << ": the coarser step is meant to change the image";
    EXPECT_LE(std::abs(ours - own), between * (1.0 + 1e-9) + 1e-12) << name;
    EXPECT_LT(atCoarse.samples, atRequest.samples) << name;
    // A step finer than the request's, the stochastic estimator and 0 keep the request's step.
    cpu.renderer->setCoarsestExpectedStep(0.25);
    EXPECT_TRUE(identical(cpu.renderer->render(r), plain)) << name;
    FrameRequest s = r;
    s.settings.estimator = IpbrEstimator::Stochastic;
    cpu.renderer->setCoarsestExpectedStep(1.0);
    const Image stochasticCoarse = cpu.renderer->render(s);
    cpu.renderer->setCoarsestExpectedStep(0.0);
    EXPECT_TRUE(identical(cpu.renderer->render(s), stochasticCoarse)) << name;
    EXPECT_TRUE(identical(cpu.renderer->render(r), plain)) << name;
  }
  EXPECT_THROW(cpu.renderer->setCoarsestExpectedStep(-1.0), RequestError);
  EXPECT_THROW(cpu.renderer->setCoarsestExpectedStep(std::numeric_limits<double>::quiet_NaN()), RequestError);
}

TEST(CpuExpected, AlphaZeroEverywhereGivesExactlyTheBackground) {
  TwoFieldScene scene;
  const TransferFunction clear({{0.0, {1.0, 1.0, 1.0}}}, {{0.0, 0.0}}, 1.0);
  Cpu cpu;
  FrameRequest r = requestFor(scene.volume, {{0, clear}}, scene.camera, 16, IpbrEstimator::Expected, 1);
  r.settings.base.background = {0.1, 0.2, 0.3, 1.0};
  FrameStats stats;
  const Image image = cpu.renderer->render(r, &stats);
  EXPECT_EQ(stats.samples, 0);
  EXPECT_EQ(stats.residentBricks, 0);
  for (std::size_t p = 0; p < image.pixelCount(); ++p)
    for (int c = 0; c < 4; ++c) ASSERT_EQ(image.rgba[4 * p + c], static_cast<float>(r.settings.base.background[c]));
}

// --- the SIMD path against the scalar one ------------------------------------------------------

TEST(CpuSimd, TheSimdPathMatchesTheScalarPathForEveryScalarTypeShadedAndNot) {
  std::cout << "  SIMD target: " << CpuRenderer::simdTarget() << "\n";
  struct Case {
    std::string name;
    ScalarType type;
    double scale;
    double offset;
  };
  const std::vector<Case> cases{{"uint8", ScalarType::UInt8, 250.0, 0.0},
                                {"uint16", ScalarType::UInt16, 60000.0, 0.0},
                                {"int16", ScalarType::Int16, 30000.0, -10000.0},
                                {"float", ScalarType::Float32, 1.0, 0.0}};
  for (const Case& c : cases) {
    Volume v({40, 40, 36}, {1.0, 0.9, 1.1}, 8,
             {{c.type, [&](std::int64_t x, std::int64_t y, std::int64_t z) {
                 const double b = blob(x, y, z);
                 return c.type == ScalarType::Float32 ? b : std::round(c.scale * b + c.offset);
               }, {}}});
    const double lo = c.offset, hi = c.offset + c.scale;
    const TransferFunction tf({{lo, {1.0, 0.2, 0.1}}, {lo + 0.5 * (hi - lo), {0.2, 0.9, 0.4}}, {hi, {1.0, 0.9, 0.2}}},
                              {{lo, 0.0}, {lo + 0.2 * (hi - lo), 0.0}, {lo + 0.6 * (hi - lo), 0.3}, {hi, 0.5}}, 1.0);
    Camera camera = v.framingCamera();
    camera.fovYDegrees = 20.0;
    GpuMemoryAccount account("simd", std::int64_t{256} << 20);
    CpuRenderer simd(account, 2, true), scalar(account, 2, false);
    for (bool shading : {false, true}) {
      const FrameRequest r = requestFor(v, {{0, tf}}, camera, 48, IpbrEstimator::Expected, 1, shading);
      const Image fast = simd.render(r), slow = scalar.render(r);
      const std::string name = "cpu_simd_" + c.name + (shading ? "_shaded" : "");
      // Float rounding only (FMA, Highway's log1p / expm1 / exp / log, float positions within a
      // block): far below 1e-5 RMSE.
      expectPsnrAtLeast(name + "_vs_scalar", fast, slow, 100.0);
      expectPsnrAtLeast(name + "_vs_reference", fast, reference(r), 100.0);
    }
  }
}

/// A plain block of random voxels of type T (edge^3, block-local), for the SIMD batch alone.
template <typename T> cpu::VoxelBlock randomBlock(ScalarType type, std::int64_t edge, double low, double high) {
  cpu::VoxelBlock block;
  block.type = type;
  block.edge = edge;
  block.bytes.resize(static_cast<std::size_t>(edge * edge * edge) * sizeof(T));
  std::mt19937 random(7);
  std::uniform_real_distribution<double> value(low, high);
  T* voxels = reinterpret_cast<T*>(block.bytes.data());
  for (std::int64_t i = 0; i < edge * edge * edge; ++i) voxels[i] = static_cast<T>(value(random));
  return block;
}

// Unshaded batches take two vectors a step (more work in flight); the shaded ones and a batch's
// odd last vector one. The lanes must not see which: the same operations, the same bits.
TEST(CpuSimd, TwoVectorsAStepGiveTheBitsOfOneVectorAStep) {
  const int lanes = cpu::sampleBatchLanes();
  ASSERT_LE(2 * lanes, cpu::kSampleBatch);
  struct Case {
    std::string name;
    cpu::VoxelBlock block;
    double low, high;
  };
  std::vector<Case> cases;
  cases.push_back({"uint8", randomBlock<std::uint8_t>(ScalarType::UInt8, 20, 0.0, 255.0), 0.0, 255.0});
  cases.push_back({"uint16", randomBlock<std::uint16_t>(ScalarType::UInt16, 20, 0.0, 60000.0), 0.0, 60000.0});
  cases.push_back({"int16", randomBlock<std::int16_t>(ScalarType::Int16, 20, -10000.0, 20000.0), -10000.0, 20000.0});
  cases.push_back({"float", randomBlock<float>(ScalarType::Float32, 20, -1.0, 2.0), -1.0, 2.0});
  for (const Case& c : cases) {
    const double lo = c.low, hi = c.high;
    const cpu::DenseTransferFunction tf(TransferFunction(
        {{lo, {1.0, 0.2, 0.1}}, {lo + 0.5 * (hi - lo), {0.2, 0.9, 0.4}}, {hi, {1.0, 0.9, 0.2}}},
        {{lo, 0.0}, {lo + 0.2 * (hi - lo), 0.0}, {lo + 0.6 * (hi - lo), 0.3}, {hi, 0.5}}, 1.0));
    auto batchOf = [&](int count, bool shading) {
      auto b = std::make_unique<cpu::SampleBatch>();
      b->block = &c.block;
      b->tf = &tf;
      b->first = {2.3, 3.7, 4.1};
      b->stride = glm::dvec3(0.31, 0.17, 0.23) * (16.0 / lanes); // 2 lanes samples stay within the block
      b->count = count;
      b->length = 0.43f;
      b->colour = true;
      b->shading = shading;
      b->ambient = 0.3f;
      b->diffuse = 0.7f;
      b->direction = {0.0f, 0.0f, 1.0f};
      cpu::sampleBatch(*b);
      return b;
    };
    const auto pair = batchOf(2 * lanes, false), single = batchOf(lanes, false), shaded = batchOf(2 * lanes, true);
    int nonZero = 0;
    for (int j = 0; j < 2 * lanes; ++j) {
      // The alphas do not depend on the shading, which takes the one-vector path.
      EXPECT_EQ(std::memcmp(&pair->alpha[j], &shaded->alpha[j], sizeof(float)), 0) << c.name << " sample " << j;
      nonZero += pair->alpha[j] > 0.0f ? 1 : 0;
      if (j >= lanes || !(pair->alpha[j] > 0.0f)) continue;
      EXPECT_EQ(std::memcmp(&pair->alpha[j], &single->alpha[j], sizeof(float)), 0) << c.name << " sample " << j;
      EXPECT_EQ(std::memcmp(&pair->red[j], &single->red[j], sizeof(float)), 0) << c.name << " sample " << j;
      EXPECT_EQ(std::memcmp(&pair->green[j], &single->green[j], sizeof(float)), 0) << c.name << " sample " << j;
      EXPECT_EQ(std::memcmp(&pair->blue[j], &single->blue[j], sizeof(float)), 0) << c.name << " sample " << j;
    }
    EXPECT_GT(nonZero, lanes / 2) << c.name << ": the TF must reach most samples for the test to mean something";
  }
}

TEST(CpuSimd, BlocksWithMissingValuesAndInfinitiesTakeTheSimdPathAndMatchTheScalarPath) {
  // Every block of these fields holds a special voxel (a hole every 11 voxels), so every sample
  // of the SIMD renderer goes through the masked batch, shaded or not, and the stochastic
  // estimator's alphas too.
  const auto nan = std::numeric_limits<double>::quiet_NaN();
  const auto inf = std::numeric_limits<double>::infinity();
  auto holed = [](double scale, double offset, double missing, bool round) {
    return [=](std::int64_t x, std::int64_t y, std::int64_t z) {
      if ((x + 2 * y + 3 * z) % 11 == 0) return missing;
      const double b = scale * blob(x, y, z) + offset;
      return round ? std::round(b) : b;
    };
  };
  struct Case {
    std::string name;
    FieldSpec field;
    double low, high;
  };
  const std::vector<Case> cases{
      {"float_nan", {ScalarType::Float32, holed(1.0, 0.0, nan, false), {}}, 0.0, 1.0},
      {"float_nan_and_inf", {ScalarType::Float32, [&](std::int64_t x, std::int64_t y, std::int64_t z) {
                               if ((x + y + z) % 13 == 0) return x % 2 ? inf : -inf;
                               return holed(1.0, 0.0, nan, false)(x, y, z);
                             }, {}}, 0.0, 1.0},
      {"float_missing", {ScalarType::Float32, holed(1.0, 0.0, -999.0, false), -999.0}, 0.0, 1.0},
      {"uint8_missing", {ScalarType::UInt8, holed(250.0, 0.0, 255.0, true), 255.0}, 0.0, 250.0},
      {"uint16_missing", {ScalarType::UInt16, holed(60000.0, 0.0, 65535.0, true), 65535.0}, 0.0, 60000.0},
      {"int16_missing", {ScalarType::Int16, holed(30000.0, -10000.0, -32768.0, true), -32768.0}, -10000.0, 20000.0},
  };
  for (const Case& c : cases) {
    Volume v({40, 40, 36}, {1.0, 0.9, 1.1}, 8, {c.field});
    const double lo = c.low, hi = c.high;
    const TransferFunction tf({{lo, {1.0, 0.2, 0.1}}, {lo + 0.5 * (hi - lo), {0.2, 0.9, 0.4}}, {hi, {1.0, 0.9, 0.2}}},
                              {{lo, 0.0}, {lo + 0.2 * (hi - lo), 0.0}, {lo + 0.6 * (hi - lo), 0.3}, {hi, 0.5}}, 1.0);
    Camera camera = v.framingCamera();
    camera.fovYDegrees = 20.0;
    GpuMemoryAccount account("simd-special", std::int64_t{256} << 20);
    CpuRenderer simd(account, 2, true), scalar(account, 2, false);
    for (bool shading : {false, true}) {
      const FrameRequest r = requestFor(v, {{0, tf}}, camera, 48, IpbrEstimator::Expected, 1, shading);
      const Image fast = simd.render(r), slow = scalar.render(r);
      const std::string name = "cpu_simd_special_" + c.name + (shading ? "_shaded" : "");
      // Float rounding only, as for plain blocks: far below 1e-5 RMSE.
      expectPsnrAtLeast(name + "_vs_scalar", fast, slow, 100.0);
      expectPsnrAtLeast(name + "_vs_reference", fast, reference(r), 100.0);
    }
    // The stochastic estimator takes its alphas from the batch: a birth flips only where a draw
    // falls within a rounding of the alpha, so the images agree to a few pixels at most.
    const FrameRequest r = requestFor(v, {{0, tf}}, camera, 48, IpbrEstimator::Stochastic, 4, false);
    const Image fast = simd.render(r), slow = scalar.render(r);
    std::size_t differing = 0;
    for (std::size_t i = 0; i < fast.rgba.size(); i += 4)
      differing += std::memcmp(&fast.rgba[i], &slow.rgba[i], 4 * sizeof(float)) != 0 ? 1 : 0;
    EXPECT_LE(differing, fast.rgba.size() / 4 / 1000 + 1) << c.name << ": stochastic pixels differing";
  }
}

// --- requests and memory ------------------------------------------------------------------------

TEST(CpuRequests, BadRequestsAreRejectedWithRequestError) {
  TwoFieldScene scene;
  Cpu cpu;
  const FrameRequest good = requestFor(scene.volume, scene.layers, scene.camera, 8, IpbrEstimator::Expected, 1);
  std::vector<std::pair<std::string, std::function<void(FrameRequest&)>>> bad{
      {"no bricks", [](FrameRequest& r) { r.scene.bricks = nullptr; }},
      {"zero width", [](FrameRequest& r) { r.settings.base.width = 0; }},
      {"zero ensembles", [](FrameRequest& r) { r.settings.ensembles = 0; }},
      {"too many ensembles", [](FrameRequest& r) { r.settings.ensembles = kMaxEnsembles + 1; }},
      {"step out of range", [](FrameRequest& r) { r.scene.step = 1; }},
      {"field out of range", [](FrameRequest& r) { r.scene.layers[0].field = 7; }},
      {"step fraction", [](FrameRequest& r) { r.settings.base.stepFraction = 0.0; }},
      {"NaN step fraction", [](FrameRequest& r) { r.settings.base.stepFraction = std::nan(""); }},
      {"negative shading", [](FrameRequest& r) { r.settings.base.shading.diffuse = -1.0; }},
      {"background", [](FrameRequest& r) { r.settings.base.background.a = 2.0; }},
      {"negative threads", [](FrameRequest& r) { r.settings.base.threads = -1; }},
      {"bad camera", [](FrameRequest& r) { r.camera.target = r.camera.eye; }},
  };
  for (auto& [name, change] : bad) {
    FrameRequest r = good;
    change(r);
    EXPECT_THROW(cpu.renderer->render(r), RequestError) << name;
  }
  EXPECT_NO_THROW(cpu.renderer->render(good));
}

TEST(CpuResidency, ABudgetTooSmallThrowsAndHoldsNothingAndTheBytesAreReleased) {
  TwoFieldScene scene;
  {
    GpuMemoryAccount small("small", 4096);
    CpuRenderer renderer(small, 1);
    const FrameRequest r = requestFor(scene.volume, scene.layers, scene.camera, 8, IpbrEstimator::Expected, 1);
    EXPECT_THROW(renderer.render(r), GpuBudgetExceeded);
    EXPECT_EQ(small.used(), 0);
  }
  GpuMemoryAccount account("big", std::int64_t{64} << 20);
  {
    CpuRenderer renderer(account, 1);
    FrameRequest r = requestFor(scene.volume, scene.layers, scene.camera, 8, IpbrEstimator::Expected, 1);
    FrameStats first, second;
    renderer.render(r, &first);
    EXPECT_GT(first.brickBytes, 0);
    EXPECT_EQ(account.used(GpuMemoryUse::Bricks), first.brickBytes);
    // Only the ring's layer: the blob's blocks are freed.
    r.scene.layers = {scene.layers[1]};
    renderer.render(r, &second);
    EXPECT_LT(second.brickBytes, first.brickBytes);
    EXPECT_EQ(account.used(GpuMemoryUse::Bricks), second.brickBytes);
  }
  EXPECT_EQ(account.used(), 0);
}

// --- the stochastic estimator -------------------------------------------------------------------

TEST(CpuStochastic, TheMeanOverNEnsemblesIsWithinTheBernoulliVarianceOfTheExpectedImage) {
  // Per pixel, each ensemble's alpha is a Bernoulli draw (born or not) whose probability is the
  // expected image's alpha A (the same samples and termination): the mean of N draws has
  // variance A (1 - A) / N. Z = sum over pixels of (mean - A)^2 / (A (1 - A) / N) has
  // expectation M (the pixel count) and variance sum_i ((1 + 3 (N - 2) p q) / (N p q) - 1), the
  // binomial's fourth central moment; the pixels are independent (their own RNG keys).
  // Colour channels lie in [0, 1], so their variance is at most mu (1 - mu) (Bhatia-Davis) and
  // the same Z is at most M in expectation.
  TwoFieldScene scene;
  Cpu cpu;
  const int n = 16;
  // Unshaded: the colours then lie in [0, 1] (shading's specular term may pass 1).
  FrameRequest r = requestFor(scene.volume, scene.layers, scene.camera, 64, IpbrEstimator::Expected, 1, false);
  const Image expected = cpu.renderer->render(r);
  r.settings.estimator = IpbrEstimator::Stochastic;
  r.settings.ensembles = n;
  r.settings.seed = 12345;
  const Image mean = cpu.renderer->render(r);
  for (int c = 0; c < 4; ++c) {
    double z = 0.0, expectation = 0.0, variance = 0.0;
    for (std::size_t p = 0; p < expected.pixelCount(); ++p) {
      const double mu = expected.rgba[4 * p + c];
      if (!(mu > 0.02 && mu < 0.98)) continue; // the variance formula's tails are heavy near 0 and 1
      const double pq = mu * (1.0 - mu), v = pq / n, d = mean.rgba[4 * p + c] - mu;
      z += d * d / v;
      expectation += 1.0;
      variance += (1.0 + 3.0 * (n - 2) * pq) / (n * pq) - 1.0;
    }
    std::cout << "  channel " << c << ": Z " << z << " for " << expectation << " pixels (s.d. " << std::sqrt(variance) << ")\n";
    ASSERT_GT(expectation, 200.0);
    EXPECT_LT(z, expectation + 5.0 * std::sqrt(variance)) << "channel " << c;
    if (c == 3) {
      EXPECT_GT(z, expectation - 5.0 * std::sqrt(variance)) << "alpha is exactly Bernoulli";
    }
  }
}

TEST(CpuStochastic, ErrorAgainstTheReferenceFallsAsOneOverRootN) {
  TwoFieldScene scene;
  Cpu cpu;
  FrameRequest r = requestFor(scene.volume, scene.layers, scene.camera, 48, IpbrEstimator::Stochastic, 1);
  const Image expected = reference(r);
  const int counts[] = {1, 4, 16, 64};
  double x[4], y[4], sy[4];
  for (int i = 0; i < 4; ++i) {
    // Independent runs (different seeds), so the four errors are independent estimates.
    r.settings.ensembles = counts[i];
    r.settings.seed = 1000u + static_cast<std::uint32_t>(i);
    const ErrorStats e = errorStats(cpu.renderer->render(r), expected);
    x[i] = std::log(double(counts[i]));
    y[i] = 0.5 * std::log(e.mse);
    sy[i] = 0.5 * e.relativeStandardError;
    std::cout << "  N = " << counts[i] << ": RMSE " << std::sqrt(e.mse) << " (relative s.e. of MSE "
              << e.relativeStandardError << ")\n";
  }
  const double mx = (x[0] + x[1] + x[2] + x[3]) / 4.0, my = (y[0] + y[1] + y[2] + y[3]) / 4.0;
  double sxx = 0.0, sxy = 0.0, var = 0.0;
  for (int i = 0; i < 4; ++i) {
    sxx += (x[i] - mx) * (x[i] - mx);
    sxy += (x[i] - mx) * (y[i] - my);
  }
  for (int i = 0; i < 4; ++i) var += (x[i] - mx) * (x[i] - mx) * sy[i] * sy[i];
  const double slope = sxy / sxx, slopeError = std::sqrt(var) / sxx;
  std::cout << "  slope " << slope << " +- " << slopeError << "\n";
  // Unbiased (the expected estimator matches the reference to 100 dB, a bias far below the noise
  // at N = 64), so the slope is -0.5 in expectation; its standard error here is about 0.01.
  EXPECT_NEAR(slope, -0.5, 0.05);
  EXPECT_NEAR(slope, -0.5, 5.0 * slopeError + 0.005);
}

TEST(CpuStochastic, TheSameSeedGivesTheSameImageAndAnotherSeedOrFrameAnother) {
  TwoFieldScene scene;
  Cpu cpu;
  FrameRequest r = requestFor(scene.volume, scene.layers, scene.camera, 32, IpbrEstimator::Stochastic, 2);
  r.settings.seed = 7;
  const Image a = cpu.renderer->render(r);
  EXPECT_TRUE(identical(a, cpu.renderer->render(r)));
  r.settings.seed = 8;
  EXPECT_FALSE(identical(a, cpu.renderer->render(r)));
  r.settings.seed = 7;
  r.settings.frame = 1;
  EXPECT_FALSE(identical(a, cpu.renderer->render(r)));
}

// --- meshes -------------------------------------------------------------------------------------

TEST(CpuFusion, AnOpaqueMeshMatchesTheReferenceTo100Db) {
  // Opacity 1 survives in every ensemble: the expected estimator is then exact.
  TwoFieldScene scene;
  Cpu cpu;
  FrameRequest r = requestFor(scene.volume, scene.layers, scene.camera, 48, IpbrEstimator::Expected, 1);
  r.scene.meshes = {halfPlane(1.0f)};
  expectPsnrAtLeast("cpu_expected_opaque_mesh", cpu.renderer->render(r), reference(r), 100.0);
}

TEST(CpuFusion, ATranslucentMeshConvergesAsOneOverNAndTheExpectedEstimatorIsCloser) {
  // Intervals are cut at every mesh hit, surviving or not (the reference's rule 3), so both
  // estimators are unbiased: MSE(N) = sigma^2 / N, and MSE(64) lies within the measured standard
  // errors of MSE(4) / 16. The expected estimator's image is the stochastic one's expectation
  // given the surviving surfaces (Rao-Blackwell): with the same seed its error is lower.
  TwoFieldScene scene;
  Cpu cpu;
  FrameRequest r = requestFor(scene.volume, scene.layers, scene.camera, 48, IpbrEstimator::Stochastic, 1);
  r.scene.meshes = {halfPlane(0.4f)};
  const Image expected = reference(r);
  const int counts[] = {4, 64};
  ErrorStats at[2][2];
  for (int i = 0; i < 2; ++i)
    for (int e = 0; e < 2; ++e) {
      r.settings.estimator = e == 0 ? IpbrEstimator::Stochastic : IpbrEstimator::Expected;
      r.settings.ensembles = counts[i];
      r.settings.seed = 77u + static_cast<std::uint32_t>(i);
      at[e][i] = errorStats(cpu.renderer->render(r), expected);
      std::cout << "  " << (e == 0 ? "stochastic" : "expected") << " N = " << counts[i] << ": RMSE "
                << std::sqrt(at[e][i].mse) << " (relative s.e. " << at[e][i].relativeStandardError << ")\n";
    }
  for (int e = 0; e < 2; ++e) {
    const double predicted = at[e][0].mse / 16.0;
    const double tolerance = 5.0 * std::hypot(at[e][0].relativeStandardError, at[e][1].relativeStandardError);
    EXPECT_GT(at[e][1].mse, predicted * (1.0 - tolerance)) << (e == 0 ? "stochastic" : "expected");
    EXPECT_LT(at[e][1].mse, predicted * (1.0 + tolerance)) << (e == 0 ? "stochastic" : "expected");
  }
  EXPECT_LT(at[1][0].mse, at[0][0].mse);
  EXPECT_LT(at[1][1].mse, at[0][1].mse);
}

} // namespace
} // namespace apbr::renderer
