// The float ensemble accumulator keeps its precision over thousands of ensembles (the 8-bit
// running average of older PBVR code stops changing after a few hundred passes).
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "require_gpu.hpp"

#include <gtest/gtest.h>

#include <cmath>

using namespace apbr::renderer;

namespace {

Image renderConstantScene(const glm::dvec4& background, int ensembles) {
  GpuContext context;
  GpuMemoryAccount account("test", 64 << 20);
  GpuRenderer renderer(context, account);
  DatasetInfo info;
  info.grid.dims = {2, 2, 2};
  info.brickSize = 8;
  info.fields = {{"f", ScalarType::UInt8, 0, 255, std::nullopt, ""}};
  MemoryDataset data(info);
  BrickCache cache(data, 1 << 20);
  // Alpha 0 everywhere: every ensemble of either estimator shows exactly the background.
  const std::vector<FieldLayer> layers{{0, TransferFunction({{0, glm::dvec3(1)}}, {{0, 0.0}}, 1.0)}};
  Camera camera;
  camera.eye = {0.5, 0.5, 5.0};
  camera.target = {0.5, 0.5, 0.5};
  GpuRenderSettings s;
  s.base.width = s.base.height = 4;
  s.base.background = background;
  s.ensembles = ensembles;
  s.method = GpuMethod::Ipbr;
  s.estimator = IpbrEstimator::Stochastic;
  return renderer.render(cache, 0, layers, {}, camera, s);
}

} // namespace

TEST(EnsembleAccumulation, FourThousandNinetySixEnsemblesOfAConstantGiveTheConstant) {
  REQUIRE_GPU();
  // Values with few significant bits sum exactly in float: the mean is exact.
  const glm::dvec4 exact(0.25, 0.5, 0.75, 1.0);
  const Image a = renderConstantScene(exact, 4096);
  for (std::size_t p = 0; p < a.pixelCount(); ++p)
    for (int c = 0; c < 4; ++c) ASSERT_EQ(a.rgba[p * 4 + c], float(exact[c])) << "pixel " << p << " channel " << c;
  // Any value: n float additions of c err by at most n * 2^-24 * (n c) in total, so the mean is
  // within 2^-24 * n * c = 2^-12 c of c for n = 4096 (an 8-bit average would be 1/255 off or stuck).
  const glm::dvec4 any(0.3, 0.6, 0.9, 1.0);
  const Image b = renderConstantScene(any, 4096);
  for (std::size_t p = 0; p < b.pixelCount(); ++p)
    for (int c = 0; c < 4; ++c)
      ASSERT_NEAR(b.rgba[p * 4 + c], any[c], std::ldexp(any[c], -12)) << "pixel " << p << " channel " << c;
}
