#pragma once
// The numerical-stability stress suite's one scene type and its checks. Every case renders the
// same small scene with the CPU reference, and O-PBR, stochastic I-PBR and expected I-PBR on each
// back end (the CPU one, and GL: llvmpipe where there is no GPU; the cases are parameterised over
// both, StressBackends), and checks: no NaN or Inf pixel, every channel in [0, 1]
// (premultiplied), and agreement with the reference where the method defines it:
//  - expected I-PBR: the reference's integral in float, within the case's float-rounding bound
//    (StressOptions::expectedRmse, measured per case);
//  - stochastic I-PBR (unbiased) and O-PBR (biased by its opaque particles): with A and B two
//    renders of N ensembles under different seeds, E|A - B|^2 = 2 v / N and
//    E|A - mean|^2 = v / N (v the per-pixel variance of one ensemble). So
//    rmse(A, ref) <= sqrt(4 * mse(A, B) / 2 + one 8-bit level^2) + deviation holds with k = 2 on
//    the noise's RMSE (mse 4 times its expectation, which over the hundreds of channel values of
//    a case is far out in the tail), where the deviation of the estimator's mean from the
//    reference is, for I-PBR, the expected estimator's bound (the same samples in float) and,
//    for O-PBR, the case's measured footprint-bias plateau (StressOptions::opbrBias).
//    Both also hold their mean alpha over the image to the reference's within 5 standard errors
//    beyond that deviation (signedAlphaScore): a bias of one sign adds up over the pixels.
//    APBR_TEST_SEEDS=20 reruns them on 20 seed pairs and prints the worst margin;
//    APBR_OPBR_PLATEAU_LR=1024 prints each case's plateau (how opbrBias was measured);
//    APBR_TEST_OPACITY_SCALE=0.99 renders with a 1% opacity error, which the bounds must catch.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/cpu_renderer.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "estimator_bounds.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <functional>
#include <limits>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace apbr::renderer::stress {

inline constexpr double kNaN = std::numeric_limits<double>::quiet_NaN();
inline constexpr double kInf = std::numeric_limits<double>::infinity();
/// One 8-bit display level: the slack of the paired bounds below the estimators' noise.
inline constexpr double kLevel = 1.0 / 255.0;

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

inline double meanSquared(const Image& a, const Image& b) {
  const double rmse = compareImages(a, b).rmse;
  return rmse * rmse;
}

/// The mean over pixels of alpha(A) - alpha(reference) in units of its standard error, the error
/// estimated from a second render B under another seed (each pixel's ensembles are keyed on the
/// pixel, so pixels are independent and (A - B)^2 / 2 estimates a pixel's variance), after
/// taking `deviation` (the most the estimator's mean may be off per pixel) off the mean's size.
/// A bias in one direction adds up over the pixels where it hides in the RMSE's noise.
inline double signedAlphaScore(const Image& a, const Image& b, const Image& reference, double deviation) {
  double sum = 0.0, variance = 0.0;
  const auto n = static_cast<double>(a.pixelCount());
  for (std::size_t p = 0; p < a.pixelCount(); ++p) {
    sum += a.rgba[p * 4 + 3] - reference.rgba[p * 4 + 3];
    const double d = a.rgba[p * 4 + 3] - b.rgba[p * 4 + 3];
    variance += 0.5 * d * d;
  }
  const double excess = std::max(0.0, std::abs(sum / n) - deviation);
  if (excess == 0.0) return 0.0;
  return variance > 0.0 ? excess / (std::sqrt(variance) / n) : std::numeric_limits<double>::infinity();
}
/// The score signedAlphaScore may reach: 5 standard errors, a two-sided chance of 6e-7 per check
/// (the pixels' hundreds of independent errors make the mean normal).
inline constexpr double kSignedScoreBound = 5.0;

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

