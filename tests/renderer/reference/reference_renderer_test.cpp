// The CPU reference ray caster against closed forms (the rule is written at the top of
// renderer/src/reference/reference_renderer.cpp). Each test checks one behaviour; the expected
// numbers come from the emission-absorption integral, never from an earlier run.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "test_support.hpp"

#include <glm/gtc/matrix_transform.hpp>
#include <gtest/gtest.h>

#include <cmath>
#include <cstring>
#include <fstream>
#include <functional>
#include <limits>
#include <memory>
#include <numbers>

namespace apbr::renderer {
namespace {

constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
constexpr double kInf = std::numeric_limits<double>::infinity();

/// A dataset in RAM and the cache the renderer reads it through.
struct Volume {
  std::unique_ptr<MemoryDataset> data;
  std::unique_ptr<BrickCache> cache;

  Volume(Index3 dims, glm::dvec3 spacing, int fields = 1, std::int64_t brickSize = 8,
         ScalarType type = ScalarType::Float32, glm::dmat4 transform = glm::dmat4(1.0)) {
    DatasetInfo info;
    info.name = "test";
    info.grid.dims = dims;
    info.grid.spacing = spacing;
    // Centre the box [-0.5, dims - 0.5] of index space on the world origin.
    for (int a = 0; a < 3; ++a) info.grid.origin[a] = -spacing[a] * 0.5 * static_cast<double>(dims[a] - 1);
    info.grid.transform = transform;
    info.brickSize = brickSize;
    for (int f = 0; f < fields; ++f) {
      std::string name("f"); // append, not "f" + ...: GCC 12's -Wrestrict misfires on the latter
      name.append(std::to_string(f));
      info.fields.push_back({name, type, 0.0, 1.0, {}, ""});
    }
    data = std::make_unique<MemoryDataset>(info);
    cache = std::make_unique<BrickCache>(*data, std::int64_t{1} << 30);
  }
  const Index3& dims() const { return data->info().grid.dims; }
  void fill(std::size_t field, const std::function<double(std::int64_t, std::int64_t, std::int64_t)>& value) {
    const Index3& d = dims();
    for (std::int64_t z = 0; z < d[2]; ++z)
      for (std::int64_t y = 0; y < d[1]; ++y)
        for (std::int64_t x = 0; x < d[0]; ++x) data->set(field, 0, {x, y, z}, value(x, y, z));
  }
  void fillConstant(std::size_t field, double v) {
    fill(field, [v](std::int64_t, std::int64_t, std::int64_t) { return v; });
  }
};

TransferFunction constantTf(glm::dvec3 colour, double alpha, double dtRef) {
  return TransferFunction({{0.0, colour}}, {{0.0, alpha}}, dtRef);
}

double sigmaOf(double alpha, double dtRef) { return -std::log(1.0 - alpha) / dtRef; }

Camera orthoDown(double height = 1.0) { // looking along -z from z = 5
  Camera c;
  c.eye = {0.0, 0.0, 5.0};
  c.target = {0.0, 0.0, 0.0};
  c.projection = Projection::Orthographic;
  c.orthoHeight = height;
  return c;
}

RenderSettings exactSettings(int w, int h) {
  RenderSettings s;
  s.width = w;
  s.height = h;
  s.shading.enabled = false;
  s.terminationTransmittance = 0.0; // closed forms: no early exit
  s.threads = 2;
  return s;
}

glm::dvec4 pixel(const Image& im, int x, int y) {
  const std::size_t p = static_cast<std::size_t>(y) * static_cast<std::size_t>(im.width) + static_cast<std::size_t>(x);
  return {im.rgba[4 * p], im.rgba[4 * p + 1], im.rgba[4 * p + 2], im.rgba[4 * p + 3]};
}

void expectPixel(const Image& im, int x, int y, const glm::dvec4& expected, double tolerance) {
  const glm::dvec4 got = pixel(im, x, y);
  for (int c = 0; c < 4; ++c) EXPECT_NEAR(got[c], expected[c], tolerance) << "pixel (" << x << ", " << y << ") channel " << c;
}

bool allFinite(const Image& im) {
  for (float v : im.rgba)
    if (!std::isfinite(v)) return false;
  for (float v : im.depth)
    if (std::isnan(v)) return false;
  return true;
}

/// Bitwise comparison; on failure both images and their difference go to the test output folder.
void expectIdentical(const Image& a, const Image& b, const std::string& name) {
  const bool same = a.width == b.width && a.height == b.height &&
                    std::memcmp(a.rgba.data(), b.rgba.data(), a.rgba.size() * sizeof(float)) == 0 &&
                    std::memcmp(a.depth.data(), b.depth.data(), a.depth.size() * sizeof(float)) == 0;
  EXPECT_TRUE(same) << name << ": images differ; written to " << test::testOutputDir();
  if (!same) {
    writeImage(a, (test::testOutputDir() / (name + "-a.exr")).string());
    writeImage(b, (test::testOutputDir() / (name + "-b.exr")).string());
    writeImage(differenceImage(a, b), (test::testOutputDir() / (name + "-diff.png")).string());
  }
}

// The slab used by most tests: 6 x 6 x 10 voxels, spacing (0.5, 0.5, 0.25), centred on the
// origin, so the box is [-1.5, 1.5]^2 x [-1.25, 1.25] and a ray along z crosses L = 2.5.
constexpr double kSlabThickness = 2.5;
Volume slab(int fields = 1) { return Volume({6, 6, 10}, {0.5, 0.5, 0.25}, fields); }

TEST(ReferenceRenderer, HomogeneousSlabMatchesClosedFormForAnyStep) {
  Volume v = slab();
  v.fillConstant(0, 0.5);
  const glm::dvec3 c(0.8, 0.4, 0.2);
  const std::vector<FieldLayer> layers{{0, constantTf(c, 0.3, 0.25)}};
  const double expectedAlpha = -std::expm1(-sigmaOf(0.3, 0.25) * kSlabThickness);
  for (double fraction : {1.0, 0.5, 0.37, 0.1, 2.3}) {
    RenderSettings s = exactSettings(4, 4);
    s.stepFraction = fraction;
    const Image im = renderReference(*v.cache, 0, layers, {}, orthoDown(), s);
    for (int y = 0; y < 4; ++y)
      for (int x = 0; x < 4; ++x) expectPixel(im, x, y, glm::dvec4(c * expectedAlpha, expectedAlpha), 1e-6);
  }
}

TEST(ReferenceRenderer, ObliqueOrthographicRayMatchesExactChordLength) {
  Volume v = slab();
  v.fillConstant(0, 0.5);
  const glm::dvec3 c(0.3, 0.9, 0.6);
  const std::vector<FieldLayer> layers{{0, constantTf(c, 0.2, 0.25)}};
  Camera cam = orthoDown(0.5);
  cam.eye = {2.0, 1.0, 5.0};
  RenderSettings s = exactSettings(3, 3);
  s.stepFraction = 0.43;
  const Image im = renderReference(*v.cache, 0, layers, {}, cam, s);
  const Ray ray = cam.pixelRay(1.5, 1.5, 3, 3);
  // The ray enters and leaves through the z faces (|x|, |y| < 1.5 there): chord = L / |d.z|.
  const double chord = kSlabThickness / std::abs(ray.direction.z);
  const double alpha = -std::expm1(-sigmaOf(0.2, 0.25) * chord);
  expectPixel(im, 1, 1, glm::dvec4(c * alpha, alpha), 1e-6);
}

TEST(ReferenceRenderer, RotatedGridMatchesExactChordLength) {
  const double angle = glm::radians(35.0);
  Volume v({6, 12, 10}, {0.5, 0.5, 0.25}, 1, 8, ScalarType::Float32,
           glm::rotate(glm::dmat4(1.0), angle, glm::dvec3(1.0, 0.0, 0.0)));
  v.fillConstant(0, 0.5);
  const glm::dvec3 c(0.5, 0.5, 1.0);
  const std::vector<FieldLayer> layers{{0, constantTf(c, 0.25, 0.25)}};
  const Image im = renderReference(*v.cache, 0, layers, {}, orthoDown(0.5), exactSettings(3, 3));
  // The slab's normal is tilted by 35 degrees from the ray: chord = L / cos(35).
  const double alpha = -std::expm1(-sigmaOf(0.25, 0.25) * kSlabThickness / std::cos(angle));
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 3; ++x) expectPixel(im, x, y, glm::dvec4(c * alpha, alpha), 1e-6);
}

TEST(ReferenceRenderer, PerspectiveRaysMatchExactChordLength) {
  Volume v = slab();
  v.fillConstant(0, 0.5);
  const glm::dvec3 c(1.0, 0.7, 0.1);
  const std::vector<FieldLayer> layers{{0, constantTf(c, 0.15, 0.25)}};
  Camera cam;
  cam.eye = {0.3, -0.2, 6.0};
  cam.target = {0.0, 0.0, 0.0};
  cam.fovYDegrees = 12.0;
  RenderSettings s = exactSettings(7, 5);
  s.stepFraction = 0.31;
  const Image im = renderReference(*v.cache, 0, layers, {}, cam, s);
  for (int y = 0; y < 5; ++y)
    for (int x = 0; x < 7; ++x) {
      const Ray ray = cam.pixelRay(x + 0.5, y + 0.5, 7, 5);
      const double tFront = (1.25 - ray.origin.z) / ray.direction.z, tBack = (-1.25 - ray.origin.z) / ray.direction.z;
      for (double t : {tFront, tBack}) { // both crossings inside the z faces
        ASSERT_LT(std::abs(ray.origin.x + t * ray.direction.x), 1.5);
        ASSERT_LT(std::abs(ray.origin.y + t * ray.direction.y), 1.5);
      }
      const double alpha = -std::expm1(-sigmaOf(0.15, 0.25) * (tBack - tFront));
      expectPixel(im, x, y, glm::dvec4(c * alpha, alpha), 1e-6);
    }
}

TEST(ReferenceRenderer, SingleVoxelGridRenders) {
  Volume v({1, 1, 1}, {2.0, 2.0, 2.0}, 1, 4); // the box is [-1, 1]^3
  v.fillConstant(0, 0.5);
  const glm::dvec3 c(0.2, 0.4, 0.6);
  const std::vector<FieldLayer> layers{{0, constantTf(c, 0.4, 1.0)}};
  const Image im = renderReference(*v.cache, 0, layers, {}, orthoDown(1.0), exactSettings(2, 2));
  const double alpha = -std::expm1(-sigmaOf(0.4, 1.0) * 2.0);
  for (int y = 0; y < 2; ++y)
    for (int x = 0; x < 2; ++x) expectPixel(im, x, y, glm::dvec4(c * alpha, alpha), 1e-6);
}

TEST(ReferenceRenderer, TwoFieldsCombineAsIndependentMedia) {
  Volume v = slab(2);
  v.fillConstant(0, 0.5);
  v.fillConstant(1, 0.5);
  const glm::dvec3 c1(1.0, 0.0, 0.2), c2(0.0, 0.3, 1.0);
  const FieldLayer l1{0, constantTf(c1, 0.2, 0.25)}, l2{1, constantTf(c2, 0.5, 0.5)};
  const double s1 = sigmaOf(0.2, 0.25), s2 = sigmaOf(0.5, 0.5);
  const double alpha = -std::expm1(-(s1 + s2) * kSlabThickness);
  const glm::dvec3 colour = (s1 * c1 + s2 * c2) / (s1 + s2);
  RenderSettings s = exactSettings(2, 2);
  s.stepFraction = 0.6;
  const Image ab = renderReference(*v.cache, 0, {l1, l2}, {}, orthoDown(), s);
  const Image ba = renderReference(*v.cache, 0, {l2, l1}, {}, orthoDown(), s);
  expectPixel(ab, 0, 0, glm::dvec4(colour * alpha, alpha), 1e-6);
  expectPixel(ba, 1, 1, glm::dvec4(colour * alpha, alpha), 1e-6); // order-independent
}

TEST(ReferenceRenderer, DepthIsWhereOpacityReachesHalf) {
  Volume v = slab();
  v.fillConstant(0, 0.5);
  const std::vector<FieldLayer> layers{{0, constantTf(glm::dvec3(1.0), 0.3, 0.25)}};
  RenderSettings s = exactSettings(1, 1);
  s.stepFraction = 0.7;
  const Camera cam = orthoDown();
  const Image im = renderReference(*v.cache, 0, layers, {}, cam, s);
  const double tIn = (5.0 - cam.nearPlane) - 1.25;
  EXPECT_NEAR(im.depth[0], tIn + std::log(2.0) / sigmaOf(0.3, 0.25), 1e-5);
  // A medium too thin to reach 0.5 leaves depth at +inf.
  const std::vector<FieldLayer> thin{{0, constantTf(glm::dvec3(1.0), 0.01, 0.25)}};
  EXPECT_EQ(renderReference(*v.cache, 0, thin, {}, cam, s).depth[0], std::numeric_limits<float>::infinity());
}

TEST(ReferenceRenderer, BackgroundIsCompositedBehind) {
  Volume v = slab();
  v.fillConstant(0, 0.5);
  const glm::dvec3 c(0.9, 0.1, 0.1);
  const std::vector<FieldLayer> layers{{0, constantTf(c, 0.1, 0.25)}};
  RenderSettings s = exactSettings(1, 1);
  s.background = {0.1, 0.2, 0.3, 1.0};
  const Image im = renderReference(*v.cache, 0, layers, {}, orthoDown(), s);
  const double t = std::exp(-sigmaOf(0.1, 0.25) * kSlabThickness);
  expectPixel(im, 0, 0, glm::dvec4(c * (1.0 - t), 1.0 - t) + t * s.background, 1e-6);
}

TEST(ReferenceRenderer, EarlyTerminationErrorIsBoundedByThreshold) {
  Volume v = slab();
  v.fillConstant(0, 0.5);
  const std::vector<FieldLayer> layers{{0, constantTf(glm::dvec3(1.0), 0.6, 0.25)}}; // T(L) ~ 1e-4
  RenderSettings s = exactSettings(1, 1);
  s.terminationTransmittance = 1e-2;
  const Image im = renderReference(*v.cache, 0, layers, {}, orthoDown(), s);
  const double alpha = -std::expm1(-sigmaOf(0.6, 0.25) * kSlabThickness);
  EXPECT_NEAR(pixel(im, 0, 0).a, alpha, 1e-2);
  EXPECT_LT(pixel(im, 0, 0).a, alpha);
}

TEST(ReferenceRenderer, ConstantFieldWithShadingIsFlatAndFinite) {
  Volume v = slab();
  v.fillConstant(0, 0.5);
  const glm::dvec3 c(0.5, 0.6, 0.7);
  const std::vector<FieldLayer> layers{{0, constantTf(c, 0.3, 0.25)}};
  RenderSettings s = exactSettings(3, 3);
  s.shading = {true, 0.25, 0.5, 0.8, 16.0}; // zero gradient: c (ambient + diffuse), no specular
  const Image im = renderReference(*v.cache, 0, layers, {}, orthoDown(), s);
  ASSERT_TRUE(allFinite(im));
  const double alpha = -std::expm1(-sigmaOf(0.3, 0.25) * kSlabThickness);
  expectPixel(im, 1, 1, glm::dvec4(c * 0.75 * alpha, alpha), 1e-6);
}

TEST(ReferenceRenderer, ShadingIsTwoSidedHeadlightBlinnPhong) {
  // A ramp along z: the gradient is along z everywhere (the clamped differences at the faces
  // change its length, not its direction).
  Volume v = slab();
  v.fill(0, [](std::int64_t, std::int64_t, std::int64_t z) { return 0.1 * static_cast<double>(z); });
  const glm::dvec3 c(0.4, 0.5, 0.6);
  const std::vector<FieldLayer> layers{{0, constantTf(c, 0.2, 0.25)}};
  RenderSettings s = exactSettings(1, 1);
  s.shading = {true, 0.2, 0.5, 0.3, 10.0};
  // Along the gradient: |n.l| = 1.
  const Image along = renderReference(*v.cache, 0, layers, {}, orthoDown(), s);
  const double a1 = -std::expm1(-sigmaOf(0.2, 0.25) * kSlabThickness);
  expectPixel(along, 0, 0, glm::dvec4((c * 0.7 + 0.3) * a1, a1), 1e-6);
  // Across it (looking along -x through 3 world units): |n.l| = 0, ambient only.
  Camera side = orthoDown(0.5);
  side.eye = {5.0, 0.0, 0.0};
  const Image across = renderReference(*v.cache, 0, layers, {}, side, s);
  const double a2 = -std::expm1(-sigmaOf(0.2, 0.25) * 3.0);
  expectPixel(across, 0, 0, glm::dvec4(c * 0.2 * a2, a2), 1e-6);
}

TEST(ReferenceRenderer, ShadingNormalUsesInverseTransposeOfJacobian) {
  // Field i + k on spacing (0.5, 1, 0.25): world gradient (1/0.5, 0, 1/0.25) = (2, 0, 4), not the
  // Jacobian's (0.5, 0, 0.25). The ray runs in the x-y plane, far from the x and z faces.
  Volume v({40, 8, 8}, {0.5, 1.0, 0.25});
  v.fill(0, [](std::int64_t x, std::int64_t, std::int64_t z) { return static_cast<double>(x + z); });
  const glm::dvec3 c(0.6, 0.3, 0.9);
  const std::vector<FieldLayer> layers{{0, constantTf(c, 0.1, 0.25)}};
  const glm::dvec3 d = glm::normalize(glm::dvec3(1.0, -2.0, 0.0));
  Camera cam;
  cam.projection = Projection::Orthographic;
  cam.orthoHeight = 0.01;
  cam.eye = -10.0 * d;
  cam.target = glm::dvec3(0.0);
  cam.up = {0.0, 0.0, 1.0};
  RenderSettings s = exactSettings(1, 1);
  s.shading = {true, 0.2, 0.7, 0.4, 8.0};
  const Image im = renderReference(*v.cache, 0, layers, {}, cam, s);
  const double nl = std::abs(glm::dot(glm::normalize(glm::dvec3(2.0, 0.0, 4.0)), d)); // 0.2
  const double chord = 8.0 / std::abs(d.y);
  const double alpha = -std::expm1(-sigmaOf(0.1, 0.25) * chord);
  const glm::dvec3 shaded = c * (0.2 + 0.7 * nl) + glm::dvec3(0.4 * std::pow(nl, 8.0));
  expectPixel(im, 0, 0, glm::dvec4(shaded * alpha, alpha), 1e-6);
}

TEST(ReferenceRenderer, UnitAlphaGivesOpaqueSurfaceWithoutNaN) {
  Volume v = slab();
  v.fill(0, [](std::int64_t, std::int64_t, std::int64_t z) { return 0.1 * static_cast<double>(z); });
  const glm::dvec3 c(0.3, 0.6, 0.9);
  const std::vector<FieldLayer> layers{{0, constantTf(c, 1.0, 0.25)}};
  RenderSettings s = exactSettings(3, 3);
  s.shading = {true, 0.3, 0.6, 0.1, 32.0}; // gradient along the ray: c 0.9 + 0.1
  const Camera cam = orthoDown();
  const Image im = renderReference(*v.cache, 0, layers, {}, cam, s);
  ASSERT_TRUE(allFinite(im));
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 3; ++x) {
      EXPECT_EQ(pixel(im, x, y).a, 1.0);
      expectPixel(im, x, y, glm::dvec4(c * 0.9 + 0.1, 1.0), 1e-6);
      EXPECT_NEAR(im.depth[static_cast<std::size_t>(y * 3 + x)], 5.0 - cam.nearPlane - 1.25, 1e-5); // the front face
    }
}

