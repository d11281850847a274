#pragma once
// The numerical-stability stress suite's one scene type and its checks. Every case renders the
// same small scene with the CPU reference, O-PBR, stochastic I-PBR and expected I-PBR (llvmpipe
// where there is no GPU), and checks: no NaN or Inf pixel, every channel in [0, 1]
// (premultiplied), and agreement with the reference where the method defines it:
//  - expected I-PBR: the reference's integral in float, within one 8-bit level of RMSE;
//  - stochastic I-PBR (unbiased) and O-PBR (biased by its opaque particles): with A and B two
//    renders of N ensembles under different seeds, E|A - B|^2 = 2 v / N and
//    E|A - ref|^2 = v / N + bias^2 (v the per-pixel variance of one ensemble). So
//    mse(A, ref) <= 4 * mse(A, B) / 2 + bias^2 + one 8-bit level^2 fails only where the error is
//    far beyond the estimator's own noise, with bias 0 for I-PBR and kOpbrBias for O-PBR.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace apbr::renderer::stress {

inline constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
inline constexpr double kInf = std::numeric_limits<double>::infinity();
/// One 8-bit display level: what "agrees with the reference" means for a deterministic method.
inline constexpr double kLevel = 1.0 / 255.0;
/// O-PBR's bias bound: opaque particles of radius r stand for a continuous medium, which leaves
/// a plateau in the error that more sets do not remove; bench/RESULTS.md measures it at or
/// below 0.009 RMSE on ch2 and below 0.003 on smooth blobs. Twice the largest.
inline constexpr double kOpbrBias = 0.02;

/// A dataset in RAM with one float32 field of grid `dims` (box centred on the origin, `spacing`
/// per axis) and the layer that draws it.
struct StressScene {
  std::unique_ptr<MemoryDataset> data;
  std::unique_ptr<BrickCache> cache;
  std::vector<FieldLayer> layers;

  StressScene(Index3 dims, glm::dvec3 spacing, const std::function<double(const Index3&)>& value,
              std::int64_t brickSize = 8) {
    DatasetInfo info;
    info.name = "stress";
    info.grid.dims = dims;
    info.grid.spacing = spacing;
    for (int a = 0; a < 3; ++a) info.grid.origin[a] = -spacing[a] * 0.5 * static_cast<double>(dims[a] - 1);
    info.brickSize = brickSize;
    info.fields.push_back({"f", ScalarType::Float32, 0.0, 1.0, {}, ""});
    data = std::make_unique<MemoryDataset>(info);
    for (std::int64_t z = 0; z < dims[2]; ++z)
      for (std::int64_t y = 0; y < dims[1]; ++y)
        for (std::int64_t x = 0; x < dims[0]; ++x) data->set(0, 0, {x, y, z}, value({x, y, z}));
    cache = std::make_unique<BrickCache>(*data, std::int64_t{1} << 28);
    layers.push_back({0, rampTf(0.4, info.grid.smallestWorldSpacing())});
  }

  const DatasetInfo& info() const { return data->info(); }

  /// Colour from red to yellow over [0, 1]; opacity rising from 0 to `alpha` per dtRef.
  static TransferFunction rampTf(double alpha, double dtRef) {
    return TransferFunction({{0.0, {1.0, 0.2, 0.1}}, {1.0, {1.0, 0.9, 0.3}}}, {{0.0, 0.0}, {1.0, alpha}}, dtRef);
  }
  /// The same alpha at every value.
  static TransferFunction constantTf(double alpha, double dtRef) {
    return TransferFunction({{0.0, {0.2, 0.6, 1.0}}, {1.0, {1.0, 0.9, 0.3}}}, {{0.0, alpha}}, dtRef);
  }

  /// A Gaussian blob over the grid's index box: smooth, in (0, 1].
  static double blob(const Index3& v, const Index3& dims) {
    double r2 = 0.0;
    for (int a = 0; a < 3; ++a) {
      const double c = 0.5 * double(dims[a] - 1), w = std::max(0.35 * double(dims[a]), 0.5);
      r2 += (double(v[a]) - c) * (double(v[a]) - c) / (w * w);
    }
    return std::exp(-r2);
  }