/// The back ends a case runs on, as a test parameter: every case that renders through a back end
/// is a TEST_P of a suite derived from BackendStress and instantiated with APBR_STRESS_BACKENDS.
class BackendStress : public ::testing::TestWithParam<Backend> {};
inline std::string backendLabel(Backend backend) { return backend == Backend::Cpu ? "Cpu" : "Gl"; }
inline const auto kStressBackends = ::testing::Values(Backend::Cpu, Backend::Gl);
#define APBR_STRESS_BACKENDS(suite)                                  \
  INSTANTIATE_TEST_SUITE_P(Backends, suite, ::apbr::renderer::stress::kStressBackends, \
                           [](const auto& p) { return ::apbr::renderer::stress::backendLabel(p.param); })

/// The CPU back end, one for the whole test program, with its own account.
class Cpu {
public:
  static Cpu& get() {
    static Cpu instance;
    return instance;
  }
  CpuRenderer& renderer() { return renderer_; }

private:
  Cpu() : account_("stress-cpu", std::int64_t{1} << 30), renderer_(account_) {}
  GpuMemoryAccount account_;
  CpuRenderer renderer_;
};

/// The back end's renderer; none for GL where no EGL/GL 4.5 is available.
inline Renderer* stressRenderer(Backend backend) {
  if (backend == Backend::Cpu) return &Cpu::get().renderer();
  Gpu* gpu = Gpu::get();
  return gpu ? &gpu->renderer() : nullptr;
}

/// One render through the common interface. The CPU back end keys its resident copies on the
/// brick source and step alone, and each case makes a new source (possibly at a freed one's
/// address), so they are dropped first.
inline Image renderOn(Renderer& renderer, BrickCache& bricks, const std::vector<FieldLayer>& layers,
                      const std::vector<TriangleMesh>& meshes, const Camera& camera, const FrameSettings& settings,
                      FrameStats* stats = nullptr) {
  if (auto* cpu = dynamic_cast<CpuRenderer*>(&renderer)) cpu->releaseResident();
  FrameRequest request;
  request.scene.bricks = &bricks;
  request.scene.step = 0;
  request.scene.layers = layers;
  request.scene.meshes = meshes;
  request.camera = camera;
  request.settings = settings;
  return renderer.render(request, stats);
}

/// What O-PBR is held to in a case.
enum class OpbrCheck : std::uint8_t {
  Agrees,     // the statistical bound of the file comment, with the case's opbrBias
  FiniteOnly, // finite output only: the case is outside what opaque particles approximate (said where used)
  Clamped,    // the particle caps must clip (the documented clamp, reported in the stats) and the output stay finite
};

struct StressOptions {
  int size = 24;
  int ensembles = 16;                 // N and Lr of the statistical checks
  OpbrCheck opbr = OpbrCheck::Agrees;
  /// O-PBR's footprint bias on this case (RMSE against the reference as Lr grows): opaque
  /// particles of radius r stand for a continuous medium, which leaves a plateau that more sets
  /// do not remove. Each case states its measured plateau (APBR_OPBR_PLATEAU_LR=1024) and the
  /// bound it uses; NaN (unset) with OpbrCheck::Agrees fails, naming the measurement.
  double opbrBias = kNaN;
  /// The expected estimator's RMSE bound against the reference: float against double rounding
  /// only. 1e-5 (100 dB) unless the case says why its rounding is larger.
  double expectedRmse = 1e-5;
  Shading shading;
  std::vector<TriangleMesh> meshes;
  /// Scales every TF's opacity (1: the scene as it is): the deliberately biased renderer with
  /// which the bounds' power is checked (opacity_and_values_test.cpp).
  double biasedOpacity = ::apbr::test::opacityScale();
};

/// Whether each check of renderEveryWay passed (for the power test, which expects failures).
struct StressVerdict {
  bool expected = true, stochastic = true, opbr = true;
};

/// The layers with every TF's opacity scaled by `factor` (colours unchanged).
inline std::vector<FieldLayer> scaledOpacity(const std::vector<FieldLayer>& layers, double factor) {
  std::vector<FieldLayer> out = layers;
  for (FieldLayer& l : out) {
    std::vector<OpacityPoint> alpha = l.tf.opacityPoints();
    for (auto& point : alpha) point.alpha *= factor;
    l.tf = TransferFunction(l.tf.colourPoints(), alpha, l.tf.dtRef());
  }
  return out;
}