TEST(ReferenceRenderer, MissingVoxelsNeverProduceNaN) {
  Volume v({12, 12, 12}, glm::dvec3(0.25), 1, 4);
  std::uint32_t state = 12345u; // a fixed LCG: the same voxels every run
  v.fill(0, [&](std::int64_t, std::int64_t, std::int64_t) {
    state = state * 1664525u + 1013904223u;
    const double u = static_cast<double>(state >> 8) / 16777216.0;
    return u < 0.3 ? kNaN : u;
  });
  const std::vector<FieldLayer> layers{
      {0, TransferFunction({{0.0, {0.0, 0.0, 1.0}}, {1.0, {1.0, 1.0, 0.0}}}, {{0.0, 0.0}, {1.0, 0.9}}, 0.25)}};
  RenderSettings s;
  s.width = 24;
  s.height = 24;
  s.threads = 2;
  const Image im = renderReference(*v.cache, 0, layers, {}, frameBox(glm::dvec3(-1.5), glm::dvec3(1.5), 1.0), s);
  ASSERT_TRUE(allFinite(im));
  EXPECT_GT(pixel(im, 12, 12).a, 0.1);
}

TEST(ReferenceRenderer, AllMissingFieldShowsOnlyTheBackground) {
  Volume v({8, 8, 8}, glm::dvec3(0.25), 1, 4);
  v.fillConstant(0, kNaN);
  const std::vector<FieldLayer> layers{{0, constantTf(glm::dvec3(1.0), 0.9, 0.25)}};
  for (bool skip : {true, false}) {
    RenderSettings s;
    s.width = s.height = 8;
    s.background = {0.1, 0.2, 0.3, 1.0};
    s.skipEmptyBricks = skip;
    ReferenceStats stats;
    const Image im = renderReference(*v.cache, 0, layers, {}, frameBox(glm::dvec3(-1.0), glm::dvec3(1.0), 1.0), s, &stats);
    for (int y = 0; y < 8; ++y)
      for (int x = 0; x < 8; ++x) EXPECT_EQ(pixel(im, x, y), glm::dvec4(glm::vec4(s.background)));
    for (float d : im.depth) EXPECT_EQ(d, std::numeric_limits<float>::infinity());
    if (skip) {
      EXPECT_EQ(stats.samples, 0); // every brick is all-missing, hence empty
    }
  }
}