  /// frameBox of the world bounds (looking from front-right-above).
  Camera framingCamera() const {
    glm::dvec3 lo, hi;
    info().grid.worldBounds(lo, hi);
    return frameBox(lo, hi, 1.0);
  }
};

/// Every channel finite, alpha in [0, 1] and colour in [0, alpha * (ambient + diffuse + specular)]
/// (+ float rounding): the most the shading rule of reference_renderer.hpp gives, 1.2 by default,
/// since the white specular term adds to a colour of up to 1. Names the first offender.
inline ::testing::AssertionResult finiteAndInRange(const Image& image, const Shading& shading = {}) {
  const float most = static_cast<float>(shading.ambient + shading.diffuse + shading.specular);
  for (std::size_t p = 0; p < image.pixelCount(); ++p) {
    const float alpha = image.rgba[p * 4 + 3];
    for (int c = 0; c < 4; ++c) {
      const float v = image.rgba[p * 4 + c];
      const float high = c == 3 ? 1.0f : most * alpha;
      if (!std::isfinite(v) || v < -1e-6f || v > high + 1e-5f)
        return ::testing::AssertionFailure() << "pixel " << p << " channel " << c << " is " << v << " (alpha " << alpha << ")";
    }
  }
  return ::testing::AssertionSuccess();
}

/// A deterministic method against the reference: RMSE within one 8-bit level, or, where rays
/// graze an opaque silhouette and float against double rounding flips hit and miss, at most 2%
/// of the pixels (and at least 2) beyond four levels and RMSE within 0.05.
inline ::testing::AssertionResult agreesWithReference(const Image& actual, const Image& reference) {
  const ImageDifference d = compareImages(actual, reference);
  if (d.rmse <= kLevel) return ::testing::AssertionSuccess();
  std::int64_t flipped = 0;
  for (std::size_t p = 0; p < actual.pixelCount(); ++p) {
    double worst = 0.0;
    for (int c = 0; c < 4; ++c) worst = std::max(worst, double(std::abs(actual.rgba[p * 4 + c] - reference.rgba[p * 4 + c])));
    flipped += worst > 4.0 * kLevel;
  }
  const auto allowed = std::max<std::int64_t>(2, static_cast<std::int64_t>(0.02 * double(actual.pixelCount())));
  if (flipped <= allowed && d.rmse <= 0.05) return ::testing::AssertionSuccess();
  return ::testing::AssertionFailure() << "RMSE " << d.rmse << ", " << flipped << " pixels beyond four levels (at most "
                                       << allowed << " allowed)";
}

inline double meanSquared(const Image& a, const Image& b) {
  const double rmse = compareImages(a, b).rmse;
  return rmse * rmse;
}

/// The GL renderer, one context for the whole test program (creating an EGL context per test
/// costs more than the tiny renders themselves); absent where no EGL/GL 4.5 is available.
class Gpu {
public:
  static Gpu* get() {
    static std::unique_ptr<Gpu> instance = gpuAvailable() ? std::unique_ptr<Gpu>(new Gpu) : nullptr;
    return instance.get();
  }
  GpuRenderer& renderer() { return renderer_; }
  GpuMemoryAccount& account() { return account_; }
  GpuContext& context() { return context_; }

private:
  Gpu() : account_("stress", std::int64_t{1} << 30), renderer_(context_, account_) {}
  GpuContext context_;
  GpuMemoryAccount account_;
  GpuRenderer renderer_;
};

/// What O-PBR is held to in a case.
enum class OpbrCheck : std::uint8_t {
  Agrees,     // the statistical bound of the file comment, with kOpbrBias
  FiniteOnly, // finite output only: the case is outside what opaque particles approximate (said where used)
  Clamped,    // the particle caps must clip (the documented clamp, reported in the stats) and the output stay finite
};

