// Stress: opacities at and next to 0 and 1, missing (NaN) and infinite voxels, constant fields
// (zero gradients). Every renderer, every check of stress_scene.hpp.
#include "stress_scene.hpp"

namespace apbr::renderer::stress {
namespace {

const Index3 kDims{8, 8, 8};

class OpacityStress : public ::testing::TestWithParam<std::tuple<Backend, double>> {};

TEST_P(OpacityStress, EveryRendererIsFiniteAndAgreesWithTheReference) {
  const auto [backend, alpha] = GetParam();
  StressScene scene(kDims, glm::dvec3(1.0), [](const Index3& v) { return StressScene::blob(v, kDims); });
  scene.layers[0].tf = StressScene::constantTf(alpha, 1.0);
  StressOptions o;
  // Near alpha 1 the medium is a hard surface: O-PBR's particles reach maxPerCell there (the
  // documented clamp; ensembles_and_caps_test.cpp checks the clipping itself).
  if (alpha > 0.9) o.opbr = OpbrCheck::Clamped;
  // O-PBR bias bounds: the plateau (sqrt(mse(A, ref) - mse(A, B) / 2) at Lr 1024, llvmpipe,
  // 2026-12-21, printed by APBR_OPBR_PLATEAU_LR=1024) rounded up to the next 0.001, plus 0.001
  // for the plateau's own estimate; so in every case of this file. Alpha 0 draws nothing (bias
  // 0); alpha 1e-9 a plateau of 2.5e-9; alpha 0.5 one of 0.0136.
  o.opbrBias = alpha == 0.0 ? 0.0 : alpha < 1e-6 ? 0.001 : 0.015;
  // 1 - 1e-9 is 1 in float: the GL TF holds alpha 1, so a ray's short entry segment gets a
  // corrected alpha of 1 where the reference's 1 - (1e-9)^(dt / dtRef) is less (RMSE 0.0242,
  // llvmpipe, 2026-12-21). Deterministic float representation, bounded at 0.03.
  if (alpha == 1.0 - 1e-9) o.expectedRmse = 0.03;
  const Image reference = renderEveryWay(backend, scene, scene.framingCamera(), o);
  if (alpha == 0.0) {
    // Nothing is emitted: the reference is exactly the (zero) background.
    for (float v : reference.rgba) ASSERT_EQ(v, 0.0f);
  }
  if (alpha >= 1.0 - 1e-9) {
    // Opaque: every pixel whose ray meets the box is (almost) fully covered.
    int covered = 0;
    for (std::size_t p = 0; p < reference.pixelCount(); ++p) covered += reference.rgba[p * 4 + 3] > 0.999f;
    EXPECT_GT(covered, 0);
  }
}

/// Unique test names: 1 - 1e-9 prints as 1.
std::string alphaName(const ::testing::TestParamInfo<std::tuple<Backend, double>>& p) {
  static const char* const names[] = {"Zero", "OneBillionth", "Half", "OneLessOneBillionth", "One"};
  return backendLabel(std::get<0>(p.param)) + names[p.index % 5];
}

INSTANTIATE_TEST_SUITE_P(Alphas, OpacityStress,
                         ::testing::Combine(kStressBackends, ::testing::Values(0.0, 1e-9, 0.5, 1.0 - 1e-9, 1.0)),
                         alphaName);

/// The alpha-0.5 blob of OpacityStress rendered with the TF's opacity scaled by `factor` for the
/// renderers under test (the reference keeps the true TF): the checks' verdicts.
StressVerdict verdictWithOpacityError(Backend backend, double factor) {
  StressScene scene(kDims, glm::dvec3(1.0), [](const Index3& v) { return StressScene::blob(v, kDims); });
  scene.layers[0].tf = StressScene::constantTf(0.5, 1.0);
  StressOptions o;
  o.opbrBias = 0.015; // as in OpacityStress
  o.biasedOpacity = factor;
  StressVerdict verdict;
  renderEveryWay(backend, scene, scene.framingCamera(), o, &verdict);
  return verdict;
}

class BoundPower : public BackendStress {};

TEST_P(BoundPower, AOnePercentOpacityErrorFailsTheExpectedEstimatorsBound) {
  APBR_REQUIRE_RESOURCE(stressRenderer(GetParam()) != nullptr, "no EGL/GL 4.5 here: " << gpuUnavailableReason());
  // Measured: RMSE about 1.3e-3 against the bound of 1e-5. The stochastic checks at N = 16 cannot
  // see 1% (about 0.003 per pixel under a noise of 0.08 per pixel; APBR_TEST_OPACITY_SCALE=0.99
  // fails the expected estimator's bound in 18 of the 19 cases with opacity, the stochastic
  // checks in 2).
  EXPECT_FALSE(verdictWithOpacityError(GetParam(), 0.99).expected);
}

TEST_P(BoundPower, AFortyPercentOpacityErrorFailsTheStochasticBounds) {
  APBR_REQUIRE_RESOURCE(stressRenderer(GetParam()) != nullptr, "no EGL/GL 4.5 here: " << gpuUnavailableReason());
  // At N = Lr = 16 the noise is about 0.08 per pixel: what the mean-alpha score sees is an error
  // of one sign over the image, measured at 25% as 11 (I-PBR) and 6.4 (O-PBR, beyond its bias
  // allowance) standard errors against the bound of 5; 40% leaves the O-PBR check room.
  const StressVerdict v = verdictWithOpacityError(GetParam(), 0.6);
  EXPECT_FALSE(v.stochastic);
  EXPECT_FALSE(v.opbr);
}

class BackgroundStress : public BackendStress {};

TEST_P(BackgroundStress, AlphaZeroGivesExactlyTheBackground) {
  Renderer* renderer = stressRenderer(GetParam());
  APBR_REQUIRE_RESOURCE(renderer != nullptr, "no EGL/GL 4.5 here: " << gpuUnavailableReason());
  StressScene scene(kDims, glm::dvec3(1.0), [](const Index3& v) { return StressScene::blob(v, kDims); });
  scene.layers[0].tf = StressScene::constantTf(0.0, 1.0);
  for (const auto method : {GpuMethod::Opbr, GpuMethod::Ipbr}) {
    GpuRenderSettings s;
    s.base.width = s.base.height = 16;
    s.base.background = glm::dvec4(0.25, 0.5, 0.75, 1.0);
    s.method = method;
    s.ensembles = 4;
    const Image image = renderOn(*renderer, *scene.cache, scene.layers, {}, scene.framingCamera(), s);
    for (std::size_t p = 0; p < image.pixelCount(); ++p)
      for (int c = 0; c < 4; ++c) ASSERT_EQ(image.rgba[p * 4 + c], float(s.base.background[c])) << "pixel " << p;
  }
}

TEST(OpacityStress, ATransferFunctionOutsideZeroToOneIsRefusedByName) {
  for (const double bad : {-1e-9, 1.0 + 1e-9, kNaN, kInf}) {
    try {
      TransferFunction({{0.0, glm::dvec3(1.0)}}, {{0.0, bad}}, 1.0);
      ADD_FAILURE() << "alpha " << bad << " accepted";
    } catch (const RequestError& e) {
      EXPECT_NE(std::string(e.what()).find("opacity"), std::string::npos) << e.what();
    }
  }
}

class VoxelStress : public BackendStress {};

TEST_P(VoxelStress, MissingVoxelsRenderAsEmptyEverywhere) {
  // Every third voxel NaN: the renderers treat missing voxels as no data (alpha 0), never NaN.
  StressScene scene(kDims, glm::dvec3(1.0), [](const Index3& v) {
    return (v[0] + v[1] + v[2]) % 3 == 0 ? kNaN : StressScene::blob(v, kDims);
  });
  StressOptions o;
  o.opbrBias = 0.004; // plateau 0.0022
  renderEveryWay(GetParam(), scene, scene.framingCamera(), o);
}

TEST_P(VoxelStress, AllMissingVoxelsGiveTheBackground) {
  StressScene scene(kDims, glm::dvec3(1.0), [](const Index3&) { return kNaN; });
  StressOptions o;
  o.opbrBias = 0.0; // nothing to draw: O-PBR is exactly the background
  const Image reference = renderEveryWay(GetParam(), scene, scene.framingCamera(), o);
  for (float v : reference.rgba) ASSERT_EQ(v, 0.0f);
}

TEST_P(VoxelStress, InfiniteVoxelsTakeTheTransferFunctionsEndValues) {
  // +Inf and -Inf voxels: the TF is constant beyond its end points, so they are the ends' alpha
  // and colour; their gradients are not finite, which the shading rule treats as no direction.
  StressScene scene(kDims, glm::dvec3(1.0), [](const Index3& v) {
    if ((v[0] * 7 + v[1] * 3 + v[2]) % 5 == 0) return kInf;
    if ((v[0] + v[1] * 5 + v[2] * 3) % 7 == 0) return -kInf;
    return StressScene::blob(v, kDims);
  });
  StressOptions o;
  o.opbrBias = 0.012; // plateau 0.0109
  renderEveryWay(GetParam(), scene, scene.framingCamera(), o);
}

TEST_P(VoxelStress, ConstantFieldsHaveZeroGradientsAndAgree) {
  for (const double value : {0.0, 0.5, 1.0}) {
    SCOPED_TRACE(value);
    StressScene scene(kDims, glm::dvec3(1.0), [value](const Index3&) { return value; });
    scene.layers[0].tf = StressScene::constantTf(0.3, 1.0);
    StressOptions o;
    o.opbrBias = value == 1.0 ? 0.011 : 0.010; // plateaus 0.0088, 0.0087, 0.0096
    renderEveryWay(GetParam(), scene, scene.framingCamera(), o);
  }
}

TEST_P(VoxelStress, AConstantFieldOfAConstantTfMatchesTheClosedForm) {
  // Orthographic rays straight down z through a constant medium of thickness 8 voxels: with
  // shading off, alpha = 1 - (1 - a)^8 and colour = c * alpha (premultiplied).
  StressScene scene(kDims, glm::dvec3(1.0), [](const Index3&) { return 0.5; });
  const double a = 0.2;
  scene.layers[0].tf = TransferFunction({{0.0, {0.4, 0.6, 0.8}}}, {{0.0, a}}, 1.0);
  Camera camera;
  camera.projection = Projection::Orthographic;
  camera.eye = {0.0, 0.0, 20.0};
  camera.target = {0.0, 0.0, 0.0};
  camera.orthoHeight = 4.0; // well inside the 8-voxel face
  RenderSettings base;
  base.width = base.height = 8;
  base.shading.enabled = false;
  const Image image = renderReference(*scene.cache, 0, scene.layers, {}, camera, base);
  const double alpha = 1.0 - std::pow(1.0 - a, 8.0);
  Image closedForm(8, 8);
  for (std::size_t p = 0; p < image.pixelCount(); ++p) {
    ASSERT_NEAR(image.rgba[p * 4 + 3], alpha, 1e-5) << "pixel " << p;
    ASSERT_NEAR(image.rgba[p * 4 + 0], 0.4 * alpha, 1e-5) << "pixel " << p;
    const double colour[4] = {0.4 * alpha, 0.6 * alpha, 0.8 * alpha, alpha};
    for (int c = 0; c < 4; ++c) closedForm.rgba[p * 4 + c] = static_cast<float>(colour[c]);
  }
  // The back end's expected estimator: the same integral in float, within its bound against the
  // reference (estimator_bounds.hpp), here against the closed form the reference matches.
  Renderer* renderer = stressRenderer(GetParam());
  APBR_REQUIRE_RESOURCE(renderer != nullptr, "no EGL/GL 4.5 here: " << gpuUnavailableReason());
  FrameSettings s;
  s.base = base;
  s.estimator = IpbrEstimator::Expected;
  s.ensembles = 1;
  const Image expected = renderOn(*renderer, *scene.cache, scene.layers, {}, camera, s);
  EXPECT_LE(compareImages(expected, closedForm).rmse, std::pow(10.0, -::apbr::test::kExpectedEstimatorDb / 20.0));
}

APBR_STRESS_BACKENDS(BoundPower);
APBR_STRESS_BACKENDS(BackgroundStress);
APBR_STRESS_BACKENDS(VoxelStress);

} // namespace
} // namespace apbr::renderer::stress