TEST(ReferenceRenderer, MissingVoxelsThinTheMediumByTheirWeight) {
  // Voxels x < 3 missing, the rest constant. A ray along z at index x = 2.25 sees the valid
  // corners (x = 3) with trilinear weight 0.25: alpha = 1 - exp(-0.25 sigma L).
  Volume v = slab();
  v.fill(0, [](std::int64_t x, std::int64_t, std::int64_t) { return x < 3 ? kNaN : 0.5; });
  const glm::dvec3 c(0.7, 0.2, 0.5);
  const std::vector<FieldLayer> layers{{0, constantTf(c, 0.4, 0.25)}};
  Camera cam = orthoDown(0.01);
  cam.eye.x = cam.target.x = v.data->info().grid.origin.x + 2.25 * 0.5;
  const Image im = renderReference(*v.cache, 0, layers, {}, cam, exactSettings(1, 1));
  const double alpha = -std::expm1(-0.25 * sigmaOf(0.4, 0.25) * kSlabThickness);
  expectPixel(im, 0, 0, glm::dvec4(c * alpha, alpha), 1e-6);
}

TEST(ReferenceRenderer, InfiniteVoxelsCountAsTheTransferFunctionEnds) {
  const TransferFunction tf({{0.0, {0.0, 0.0, 1.0}}, {1.0, {1.0, 0.0, 0.0}}}, {{0.0, 0.0}, {1.0, 0.7}}, 0.25);
  auto field = [](double inf) {
    return [inf](std::int64_t x, std::int64_t y, std::int64_t z) {
      return (x + y + z) % 5 == 0 ? inf : 0.1 * static_cast<double>((x + 2 * y + z) % 7);
    };
  };
  Volume withInf = slab(), clamped = slab();
  withInf.fill(0, field(kInf));
  clamped.fill(0, field(1.0)); // the TF's last point
  Volume withNegInf = slab(), clampedLow = slab();
  withNegInf.fill(0, field(-kInf));
  clampedLow.fill(0, field(0.0));
  RenderSettings s;
  s.width = s.height = 16;
  const Camera cam = frameBox(glm::dvec3(-1.5), glm::dvec3(1.5), 1.0);
  const Image a = renderReference(*withInf.cache, 0, {{0, tf}}, {}, cam, s);
  ASSERT_TRUE(allFinite(a));
  expectIdentical(a, renderReference(*clamped.cache, 0, {{0, tf}}, {}, cam, s), "infinite-voxels");
  expectIdentical(renderReference(*withNegInf.cache, 0, {{0, tf}}, {}, cam, s),
                  renderReference(*clampedLow.cache, 0, {{0, tf}}, {}, cam, s), "negative-infinite-voxels");
}

