// Stress: degenerate grids (one voxel, one voxel thick, very thin slabs) and extreme spacings.
// A scene scaled by s with its camera scaled by s (and the TF's dtRef with it) is the same image:
// that known answer checks spacing 1e-6 and 1e6 against spacing 1.
#include "stress_scene.hpp"

namespace apbr::renderer::stress {
namespace {

double blobOf(const Index3& v, const Index3& dims) { return StressScene::blob(v, dims); }

class GridStress : public BackendStress {};

TEST_P(GridStress, OneVoxelGrid) {
  const Index3 dims{1, 1, 1};
  StressScene scene(dims, glm::dvec3(1.0), [](const Index3&) { return 0.8; });
  // Framed at 24 pixels the voxel spans the image, and its one cell would need about 140
  // particles of the default radius: maxPerCell (64) clips it, the documented clamp.
  StressOptions o;
  o.opbr = OpbrCheck::Clamped;
  renderEveryWay(GetParam(), scene, scene.framingCamera(), o);
}

TEST_P(GridStress, OneVoxelThickAlongX) {
  const Index3 dims{1, 16, 16};
  StressScene scene(dims, glm::dvec3(1.0), [dims](const Index3& v) { return blobOf(v, dims); });
  scene.layers[0].tf = StressScene::rampTf(0.9, 1.0);
  // O-PBR bias bounds: the plateau (sqrt(mse(A, ref) - mse(A, B) / 2) at Lr 1024, llvmpipe,
  // 2026-12-21, printed by APBR_OPBR_PLATEAU_LR=1024) rounded up to the next 0.001, plus 0.001
  // for the plateau's own estimate; so in every case of this file.
  StressOptions o;
  o.opbrBias = 0.008; // plateau 0.0068
  renderEveryWay(GetParam(), scene, scene.framingCamera(), o);
  // Seen edge-on (the eye in the slab's plane) the slab is at most a line of pixels.
  Camera edgeOn;
  edgeOn.eye = {0.0, 0.0, 40.0};
  edgeOn.target = {0.0, 0.0, 0.0};
  o.opbrBias = 0.015; // plateau 0.0139: particles of a pixel's radius thicken the line
  renderEveryWay(GetParam(), scene, edgeOn, o);
}

TEST_P(GridStress, VeryThinSlab) {
  // 32 x 32 x 2 voxels with z spacing 1e-4 of x and y: the TF's dtRef is the z spacing (the
  // grid's smallest), so the sample step is tiny and the slab still renders as a thin layer.
  const Index3 dims{32, 32, 2};
  StressScene scene(dims, glm::dvec3(1.0, 1.0, 1e-4), [dims](const Index3& v) { return blobOf(v, dims); });
  StressOptions o;
  o.size = 16;
  o.opbrBias = 0.004; // plateau 0.0022
  // The expected estimator: RMSE 4.5e-4 against the reference (llvmpipe, 2026-12-21). The sample
  // step is about 1e-4 units at a ray distance of about 40, where a float's ulp is 3.8e-6: the
  // float ray parameter puts each sample a few percent of a step away from the reference's, so
  // the slab's few samples per ray are weighted differently. Float rounding at a large ratio of
  // distance to step, not an error of the rule; bounded at 0.001 on GL. The CPU back end measured
  // 6.5e-9 (2026-12-21): the default bound holds there.
  if (GetParam() == Backend::Gl) o.expectedRmse = 0.001;
  renderEveryWay(GetParam(), scene, scene.framingCamera(), o);
}

class SpacingStress : public ::testing::TestWithParam<std::tuple<Backend, double>> {};

TEST_P(SpacingStress, AScaledSceneGivesTheSameImage) {
  const auto [backend, s] = GetParam();
  const Index3 dims{8, 8, 8};
  auto value = [dims](const Index3& v) { return blobOf(v, dims); };
  StressScene unit(dims, glm::dvec3(1.0), value);
  StressScene scaled(dims, glm::dvec3(s), value);
  const Camera camera = unit.framingCamera();
  Camera scaledCamera = scaled.framingCamera();
  // frameBox scales exactly with the box: the same view.
  EXPECT_NEAR(glm::length(scaledCamera.eye / s - camera.eye), 0.0, 1e-9 * glm::length(camera.eye));
  StressOptions o;
  o.opbrBias = 0.001; // plateau 0 (within the noise of its estimate) at both scales
  const Image reference = renderEveryWay(backend, scaled, scaledCamera, o);
  RenderSettings base;
  base.width = base.height = 24;
  const Image unitImage = renderReference(*unit.cache, 0, unit.layers, {}, camera, base);
  EXPECT_LE(compareImages(reference, unitImage).rmse, 1e-6) << "spacing " << s << " against spacing 1";
}

std::string spacingName(const ::testing::TestParamInfo<std::tuple<Backend, double>>& p) {
  return backendLabel(std::get<0>(p.param)) + (std::get<1>(p.param) < 1.0 ? "OneMillionth" : "OneMillion");
}

INSTANTIATE_TEST_SUITE_P(Spacings, SpacingStress, ::testing::Combine(kStressBackends, ::testing::Values(1e-6, 1e6)),
                         spacingName);
APBR_STRESS_BACKENDS(GridStress);

} // namespace
} // namespace apbr::renderer::stress