struct StressOptions {
  int size = 24;
  int ensembles = 16;                 // N and Lr of the statistical checks
  OpbrCheck opbr = OpbrCheck::Agrees;
  Shading shading;
  std::vector<TriangleMesh> meshes;
};

/// Renders `scene` from `camera` with every renderer and applies the checks of the file comment.
/// Returns the reference image (for cases with a known answer of their own).
inline Image renderEveryWay(const StressScene& scene, const Camera& camera, const StressOptions& o = {}) {
  RenderSettings base;
  base.width = base.height = o.size;
  base.shading = o.shading;
  const Image reference = renderReference(*scene.cache, 0, scene.layers, o.meshes, camera, base);
  EXPECT_TRUE(finiteAndInRange(reference)) << "reference";
  Gpu* gpu = Gpu::get();
  if (!gpu) { // the GL half needs EGL/GL 4.5; the reference half ran, and the log says the rest did not
    if (::apbr::test::missingResourcesFail())
      ADD_FAILURE() << "no EGL/GL 4.5 here: " << gpuUnavailableReason() << ::apbr::test::missingResourceNote();
    else
      std::printf("only the reference half ran: no EGL/GL 4.5 here (%s)%s\n", gpuUnavailableReason().c_str(),
                  ::apbr::test::missingResourceNote().c_str());
    return reference;
  }
  GpuRenderStats stats;
  auto render = [&](GpuMethod method, IpbrEstimator estimator, int ensembles, std::uint32_t seed) {
    GpuRenderSettings s;
    s.base = base;
    s.method = method;
    s.estimator = estimator;
    s.ensembles = ensembles;
    s.seed = seed;
    return gpu->renderer().render(*scene.cache, 0, scene.layers, o.meshes, camera, s, &stats);
  };
  const Image expected = render(GpuMethod::Ipbr, IpbrEstimator::Expected, 1, 1);
  EXPECT_TRUE(finiteAndInRange(expected)) << "expected I-PBR";
  EXPECT_TRUE(agreesWithReference(expected, reference)) << "expected I-PBR against the reference";

  const Image a = render(GpuMethod::Ipbr, IpbrEstimator::Stochastic, o.ensembles, 1);
  const Image b = render(GpuMethod::Ipbr, IpbrEstimator::Stochastic, o.ensembles, 2);
  EXPECT_TRUE(finiteAndInRange(a)) << "stochastic I-PBR";
  // Where the estimator has no noise left (alpha 1: every birth at the first sample) it is held
  // to the deterministic rule instead.
  EXPECT_TRUE(meanSquared(a, reference) <= 2.0 * meanSquared(a, b) + kLevel * kLevel || agreesWithReference(a, reference))
      << "stochastic I-PBR against the reference: RMSE " << compareImages(a, reference).rmse << ", seed-to-seed RMSE "
      << compareImages(a, b).rmse;

  const Image oa = render(GpuMethod::Opbr, IpbrEstimator::Stochastic, o.ensembles, 1);
  EXPECT_TRUE(finiteAndInRange(oa)) << "O-PBR";
  const bool clamped = stats.cappedCells > 0 || stats.particleCapReached;
  if (o.opbr == OpbrCheck::Clamped) {
    EXPECT_TRUE(clamped) << "O-PBR was expected to reach a particle cap";
  } else if (o.opbr == OpbrCheck::Agrees) {
    EXPECT_FALSE(clamped) << "O-PBR reached a particle cap (" << stats.cappedCells << " cells)";
    const Image ob = render(GpuMethod::Opbr, IpbrEstimator::Stochastic, o.ensembles, 2);
    EXPECT_TRUE(finiteAndInRange(ob)) << "O-PBR, second seed";
    EXPECT_LE(meanSquared(oa, reference), 2.0 * meanSquared(oa, ob) + kOpbrBias * kOpbrBias + kLevel * kLevel)
        << "O-PBR against the reference: RMSE " << compareImages(oa, reference).rmse << ", seed-to-seed RMSE "
        << compareImages(oa, ob).rmse;
  }
  return reference;
}

} // namespace apbr::renderer::stress