// --- Meshes ---------------------------------------------------------------------------------

TriangleMesh square(double z, double half, glm::vec3 colour, float opacity) {
  TriangleMesh m;
  m.name = "square";
  const auto fz = static_cast<float>(z), h = static_cast<float>(half);
  m.positions = {{-h, -h, fz}, {h, -h, fz}, {h, h, fz}, {-h, h, fz}};
  m.triangles = {{0, 1, 2}, {0, 2, 3}}; // the shared edge is the diagonal x = y
  m.colour = colour;
  m.opacity = opacity;
  return m;
}

TEST(ReferenceRenderer, SemiTransparentPlaneInsideSlabMatchesClosedForm) {
  Volume v = slab();
  v.fillConstant(0, 0.5);
  const glm::dvec3 cv(0.2, 0.5, 0.9);
  const std::vector<FieldLayer> layers{{0, constantTf(cv, 0.3, 0.25)}};
  const glm::vec3 cs(0.9f, 0.6f, 0.1f);
  const double as = 0.4;
  // Shading on with ambient + diffuse = 1 and no specular: the constant volume has no gradient
  // (c (a + d) = c) and the plane faces the ray (|n.l| = 1): both keep their colours.
  RenderSettings s = exactSettings(5, 5); // pixels with x + y = 4 look through the shared edge
  s.shading = {true, 0.35, 0.65, 0.0, 32.0};
  s.stepFraction = 0.45;
  const Image im = renderReference(*v.cache, 0, layers, {square(0.0, 1.0, cs, static_cast<float>(as))}, orthoDown(), s);
  const double e = std::exp(-sigmaOf(0.3, 0.25) * kSlabThickness / 2.0);
  const glm::dvec3 c = cv * (1.0 - e) + e * (as * glm::dvec3(cs) + (1.0 - as) * cv * (1.0 - e));
  const double a = (1.0 - e) + e * (as + (1.0 - as) * (1.0 - e));
  for (int y = 0; y < 5; ++y)
    for (int x = 0; x < 5; ++x) expectPixel(im, x, y, glm::dvec4(c, a), 1e-6);
}

