#include "apbr/renderer/gpu_context.hpp"
#include "gl/mesh_pass.hpp"
#include "gl/scene_buffers.hpp"
#include "require_gpu.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <vector>

using namespace apbr::renderer;

namespace {

// A square at z = 0 covering [-2, 2]^2, seen by an orthographic camera from z = 10.
TriangleMesh square(float opacity) {
  TriangleMesh m;
  m.positions = {{-2, -2, 0}, {2, -2, 0}, {2, 2, 0}, {-2, 2, 0}};
  m.triangles = {{0, 1, 2}, {0, 2, 3}};
  m.colour = {0.5f, 0.25f, 1.0f};
  m.opacity = opacity;
  return m;
}

struct MeshPassFixture {
  GpuContext context;
  GpuMemoryAccount account{"test", 64 << 20};
  Camera camera;
  RenderSettings settings;
  MeshPassFixture() {
    camera.eye = {0, 0, 10};
    camera.target = {0, 0, 0};
    camera.projection = Projection::Orthographic;
    camera.orthoHeight = 2.0; // the square fills the view
    camera.nearPlane = 1.0;
    camera.farPlane = 100.0;
    settings.width = 32;
    settings.height = 32;
    settings.shading.enabled = false;
  }
  void draw(gl::MeshPass& pass, int ensemble, std::vector<float>& colour, std::vector<float>& distance) {
    gl::FrameUniformBuffer uniforms(account);
    uniforms.update(gl::makeFrameUniforms(camera, GridGeometry{}, settings, 0, {7u, 0u, 0u, ensemble}));
    uniforms.bind();
    pass.render(settings.width, settings.height);
    colour.resize(32 * 32 * 4);
    distance.resize(32 * 32);
    glGetTextureImage(pass.colourTexture(), 0, GL_RGBA, GL_FLOAT, int(colour.size() * 4), colour.data());
    glGetTextureImage(pass.distanceTexture(), 0, GL_RED, GL_FLOAT, int(distance.size() * 4), distance.data());
  }
};

} // namespace

TEST(MeshPass, AnOpaqueSurfaceWritesItsColourAndRayDistanceEverywhere) {
  REQUIRE_GPU();
  MeshPassFixture f;
  gl::MeshPass pass(f.account, {square(1.0f)});
  std::vector<float> colour, distance;
  f.draw(pass, 0, colour, distance);
  for (int p = 0; p < 32 * 32; ++p) {
    ASSERT_NEAR(distance[p], 9.0f, 1e-4f) << "t starts on the near plane: 10 - 1";
    ASSERT_NEAR(colour[p * 4 + 0], 0.5f, 1e-6f);
    ASSERT_NEAR(colour[p * 4 + 2], 1.0f, 1e-6f);
    ASSERT_EQ(colour[p * 4 + 3], 1.0f);
  }
  EXPECT_GT(f.account.used(GpuMemoryUse::Meshes), 0);
}

TEST(MeshPass, SurvivalRateIsTheOpacityAndEnsemblesAreIndependent) {
  REQUIRE_GPU();
  MeshPassFixture f;
  gl::MeshPass pass(f.account, {square(0.3f)});
  std::vector<float> colour, distance, first;
  int survivors = 0, agreeWithFirst = 0;
  constexpr int kEnsembles = 8, kPixels = 32 * 32;
  for (int e = 0; e < kEnsembles; ++e) {
    f.draw(pass, e, colour, distance);
    if (e == 0) first = distance;
    for (int p = 0; p < kPixels; ++p) {
      survivors += std::isfinite(distance[p]) ? 1 : 0;
      if (e > 0) agreeWithFirst += std::isfinite(distance[p]) == std::isfinite(first[p]) ? 1 : 0;
    }
  }
  // Binomial: n = 8192 trials of p = 0.3; 5 standard deviations.
  const double n = kEnsembles * kPixels, p = 0.3;
  EXPECT_NEAR(survivors, n * p, 5.0 * std::sqrt(n * p * (1 - p)));
  // Independent ensembles agree with ensemble 0 at rate p^2 + (1-p)^2 = 0.58, not 1.
  const double m = (kEnsembles - 1) * kPixels, q = p * p + (1 - p) * (1 - p);
  EXPECT_NEAR(agreeWithFirst, m * q, 5.0 * std::sqrt(m * q * (1 - q)));
}

TEST(MeshPass, NoMeshesLeaveNoSurface) {
  REQUIRE_GPU();
  MeshPassFixture f;
  gl::MeshPass pass(f.account, {});
  std::vector<float> colour, distance;
  f.draw(pass, 0, colour, distance);
  for (float t : distance) ASSERT_TRUE(std::isinf(t));
}
