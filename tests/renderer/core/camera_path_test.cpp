#include "apbr/renderer/camera_path.hpp"
#include "apbr/renderer/errors.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

using namespace apbr::renderer;

namespace {
nlohmann::json twoKeys(const char* interpolation) {
  return nlohmann::json::parse(std::string(R"({"frames": 5, "interpolation": ")") + interpolation + R"(", "keyframes": [
    {"time": 0, "step": 0, "camera": {"eye": [0, 0, 10], "target": [0, 0, 0], "up": [0, 1, 0]}},
    {"time": 2, "step": 4, "camera": {"eye": [10, 0, 10], "target": [10, 0, 0], "up": [0, 1, 0], "fov_y_deg": 50}}]})");
}
} // namespace

TEST(CameraPath, EndsHitTheKeysAndTheMiddleInterpolates) {
  for (const char* mode : {"linear", "smooth"}) {
    const auto path = cameraPathFromJson(twoKeys(mode));
    EXPECT_EQ(path.frames, 5);
    EXPECT_NEAR(path.frame(0).camera.eye.x, 0.0, 1e-12) << mode;
    EXPECT_NEAR(path.frame(4).camera.eye.x, 10.0, 1e-12) << mode;
    EXPECT_NEAR(path.frame(2).camera.eye.x, 5.0, 1e-12) << mode << ": symmetric keys give the midpoint";
    EXPECT_NEAR(path.frame(2).camera.fovYDegrees, 40.0, 1e-12) << mode;
    EXPECT_EQ(path.frame(2).step, 2) << mode;
    EXPECT_EQ(path.frame(4).step, 4) << mode;
    for (std::int64_t i = 0; i < path.frames; ++i) EXPECT_NO_THROW(path.frame(i).camera.validate());
  }
}

TEST(CameraPath, SmoothPathPassesThroughEveryKey) {
  nlohmann::json j = twoKeys("smooth");
  j["frames"] = 9;
  j["keyframes"].push_back({{"time", 4}, {"step", 0}, {"camera", {{"eye", {10, 10, 10}}, {"target", {0, 0, 0}}, {"up", {0, 1, 0}}}}});
  const auto path = cameraPathFromJson(j);
  EXPECT_NEAR(path.frame(4).camera.eye.x, 10.0, 1e-9); // time 2 is frame 4 of 9
  EXPECT_NEAR(path.frame(4).camera.eye.y, 0.0, 1e-9);
  EXPECT_NEAR(path.frame(8).camera.eye.y, 10.0, 1e-9);
}

TEST(CameraPath, RejectsBadPathsWithAMessage) {
  auto expectError = [](nlohmann::json j, const std::string& fragment) {
    try {
      cameraPathFromJson(j);
      ADD_FAILURE() << "accepted " << j.dump();
    } catch (const RequestError& e) {
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  auto j = twoKeys("linear");
  auto bad = j; bad["keyframes"][1]["time"] = 0;                 expectError(bad, "increase");
  bad = j; bad["keyframes"] = nlohmann::json::array();          expectError(bad, "no keyframes");
  bad = j; bad["frames"] = 0;                                   expectError(bad, "frames");
  bad = j; bad["speed"] = 2;                                    expectError(bad, "unknown key 'speed'");
  bad = j; bad["keyframes"][0]["camera"]["eye"] = {0, 0, 0};    expectError(bad, "keyframe 0");
  bad = j; bad["interpolation"] = "cubic";                      expectError(bad, "interpolation");
}