TEST(ReferenceRenderer, OpaqueMeshInFrontHidesTheVolume) {
  Volume v = slab();
  v.fillConstant(0, 0.5);
  const std::vector<FieldLayer> layers{{0, constantTf(glm::dvec3(1.0), 0.5, 0.25)}};
  const glm::vec3 cs(0.2f, 0.9f, 0.3f);
  RenderSettings s = exactSettings(3, 3);
  s.shading = {true, 0.3, 0.6, 0.3, 32.0}; // facing the ray: c (0.3 + 0.6) + 0.3
  const Camera cam = orthoDown();
  const Image im = renderReference(*v.cache, 0, layers, {square(2.0, 1.0, cs, 1.0f)}, cam, s);
  for (int y = 0; y < 3; ++y)
    for (int x = 0; x < 3; ++x) {
      expectPixel(im, x, y, glm::dvec4(glm::dvec3(cs) * 0.9 + 0.3, 1.0), 1e-6);
      EXPECT_NEAR(im.depth[static_cast<std::size_t>(y * 3 + x)], 5.0 - cam.nearPlane - 2.0, 1e-6);
    }
}

TEST(ReferenceRenderer, MeshesOutsideTheBoxCompositeInDepthOrder) {
  Volume v = slab();
  v.fillConstant(0, 0.5);
  const glm::dvec3 cv(0.5, 0.5, 0.5);
  const std::vector<FieldLayer> layers{{0, constantTf(cv, 0.2, 0.25)}};
  const glm::vec3 front(1.0f, 0.0f, 0.0f), back(0.0f, 0.0f, 1.0f);
  RenderSettings s = exactSettings(2, 2);
  // Given in back-to-front order on purpose: the renderer sorts the hits.
  const std::vector<TriangleMesh> meshes{square(-2.0, 1.0, back, 0.5f), square(3.0, 1.0, front, 0.25f)};
  const Image im = renderReference(*v.cache, 0, layers, meshes, orthoDown(), s);
  const double av = -std::expm1(-sigmaOf(0.2, 0.25) * kSlabThickness);
  const glm::dvec3 c = 0.25 * glm::dvec3(front) + 0.75 * (cv * av + (1.0 - av) * 0.5 * glm::dvec3(back));
  const double a = 0.25 + 0.75 * (av + (1.0 - av) * 0.5);
  expectPixel(im, 0, 1, glm::dvec4(c, a), 1e-6);
}

