// The CPU and GL back ends on one request: the same RNG keys and estimator (DESIGN.md 3: "both
// must agree within the estimators' variance"). Needs EGL + GL 4.5 (llvmpipe here); skipped
// without them.
#include "apbr/renderer/cpu_renderer.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "estimator_bounds.hpp"
#include "require_gpu.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <iostream>
#include <memory>
#include <utility>

namespace apbr::renderer {
namespace {

/// A Gaussian blob in [0, 1] on a 32^3 float grid, brick size 8.
struct BlobScene {
  std::unique_ptr<MemoryDataset> data;
  std::unique_ptr<BrickCache> cache;
  FrameRequest request;

  BlobScene() {
    DatasetInfo info;
    info.name = "cpu-gl";
    info.grid.dims = {32, 32, 32};
    info.grid.spacing = glm::dvec3(1.0);
    for (int a = 0; a < 3; ++a) info.grid.origin[a] = -15.5;
    info.brickSize = 8;
    info.fields.push_back({"f0", ScalarType::Float32, 0.0, 1.0, std::nullopt, ""});
    data = std::make_unique<MemoryDataset>(info);
    for (std::int64_t z = 0; z < 32; ++z)
      for (std::int64_t y = 0; y < 32; ++y)
        for (std::int64_t x = 0; x < 32; ++x) {
          const double dx = double(x) - 15.0, dy = double(y) - 16.0, dz = double(z) - 15.5;
          data->set(0, 0, {x, y, z}, std::exp(-(dx * dx + dy * dy + dz * dz) / (2.0 * 6.0 * 6.0)));
        }
    data->updateValueRanges();
    cache = std::make_unique<BrickCache>(*data, std::int64_t{1} << 30);
    request.scene.bricks = cache.get();
    request.scene.layers = {{0, TransferFunction({{0.0, {1.0, 0.2, 0.1}}, {1.0, {1.0, 0.9, 0.2}}},
                                                 {{0.0, 0.0}, {0.2, 0.0}, {1.0, 0.4}}, 1.0)}};
    glm::dvec3 lo, hi;
    info.grid.worldBounds(lo, hi);
    request.camera = frameBox(lo, hi, 1.0);
    request.camera.fovYDegrees = 16.0;
    request.settings.base.width = 32;
    request.settings.base.height = 32;
    request.settings.base.threads = 2;
    request.settings.method = Method::Ipbr;
  }
};

/// The same request on the CPU back end and on the GL one, through the common interface.
std::pair<Image, Image> renderOnBoth(const FrameRequest& request) {
  GpuMemoryAccount account("cpu-gl", std::int64_t{256} << 20);
  CpuRenderer cpu(account, 2);
  Image onCpu = cpu.render(request);
  GpuContext context;
  GpuRenderer gl(context, account);
  return {std::move(onCpu), gl.render(request)};
}

TEST(CpuAndGl, TheStochasticEstimatorDrawsTheSameBirthsWithTheSameKeys) {
  REQUIRE_GPU();
  BlobScene scene;
  scene.request.settings.estimator = IpbrEstimator::Stochastic;
  scene.request.settings.ensembles = 4;
  scene.request.settings.seed = 5;
  const auto [a, b] = renderOnBoth(scene.request);
  // The same keys give the same birth at every sample but where u falls within float rounding
  // of alpha (about 1e-6 of the draws): nearly every pixel is the same up to colour rounding.
  // With other keys, every pixel whose opacity is strictly between 0 and 1 would differ by a
  // whole particle in some ensemble with probability 1 - A^4 - (1 - A)^4.
  int differing = 0, uncertain = 0;
  for (std::size_t p = 0; p < a.pixelCount(); ++p) {
    bool differs = false;
    for (int c = 0; c < 4; ++c) differs = differs || std::abs(a.rgba[4 * p + c] - b.rgba[4 * p + c]) > 1e-3f;
    differing += differs ? 1 : 0;
    const float alpha = a.rgba[4 * p + 3];
    uncertain += alpha > 0.0f && alpha < 1.0f ? 1 : 0;
  }
  std::cout << "  " << differing << " of " << a.pixelCount() << " pixels differ; " << uncertain
            << " have opacity strictly between 0 and 1\n";
  ASSERT_GT(uncertain, 100);
  EXPECT_LE(differing, 10);
}

TEST(CpuAndGl, TheExpectedEstimatorsAgreeTo100Db) {
  REQUIRE_GPU();
  BlobScene scene;
  scene.request.settings.estimator = IpbrEstimator::Expected;
  scene.request.settings.ensembles = 1;
  const auto [a, b] = renderOnBoth(scene.request);
  // Both are the reference's integral in float, each within the expected estimator's bound of it
  // (estimator_bounds.hpp); measured 130.4 dB apart (llvmpipe, 2026-12-21).
  const ImageDifference d = compareImages(a, b);
  std::cout << "  CPU against GL: PSNR " << d.psnr << " dB\n";
  EXPECT_GT(d.psnr, test::kExpectedEstimatorDb);
}

} // namespace
} // namespace apbr::renderer
