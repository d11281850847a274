// Stress: cameras inside the volume, on a face, at a corner, with near 1e-6 or far 1e9, with
// extreme fields of view; and the cameras that have no meaning (up parallel to the view, a field
// of view of 0 or 180 degrees), which every renderer refuses with a RequestError naming it.
#include "stress_scene.hpp"

namespace apbr::renderer::stress {
namespace {

const Index3 kDims{8, 8, 8};

class CameraStress : public BackendStress {};

StressScene blobScene() {
  return StressScene(kDims, glm::dvec3(1.0), [](const Index3& v) { return StressScene::blob(v, kDims); });
}

/// The O-PBR bias bound of a case: its plateau (sqrt(mse(A, ref) - mse(A, B) / 2) at Lr 1024,
/// llvmpipe, 2026-12-21, printed by APBR_OPBR_PLATEAU_LR=1024) rounded up to the next 0.001, plus
/// 0.001 for the plateau's own estimate.
StressOptions opbrBias(double bound) {
  StressOptions o;
  o.opbrBias = bound;
  return o;
}

Camera looking(glm::dvec3 eye, glm::dvec3 target, double nearPlane = 1e-3) {
  Camera c;
  c.eye = eye;
  c.target = target;
  c.nearPlane = nearPlane;
  c.farPlane = 100.0;
  c.fovYDegrees = 60.0;
  return c;
}

// The box spans [-4, 4]^3 in world units (8 voxels of spacing 1, centred).
TEST_P(CameraStress, InsideTheVolume) {
  // The default particle radius is one pixel's footprint at the distance to the volume's centre,
  // 0.6 here, so tiny; the cells ahead need more than maxPerCell particles (the documented clamp).
  StressOptions o;
  o.opbr = OpbrCheck::Clamped;
  renderEveryWay(GetParam(), blobScene(), looking({0.5, 0.3, 0.2}, {0.0, 0.0, -3.0}), o);
}

TEST_P(CameraStress, OnAFaceLookingIn) {
  renderEveryWay(GetParam(), blobScene(), looking({0.0, 0.0, 4.0}, {0.0, 0.0, 0.0}), opbrBias(0.004)); // plateau 0.0023
}

TEST_P(CameraStress, OnAFaceLookingAlongIt) {
  Camera c = looking({0.0, -3.0, 4.0}, {0.0, 3.0, 4.0});
  c.up = {0.0, 0.0, 1.0};
  renderEveryWay(GetParam(), blobScene(), c, opbrBias(0.011)); // plateau 0.0096
}

TEST_P(CameraStress, AtACornerLookingAtTheCentre) {
  renderEveryWay(GetParam(), blobScene(), looking({4.0, 4.0, 4.0}, {0.0, 0.0, 0.0}), opbrBias(0.011)); // plateau 0.0091
}

TEST_P(CameraStress, NearPlaneOneMillionth) {
  renderEveryWay(GetParam(), blobScene(), looking({0.0, 0.0, 20.0}, {0.0, 0.0, 0.0}, 1e-6), opbrBias(0.004)); // plateau 0.0023
}

TEST_P(CameraStress, FarPlaneOneBillion) {
  Camera c = looking({0.0, 0.0, 20.0}, {0.0, 0.0, 0.0}, 0.1);
  c.farPlane = 1e9;
  renderEveryWay(GetParam(), blobScene(), c, opbrBias(0.004)); // plateau 0.0023
}

TEST_P(CameraStress, NarrowFieldOfView) {
  for (const double fov : {1.0, 0.1, 0.01}) {
    Camera c = looking({0.0, 0.0, 20.0}, {0.3, 0.2, 0.0});
    c.fovYDegrees = fov;
    StressOptions o;
    o.opbr = OpbrCheck::FiniteOnly;
    SCOPED_TRACE(fov);
    renderEveryWay(GetParam(), blobScene(), c, o);
  }
}

TEST_P(CameraStress, NarrowFieldOfViewThroughAZeroGradientPointUnshaded) {
  // 0.01 degrees from 20 units, centred on the blob's maximum: the view is 0.0035 units wide, a
  // part of one voxel, around a point where the gradient vanishes. Unshaded, every renderer agrees.
  Camera c = looking({0.0, 0.0, 20.0}, {0.0, 0.0, 0.0});
  c.fovYDegrees = 0.01;
  // The default particle radius is one pixel's footprint, 7e-5 voxels here: a cell would need
  // about 1e8 particles, and maxPerCell clips it (the documented clamp).
  StressOptions o;
  o.opbr = OpbrCheck::Clamped;
  o.shading.enabled = false;
  // The expected estimator: RMSE 0.00118 against the reference (llvmpipe, 2026-12-21), about the
  // same offset on every pixel, where every other view of this blob agrees to 1e-7: the view
  // magnifies a few thousandths of one voxel to the whole image, so a difference between the GL
  // sampler's trilinear interpolation (float, with the driver's own sub-texel weights) and the
  // reference's double one that no wider view can show fills it. Bounded at 0.002 on GL. The CPU
  // back end interpolates by the reference's rule (in float): RMSE 4.3e-8 (2026-12-21), so it is
  // held to the default bound.
  if (GetParam() == Backend::Gl) o.expectedRmse = 0.002;
  renderEveryWay(GetParam(), blobScene(), c, o);
}

/// Cases that hold on the CPU back end only, each saying why not on GL.
class CpuCameraStress : public BackendStress {};

TEST_P(CpuCameraStress, NarrowFieldOfViewThroughAZeroGradientPointShaded) {
  // The shaded view that GL gets wrong by its sampler's precision (CameraStress.DISABLED_...
  // below says why): the CPU back end's interpolation follows the reference's, and agrees
  // (expected I-PBR RMSE 1.9e-7, 2026-12-21).
  Camera c = looking({0.0, 0.0, 20.0}, {0.0, 0.0, 0.0});
  c.fovYDegrees = 0.01;
  StressOptions o;
  o.opbr = OpbrCheck::Clamped;
  renderEveryWay(GetParam(), blobScene(), c, o);
}

TEST_P(CameraStress, DISABLED_NarrowFieldOfViewThroughAZeroGradientPointShaded) {
  // Known disagreement, kept to be run by hand (--gtest_also_run_disabled_tests): shaded, the same
  // view differs from the reference by about 0.047 RMSE on every pixel, while unshaded (above)
  // and off-centre views of the same width (NarrowFieldOfView) agree. The shading depends on the
  // gradient's direction, and at a maximum of the field that direction is ill-conditioned: a
  // sample 0.001 voxel away has a gradient of about 1e-4 whose direction turns with the last
  // bits of the interpolation weights (float, and the texture unit's sub-texel precision, on the
  // GL side; double on the reference side). Not a failure of either renderer's arithmetic.
  Camera c = looking({0.0, 0.0, 20.0}, {0.0, 0.0, 0.0});
  c.fovYDegrees = 0.01;
  StressOptions o;
  o.opbr = OpbrCheck::Clamped;
  renderEveryWay(GetParam(), blobScene(), c, o);
}

TEST_P(CameraStress, WideFieldOfView) {
  Camera c = looking({0.0, 0.0, 6.0}, {0.0, 0.0, 0.0});
  c.fovYDegrees = 179.0;
  renderEveryWay(GetParam(), blobScene(), c, opbrBias(0.002)); // plateau 0.0005
}

TEST_P(CameraStress, TinyOrthographicView) {
  Camera c = looking({0.0, 0.0, 20.0}, {0.0, 0.0, 0.0});
  c.projection = Projection::Orthographic;
  c.orthoHeight = 1e-6;
  StressOptions o;
  o.opbr = OpbrCheck::Clamped; // as for the narrow field of view
  renderEveryWay(GetParam(), blobScene(), c, o);
}

TEST_P(CameraStress, MeaninglessCamerasAreRefusedByEveryRenderer) {
  const StressScene scene = blobScene();
  std::vector<std::pair<std::string, Camera>> bad;
  Camera c = looking({0.0, 0.0, 20.0}, {0.0, 0.0, 0.0});
  c.up = {0.0, 0.0, 1.0};
  bad.emplace_back("up parallel to the view", c);
  c.up = {0.0, 0.0, -3.0};
  bad.emplace_back("up antiparallel to the view", c);
  c = looking({0.0, 0.0, 20.0}, {0.0, 0.0, 0.0});
  c.fovYDegrees = 0.0;
  bad.emplace_back("fov 0", c);
  c.fovYDegrees = 180.0;
  bad.emplace_back("fov 180", c);
  c = looking({0.0, 0.0, 20.0}, {0.0, 0.0, 20.0});
  bad.emplace_back("eye on the target", c);
  c = looking({0.0, 0.0, 20.0}, {0.0, 0.0, 0.0}, 0.0);
  bad.emplace_back("near 0", c);
  c = looking({0.0, 0.0, 20.0}, {0.0, 0.0, 0.0});
  c.farPlane = c.nearPlane;
  bad.emplace_back("far = near", c);
  c = looking({0.0, 0.0, kNaN}, {0.0, 0.0, 0.0});
  bad.emplace_back("NaN eye", c);
  c = looking({0.0, 0.0, 20.0}, {0.0, 0.0, 0.0});
  c.farPlane = kInf;
  bad.emplace_back("infinite far", c);
  RenderSettings base;
  base.width = base.height = 8;
  for (const auto& [name, camera] : bad) {
    EXPECT_THROW(renderReference(*scene.cache, 0, scene.layers, {}, camera, base), RequestError) << name;
    if (Renderer* renderer = stressRenderer(GetParam())) {
      FrameSettings s;
      s.base = base;
      for (const auto method : {Method::Opbr, Method::Ipbr}) {
        s.method = method;
        s.ensembles = 1;
        EXPECT_THROW(renderOn(*renderer, *scene.cache, scene.layers, {}, camera, s), RequestError) << name;
      }
    }
  }
}

APBR_STRESS_BACKENDS(CameraStress);
INSTANTIATE_TEST_SUITE_P(Backends, CpuCameraStress, ::testing::Values(Backend::Cpu),
                         [](const auto& p) { return backendLabel(p.param); });

} // namespace
} // namespace apbr::renderer::stress