// --- Empty-space skipping and determinism ---------------------------------------------------

std::vector<FieldLayer> blobLayers() {
  return {{0, TransferFunction({{0.0, {1.0, 0.5, 0.0}}, {1.0, {1.0, 1.0, 0.8}}}, {{0.0, 0.0}, {0.2, 0.0}, {1.0, 0.6}}, 0.1)}};
}

Volume blob() {
  Volume v({24, 20, 22}, {0.1, 0.12, 0.1}, 1, 8);
  v.fill(0, [](std::int64_t x, std::int64_t y, std::int64_t z) {
    const double dx = x - 8.0, dy = y - 9.0, dz = z - 12.0;
    return std::exp(-(dx * dx + dy * dy + dz * dz) / 20.0);
  });
  return v;
}

TEST(ReferenceRenderer, EmptyBrickSkippingChangesNothing) {
  Volume v = blob();
  RenderSettings s;
  s.width = 40;
  s.height = 32;
  const Camera cam = frameBox(glm::dvec3(-1.3), glm::dvec3(1.3), 40.0 / 32.0);
  ReferenceStats with, without;
  const Image a = renderReference(*v.cache, 0, blobLayers(), {}, cam, s, &with);
  s.skipEmptyBricks = false;
  const Image b = renderReference(*v.cache, 0, blobLayers(), {}, cam, s, &without);
  expectIdentical(a, b, "skip-empty-bricks");
  EXPECT_GT(with.skippedSamples, 0);
  EXPECT_EQ(without.skippedSamples, 0);
  EXPECT_EQ(with.samples + with.skippedSamples, without.samples);
  EXPECT_GT(pixel(a, 20, 16).a, 0.0);
}