/// Renders `scene` from `camera` with every renderer and applies the checks of the file comment.
/// Returns the reference image (for cases with a known answer of their own). With `verdict` the
/// checks only report there (the power test); otherwise they are test failures.
inline Image renderEveryWay(Backend backend, const StressScene& scene, const Camera& camera, const StressOptions& o = {},
                            StressVerdict* verdict = nullptr) {
  RenderSettings base;
  base.width = base.height = o.size;
  base.shading = o.shading;
  const Image reference = renderReference(*scene.cache, 0, scene.layers, o.meshes, camera, base);
  EXPECT_TRUE(finiteAndInRange(reference)) << "reference";
  Renderer* renderer = stressRenderer(backend);
  if (!renderer) { // the GL half needs EGL/GL 4.5; the reference half ran, and the log says the rest did not
    if (::apbr::test::missingResourcesFail())
      ADD_FAILURE() << "no EGL/GL 4.5 here: " << gpuUnavailableReason() << ::apbr::test::missingResourceNote();
    else
      std::printf("only the reference half ran: no EGL/GL 4.5 here (%s)%s\n", gpuUnavailableReason().c_str(),
                  ::apbr::test::missingResourceNote().c_str());
    return reference;
  }
  static int call = 0; // names the case in the printed figures: test name and call number
  const std::string label = std::string(::testing::UnitTest::GetInstance()->current_test_info()->name()) + " #" +
                            std::to_string(++call) + " (" + std::string(backendName(backend)) + ")";
  const std::vector<FieldLayer> layers = o.biasedOpacity == 1.0 ? scene.layers : scaledOpacity(scene.layers, o.biasedOpacity);
  GpuRenderStats stats;
  auto render = [&](GpuMethod method, IpbrEstimator estimator, int ensembles, std::uint32_t seed) {
    GpuRenderSettings s;
    s.base = base;
    s.method = method;
    s.estimator = estimator;
    s.ensembles = ensembles;
    s.seed = seed;
    return renderOn(*renderer, *scene.cache, layers, o.meshes, camera, s, &stats);
  };
  auto check = [&](bool& slot, bool passed) {
    slot = slot && passed;
    return verdict ? true : passed;
  };
  StressVerdict local;
  StressVerdict& v = verdict ? *verdict : local;

  const Image expected = render(GpuMethod::Ipbr, IpbrEstimator::Expected, 1, 1);
  EXPECT_TRUE(finiteAndInRange(expected)) << "expected I-PBR";
  const double expectedRmse = compareImages(expected, reference).rmse;
  EXPECT_TRUE(check(v.expected, expectedRmse <= o.expectedRmse))
      << label << ": expected I-PBR against the reference: RMSE " << expectedRmse << " above " << o.expectedRmse;
  std::printf("[ stress ] %s: expected I-PBR RMSE %.3g (bound %.3g)\n", label.c_str(), expectedRmse, o.expectedRmse);

  ::apbr::test::WorstMargin ipbrMargin(label + " stochastic I-PBR"), opbrMargin(label + " O-PBR"),
      ipbrScore(label + " stochastic I-PBR mean alpha"), opbrScore(label + " O-PBR mean alpha");
  const bool opbrAgrees = o.opbr == OpbrCheck::Agrees;
  if (opbrAgrees && std::isnan(o.opbrBias))
    ADD_FAILURE() << label << ": no O-PBR bias stated; measure the plateau with APBR_OPBR_PLATEAU_LR=1024";
  for (int k = 0; k < ::apbr::test::seedCount(); ++k) {
    const auto seedA = static_cast<std::uint32_t>(1 + 2 * k), seedB = seedA + 1;
    const Image a = render(GpuMethod::Ipbr, IpbrEstimator::Stochastic, o.ensembles, seedA);
    const Image b = render(GpuMethod::Ipbr, IpbrEstimator::Stochastic, o.ensembles, seedB);
    EXPECT_TRUE(finiteAndInRange(a)) << "stochastic I-PBR";
    // The mean of the stochastic estimator is the expected one's image (the same samples), so
    // its deviation from the reference is within the expected estimator's bound (the bound, not
    // the measured deviation, which would let a biased renderer widen its own allowance).
    const double bound = std::sqrt(2.0 * meanSquared(a, b) + kLevel * kLevel) + o.expectedRmse;
    const double measured = compareImages(a, reference).rmse;
    ipbrMargin.add(measured, bound);
    EXPECT_TRUE(check(v.stochastic, measured <= bound))
        << label << " seed " << seedA << ": stochastic I-PBR against the reference: RMSE " << measured << " above "
        << bound << " (seed-to-seed RMSE " << compareImages(a, b).rmse << ")";
    const double score = signedAlphaScore(a, b, reference, o.expectedRmse);
    ipbrScore.add(score, kSignedScoreBound);
    EXPECT_TRUE(check(v.stochastic, score <= kSignedScoreBound))
        << label << " seed " << seedA << ": stochastic I-PBR's mean alpha is off the reference's by " << score
        << " standard errors";
  }

  const Image oa = render(GpuMethod::Opbr, IpbrEstimator::Stochastic, o.ensembles, 1);
  EXPECT_TRUE(finiteAndInRange(oa)) << "O-PBR";
  const bool clamped = stats.cappedCells > 0 || stats.particleCapReached;
  if (o.opbr == OpbrCheck::Clamped) {
    EXPECT_TRUE(clamped) << "O-PBR was expected to reach a particle cap";
  } else if (opbrAgrees) {
    EXPECT_FALSE(clamped) << "O-PBR reached a particle cap (" << stats.cappedCells << " cells)";
    const double bias = std::isnan(o.opbrBias) ? 0.0 : o.opbrBias;
    for (int k = 0; k < ::apbr::test::seedCount(); ++k) {
      const auto seedA = static_cast<std::uint32_t>(1 + 2 * k), seedB = seedA + 1;
      const Image first = k == 0 ? oa : render(GpuMethod::Opbr, IpbrEstimator::Stochastic, o.ensembles, seedA);
      const Image second = render(GpuMethod::Opbr, IpbrEstimator::Stochastic, o.ensembles, seedB);
      EXPECT_TRUE(finiteAndInRange(second)) << "O-PBR, second seed";
      const double bound = std::sqrt(2.0 * meanSquared(first, second) + kLevel * kLevel) + bias;
      const double measured = compareImages(first, reference).rmse;
      opbrMargin.add(measured, bound);
      EXPECT_TRUE(check(v.opbr, measured <= bound))
          << label << " seed " << seedA << ": O-PBR against the reference: RMSE " << measured << " above " << bound
          << " (seed-to-seed RMSE " << compareImages(first, second).rmse << ", bias " << bias << ")";
      const double score = signedAlphaScore(first, second, reference, bias);
      opbrScore.add(score, kSignedScoreBound);
      EXPECT_TRUE(check(v.opbr, score <= kSignedScoreBound))
          << label << " seed " << seedA << ": O-PBR's mean alpha is off the reference's by " << score
          << " standard errors beyond its bias";
    }
    if (const char* lr = std::getenv("APBR_OPBR_PLATEAU_LR")) {
      // bias^2 = E|A - ref|^2 - E|A - B|^2 / 2 at a large Lr, where the noise is small.
      const int n = std::atoi(lr);
      const Image pa = render(GpuMethod::Opbr, IpbrEstimator::Stochastic, n, 101), pb = render(GpuMethod::Opbr, IpbrEstimator::Stochastic, n, 102);
      const double b2 = meanSquared(pa, reference) - 0.5 * meanSquared(pa, pb);
      std::printf("[ plateau ] %s: O-PBR at Lr %d: RMSE %.4g, seed-to-seed %.4g, bias %.4g\n", label.c_str(), n,
                  compareImages(pa, reference).rmse, compareImages(pa, pb).rmse, std::sqrt(std::max(b2, 0.0)));
    }
  }
  return reference;
}

} // namespace apbr::renderer::stress
