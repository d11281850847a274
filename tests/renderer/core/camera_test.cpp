// Camera: validation of impossible cameras, pixel rays for both projections, matrices, JSON.
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/errors.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <cmath>
#include <limits>
#include <string>

namespace apbr::renderer {
namespace {

Camera lookingDownZ(Projection p) {
  Camera c;
  c.eye = {1.0, 2.0, 10.0};
  c.target = {1.0, 2.0, 0.0};
  c.projection = p;
  c.orthoHeight = 4.0;
  c.nearPlane = 0.5;
  c.farPlane = 100.0;
  return c;
}

void expectInvalid(const Camera& c, const std::string& fragment) {
  try {
    c.validate();
    ADD_FAILURE() << "accepted a camera that should fail with '" << fragment << "'";
  } catch (const RequestError& e) {
    EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
  }
}

TEST(Camera, CentreRayPointsAtTarget) {
  Camera c;
  c.eye = {3.0, -1.0, 4.0};
  c.target = {0.5, 0.5, 0.5};
  c.nearPlane = 0.1;
  for (Projection p : {Projection::Perspective, Projection::Orthographic}) {
    c.projection = p;
    const Ray r = c.pixelRay(32.0, 24.0, 64, 48); // the image centre
    const glm::dvec3 toTarget = glm::normalize(c.target - r.origin);
    EXPECT_NEAR(glm::dot(r.direction, toTarget), 1.0, 1e-12);
    EXPECT_NEAR(glm::length(r.direction), 1.0, 1e-12);
    EXPECT_NEAR(glm::length(r.origin - c.eye), 0.1, 1e-12); // starts on the near plane
  }
}

TEST(Camera, OrthographicRaysAreParallelAndStartOnNearPlaneAtThePixel) {
  const Camera c = lookingDownZ(Projection::Orthographic);
  const Ray a = c.pixelRay(0.5, 0.5, 100, 50);   // top-left pixel centre
  const Ray b = c.pixelRay(99.5, 49.5, 100, 50); // bottom-right
  EXPECT_EQ(a.direction, b.direction);
  EXPECT_NEAR(a.direction.z, -1.0, 1e-15);
  // Height 4, aspect 2: the view spans x in [-4, 4], y in [-2, 2] around (1, 2).
  EXPECT_NEAR(a.origin.x, 1.0 - 4.0 + 4.0 * (0.5 / 50.0), 1e-12);
  EXPECT_NEAR(a.origin.y, 2.0 + 2.0 - 2.0 * (0.5 / 25.0), 1e-12);
  EXPECT_NEAR(a.origin.z, 9.5, 1e-12);
  EXPECT_NEAR(b.origin.z, 9.5, 1e-12);
  EXPECT_NEAR(c.farDistance(a), 99.5, 1e-12);
}

TEST(Camera, PerspectiveCornerRayMatchesFieldOfView) {
  Camera c = lookingDownZ(Projection::Perspective);
  c.fovYDegrees = 90.0;
  // The top edge's centre (py = 0) lies at 45 degrees above the view direction.
  const Ray r = c.pixelRay(50.0, 0.0, 100, 100);
  EXPECT_NEAR(r.direction.y, std::sqrt(0.5), 1e-12);
  EXPECT_NEAR(r.direction.z, -std::sqrt(0.5), 1e-12);
  EXPECT_NEAR(r.origin.z, 9.5, 1e-12); // on the near plane
  EXPECT_NEAR(c.farDistance(r), 99.5 * std::sqrt(2.0), 1e-9);
}

TEST(Camera, PixelRayAgreesWithProjectionMatrix) {
  Camera c;
  c.eye = {2.0, 1.0, 3.0};
  c.target = {0.0, 0.2, -0.1};
  c.fovYDegrees = 40.0;
  c.nearPlane = 0.3;
  for (Projection p : {Projection::Perspective, Projection::Orthographic}) {
    c.projection = p;
    const Ray r = c.pixelRay(10.5, 30.5, 80, 60);
    const glm::dvec4 clip = c.projectionMatrix(80.0 / 60.0) * c.viewMatrix() * glm::dvec4(r.origin + 2.0 * r.direction, 1.0);
    const glm::dvec2 ndc = glm::dvec2(clip) / clip.w;
    EXPECT_NEAR(ndc.x, 2.0 * 10.5 / 80.0 - 1.0, 1e-12);
    EXPECT_NEAR(ndc.y, 1.0 - 2.0 * 30.5 / 60.0, 1e-12);
  }
}

TEST(Camera, ValidateRejectsImpossibleCameras) {
  const Camera good = lookingDownZ(Projection::Perspective);
  EXPECT_NO_THROW(good.validate());
  Camera c = good;
  c.target = c.eye;
  expectInvalid(c, "same point");
  c = good;
  c.up = {0.0, 0.0, 3.0}; // along the view direction
  expectInvalid(c, "parallel");
  c = good;
  c.up = {0.0, 0.0, -1.0};
  expectInvalid(c, "parallel");
  c = good;
  c.up = glm::dvec3(0.0);
  expectInvalid(c, "zero");
  c = good;
  c.eye.x = std::numeric_limits<double>::quiet_NaN();
  expectInvalid(c, "finite");
  c = good;
  c.target.y = std::numeric_limits<double>::infinity();
  expectInvalid(c, "finite");
  for (double fov : {0.0, 180.0, -5.0, 200.0}) {
    c = good;
    c.fovYDegrees = fov;
    expectInvalid(c, "fov");
  }
  c = good;
  c.nearPlane = 0.0;
  expectInvalid(c, "near");
  c = good;
  c.farPlane = c.nearPlane;
  expectInvalid(c, "far");
  c = good;
  c.orthoHeight = 0.0;
  expectInvalid(c, "ortho_height");
}

TEST(Camera, FrameBoxSeesTheWholeBox) {
  const glm::dvec3 lo(-1.0, 0.0, 2.0), hi(3.0, 1.0, 5.0);
  const Camera c = frameBox(lo, hi, 1.5);
  const glm::dmat4 vp = c.projectionMatrix(1.5) * c.viewMatrix();
  for (int corner = 0; corner < 8; ++corner) {
    const glm::dvec3 p((corner & 1) ? hi.x : lo.x, (corner & 2) ? hi.y : lo.y, (corner & 4) ? hi.z : lo.z);
    const glm::dvec4 clip = vp * glm::dvec4(p, 1.0);
    const glm::dvec3 ndc = glm::dvec3(clip) / clip.w;
    EXPECT_LT(std::abs(ndc.x), 1.0);
    EXPECT_LT(std::abs(ndc.y), 1.0);
    EXPECT_LT(std::abs(ndc.z), 1.0);
  }
  EXPECT_GT(c.eye.x, c.target.x); // front-right-above
  EXPECT_GT(c.eye.y, c.target.y);
  EXPECT_GT(c.eye.z, c.target.z);
}

TEST(CameraJson, RoundTripsAndKeepsDefaultsForOmittedKeys) {
  Camera c = lookingDownZ(Projection::Orthographic);
  c.up = {0.1, 1.0, 0.0};
  const Camera back = cameraFromJson(nlohmann::json::parse(cameraToJson(c).dump()));
  EXPECT_EQ(back.eye, c.eye);
  EXPECT_EQ(back.up, c.up);
  EXPECT_EQ(back.projection, Projection::Orthographic);
  EXPECT_EQ(back.orthoHeight, 4.0);
  EXPECT_EQ(back.farPlane, 100.0);
  const Camera partial = cameraFromJson({{"eye", {0, 0, 5}}});
  EXPECT_EQ(partial.fovYDegrees, Camera{}.fovYDegrees);
  EXPECT_EQ(partial.eye.z, 5.0);
}

TEST(CameraJson, RejectsBadDocuments) {
  auto message = [](const nlohmann::json& j) -> std::string {
    try {
      cameraFromJson(j);
    } catch (const RequestError& e) {
      return e.what();
    }
    return "(accepted)";
  };
  EXPECT_NE(message({{"zoom", 2}}).find("unknown key 'zoom'"), std::string::npos);
  EXPECT_NE(message({{"eye", {1, 2}}}).find("'eye' must be an array of 3 numbers"), std::string::npos);
  EXPECT_NE(message({{"projection", "fisheye"}}).find("projection"), std::string::npos);
  EXPECT_NE(message({{"near", "close"}}).find("'near' must be a number"), std::string::npos);
  EXPECT_NE(message({{"eye", {0, 0, 0}}}).find("same point"), std::string::npos); // validated
  EXPECT_NE(message(nlohmann::json::array()).find("JSON object"), std::string::npos);
}

} // namespace
} // namespace apbr::renderer