TEST(ReferenceRenderer, SkippingIsExactBetweenBricksWithDisjointRanges) {
  // Bricks of 4: x < 4 holds 0, x >= 4 holds 1; the TF is non-zero only around 0.5, which only
  // interpolation across the brick boundary produces. Each brick alone is empty under the TF.
  Volume v({8, 4, 4}, glm::dvec3(0.25), 1, 4);
  v.fill(0, [](std::int64_t x, std::int64_t, std::int64_t) { return x < 4 ? 0.0 : 1.0; });
  const std::vector<FieldLayer> layers{
      {0, TransferFunction({{0.0, glm::dvec3(1.0)}}, {{0.3, 0.0}, {0.5, 0.9}, {0.7, 0.0}}, 0.25)}};
  RenderSettings s = exactSettings(17, 2);
  const Camera cam = orthoDown(2.0 / 8.5); // 17 x 2 pixels over the box's whole x extent [-1, 1]
  ReferenceStats with;
  const Image a = renderReference(*v.cache, 0, layers, {}, cam, s, &with);
  s.skipEmptyBricks = false;
  const Image b = renderReference(*v.cache, 0, layers, {}, cam, s);
  expectIdentical(a, b, "skip-disjoint-bricks");
  EXPECT_GT(pixel(a, 8, 0).a, 0.5);  // world x = 0 is index x = 3.5: value 0.5
  EXPECT_EQ(pixel(a, 1, 0).a, 0.0);
  EXPECT_GT(with.skippedSamples, 0); // the inner parts of both bricks are skipped
}

TEST(ReferenceRenderer, DeterministicAcrossRunsAndThreadCounts) {
  Volume v = blob();
  RenderSettings s;
  s.width = 33;
  s.height = 27;
  s.threads = 1;
  const Camera cam = frameBox(glm::dvec3(-1.3), glm::dvec3(1.3), 33.0 / 27.0);
  const std::vector<TriangleMesh> meshes{square(0.1, 0.8, glm::vec3(0.3f, 0.8f, 0.4f), 0.3f)};
  const Image one = renderReference(*v.cache, 0, blobLayers(), meshes, cam, s);
  for (int threads : {1, 2, 3, 8}) {
    s.threads = threads;
    expectIdentical(one, renderReference(*v.cache, 0, blobLayers(), meshes, cam, s), "threads-" + std::to_string(threads));
  }
}

TEST(ReferenceRenderer, RendersRealNucleonData) {
  APBR_REQUIRE_SHARED_DATA();
  // nucleon.raw is 41^3 raw uint8 (nucleon.nrrd): read directly, no importer needed.
  std::ifstream in(test::sharedData("nucleon/nucleon.raw"), std::ios::binary);
  ASSERT_TRUE(in) << "nucleon/nucleon.raw missing";
  Volume v({41, 41, 41}, glm::dvec3(1.0), 1, 16, ScalarType::UInt8);
  const auto voxels = v.data->voxels(0, 0);
  in.read(reinterpret_cast<char*>(voxels.data()), static_cast<std::streamsize>(voxels.size()));
  ASSERT_EQ(in.gcount(), static_cast<std::streamsize>(voxels.size()));
  const std::vector<FieldLayer> layers{{0, TransferFunction({{0.0, {0.1, 0.2, 0.8}}, {128.0, {0.9, 0.8, 0.3}}, {255.0, {1.0, 1.0, 1.0}}},
                                                            {{0.0, 0.0}, {40.0, 0.0}, {255.0, 0.5}}, 1.0)}};
  RenderSettings s;
  s.width = s.height = 128;
  s.background = {0.0, 0.0, 0.0, 1.0};
  ReferenceStats stats;
  const Image im = renderReference(*v.cache, 0, layers, {}, frameBox(glm::dvec3(-20.5), glm::dvec3(20.5), 1.0), s, &stats);
  writeImage(im, (test::testOutputDir() / "reference-nucleon.png").string()); // to look at
  ASSERT_TRUE(allFinite(im));
  int lit = 0;
  for (std::size_t p = 0; p < im.pixelCount(); ++p) lit += im.rgba[4 * p] > 0.05f ? 1 : 0;
  EXPECT_GT(lit, 100) << "the nucleon should cover part of the image";
  EXPECT_GT(stats.skippedSamples, 0); // its corners are empty under this TF
  // The image itself: real data has no closed form, but the reference is deterministic double
  // precision (each pixel's ray alone, whatever the thread count), so its image is pinned by a
  // hash. Channels are rounded to 2^-16 first, so a last-bit difference of another compiler or
  // libm cannot flip it (a value lies within 1e-16 of a rounding boundary with odds about 1e-11)
  // while any change of the rule beyond 1.5e-5 in one channel of one pixel does. After an
  // intended change of the reference's rule: look at reference-nucleon.png in the test output,
  // then paste the hash this test prints into kNucleonHash.
  constexpr std::uint64_t kNucleonHash = 0x7e7fd42fad8255dbull;
  std::uint64_t hash = 0xcbf29ce484222325ull; // FNV-1a, 64 bits
  for (const float channel : im.rgba) {
    const auto q = static_cast<std::uint32_t>(static_cast<std::int32_t>(std::lround(double(channel) * 65536.0)));
    for (int b = 0; b < 4; ++b) hash = (hash ^ ((q >> (8 * b)) & 0xFFu)) * 0x100000001b3ull;
  }
  EXPECT_EQ(hash, kNucleonHash) << "the nucleon's reference image changed: hash 0x" << std::hex << hash;
}

TEST(ReferenceRenderer, BadRequestsAreRejected) {
  Volume v = slab();
  const std::vector<FieldLayer> layers{{0, constantTf(glm::dvec3(1.0), 0.3, 0.25)}};
  const Camera cam = orthoDown();
  RenderSettings s = exactSettings(2, 2);
  EXPECT_THROW(renderReference(*v.cache, 1, layers, {}, cam, s), RequestError);                    // step
  EXPECT_THROW(renderReference(*v.cache, 0, {{3, constantTf(glm::dvec3(1.0), 0.3, 1.0)}}, {}, cam, s), RequestError);
  Camera bad = cam;
  bad.up = {0.0, 0.0, 1.0};
  EXPECT_THROW(renderReference(*v.cache, 0, layers, {}, bad, s), RequestError);
  RenderSettings badSettings = s;
  badSettings.stepFraction = 0.0;
  EXPECT_THROW(renderReference(*v.cache, 0, layers, {}, cam, badSettings), RequestError);
  badSettings = s;
  badSettings.width = 0;
  EXPECT_THROW(renderReference(*v.cache, 0, layers, {}, cam, badSettings), RequestError);
  TriangleMesh broken = square(0.0, 1.0, glm::vec3(1.0f), 0.5f);
  broken.triangles.push_back({0, 1, 9});
  EXPECT_THROW(renderReference(*v.cache, 0, layers, {broken}, cam, s), RequestError);
}

} // namespace
} // namespace apbr::renderer
