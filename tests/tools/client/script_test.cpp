// Client scripts, URLs, percentiles and the /metrics reader of tools/client-common.
#include "apbr/client/script.hpp"
#include "apbr/client/session.hpp"
#include "apbr/client/statistics.hpp"

#include "test_support.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <numbers>
#include <vector>

namespace apbr::client {
namespace {

std::string errorOf(const std::string& text) {
  try {
    parseScript(text, "s.json");
  } catch (const ScriptError& e) {
    return e.what();
  }
  return "";
}

TEST(ClientScript, ShippedScriptsParse) {
  int count = 0;
  for (const auto& entry : std::filesystem::directory_iterator(test::sourceDir() / "config" / "scripts")) {
    if (entry.path().extension() != ".json") continue;
    EXPECT_NO_THROW(loadScript(entry.path().string())) << entry.path();
    ++count;
  }
  EXPECT_GE(count, 4);
}

TEST(ClientScript, ReadsEveryCommandKind) {
  const auto script = parseScript(R"({"viewport": {"width": 64, "height": 48}, "frame_timeout_seconds": 5,
    "commands": [{"type": "render", "mode": "ipbr"}, {"type": "camera", "eye": [0, 0, 5], "target": [0, 0, 0]},
                 {"type": "orbit", "frames": 4}, {"type": "zoom", "frames": 2, "from": 1, "to": 0.5},
                 {"type": "tf_scale", "field_index": 1, "opacity_scale": 0.5},
                 {"type": "path", "frames": 3, "keyframes": [{"time": 0, "camera": {"eye": [0, 0, 5], "target": [0, 0, 0]}}]},
                 {"type": "wait", "seconds": 0.5}, {"type": "wait_until_still"}]})",
                                  "s.json");
  EXPECT_EQ(script.viewport.width, 64);
  EXPECT_EQ(script.viewport.height, 48);
  EXPECT_EQ(script.frameTimeoutSeconds, 5.0);
  ASSERT_EQ(script.commands.size(), 8u);
  const std::vector<std::string_view> names{"render", "camera", "orbit", "zoom", "tf_scale", "path", "wait",
                                            "wait_until_still"};
  for (std::size_t i = 0; i < names.size(); ++i) EXPECT_EQ(commandName(script.commands[i]), names[i]);
  EXPECT_EQ(std::get<OrbitCommand>(script.commands[2]).frames, 4);
  EXPECT_EQ(std::get<TransferFunctionScaleCommand>(script.commands[4]).fieldIndex, 1);
  EXPECT_EQ(std::get<PathCommand>(script.commands[5]).path.frames, 3);
}

TEST(ClientScript, UnknownKeysAreNamed) {
  EXPECT_NE(errorOf(R"({"commands": [{"type": "orbit", "framez": 3}]})").find("s.json: commands[0].framez: unknown key"),
            std::string::npos);
  EXPECT_NE(errorOf(R"({"comands": []})").find("script.comands: unknown key"), std::string::npos);
  // Protocol commands go through the protocol parser: its message, with this command's path.
  const auto camera = errorOf(R"({"commands": [{"type": "wait", "seconds": 1}, {"type": "camera", "eye": [0, "x", 0], "target": [0, 0, 0]}]})");
  EXPECT_NE(camera.find("commands[1].eye[1]"), std::string::npos) << camera;
  EXPECT_NE(errorOf(R"({"commands": [{"type": "camera", "eye": [0, 0, 1], "target": [0, 0, 0], "colour": 1}]})")
                .find("commands[0]"),
            std::string::npos);
  EXPECT_NE(errorOf(R"({"commands": [{"type": "path", "frames": 2, "keyframes": [], "extra": 1}]})").find("commands[0]"),
            std::string::npos);
}

TEST(ClientScript, BadValuesAreNamed) {
  EXPECT_NE(errorOf(R"({"commands": [{"type": "orbit", "frames": 0}]})").find("commands[0].frames: 0 is outside [1, 10000]"),
            std::string::npos);
  EXPECT_NE(errorOf(R"({"commands": [{"type": "orbit", "frames": 2.5}]})").find("not an integer"), std::string::npos);
  EXPECT_NE(errorOf(R"({"commands": [{"type": "zoom", "to": 0}]})").find("commands[0].to"), std::string::npos);
  EXPECT_NE(errorOf(R"({"commands": [{"type": "teleport"}]})").find("commands[0]"), std::string::npos);
  EXPECT_NE(errorOf(R"({"commands": [{"type": "path", "frames": 20000, "keyframes": [{"time": 0,
      "camera": {"eye": [0, 0, 5], "target": [0, 0, 0]}}]}]})")
                .find("commands[0].frames: 20000 is outside [1, 10000]"),
            std::string::npos);
  EXPECT_NE(errorOf(R"({"commands": []})").find("script.commands"), std::string::npos);
  EXPECT_NE(errorOf(R"({"viewport": {"width": 0, "height": 2}, "commands": [{"type": "wait", "seconds": 1}]})")
                .find("script.viewport.width"),
            std::string::npos);
  EXPECT_NE(errorOf(R"({"commands": [{"type": "wait", "seconds": 1}], "commands": []})").find("'commands' is given twice"),
            std::string::npos);
  EXPECT_NE(errorOf("{\"commands\": [").find("not valid JSON"), std::string::npos);
  EXPECT_NE(errorOf("[]").find("a script is a JSON object"), std::string::npos);
}

TEST(ClientScript, MissingFileIsNamed) {
  try {
    loadScript("/nonexistent/script.json");
    FAIL();
  } catch (const ScriptError& e) {
    EXPECT_NE(std::string(e.what()).find("/nonexistent/script.json: cannot open"), std::string::npos);
  }
}

TEST(ClientScript, OrbitKeepsTheDistanceAndTurnsAboutUp) {
  renderer::Camera opened;
  opened.eye = {10.0, 0.0, 0.0};
  opened.target = {0.0, 0.0, 0.0};
  opened.up = {0.0, 0.0, 1.0};
  const auto cameras = expand(OrbitCommand{4, 360.0, 2.0}, opened);
  ASSERT_EQ(cameras.size(), 4u);
  for (std::size_t i = 0; i < cameras.size(); ++i) {
    EXPECT_NEAR(glm::length(cameras[i].eye - opened.target), 20.0, 1e-9);
    EXPECT_NEAR(cameras[i].eye.z, 0.0, 1e-9); // in the plane normal to up
    const double angle = std::atan2(cameras[i].eye.y, cameras[i].eye.x);
    const double expected = std::remainder(2.0 * std::numbers::pi * double(i + 1) / 4.0, 2.0 * std::numbers::pi);
    EXPECT_NEAR(std::remainder(angle - expected, 2.0 * std::numbers::pi), 0.0, 1e-9) << i;
  }
}

TEST(ClientScript, ZoomMovesInEqualRatios) {
  renderer::Camera opened;
  opened.eye = {0.0, 0.0, 8.0};
  const auto cameras = expand(ZoomCommand{3, 1.0, 0.25}, opened);
  ASSERT_EQ(cameras.size(), 3u);
  EXPECT_NEAR(cameras[0].eye.z, 8.0, 1e-12);
  EXPECT_NEAR(cameras[1].eye.z, 4.0, 1e-12);
  EXPECT_NEAR(cameras[2].eye.z, 2.0, 1e-12);
  for (const auto& c : cameras) EXPECT_LT(c.nearPlane, glm::length(c.eye - c.target));
}

TEST(ClientScript, CamerasConvertBothWays) {
  renderer::Camera c;
  c.eye = {1, 2, 3};
  c.target = {4, 5, 7};
  c.up = {0, 0, 1};
  c.projection = renderer::Projection::Orthographic;
  c.orthoHeight = 3;
  const auto back = toRenderer(toProtocol(c));
  EXPECT_EQ(back.eye, c.eye);
  EXPECT_EQ(back.target, c.target);
  EXPECT_EQ(back.up, c.up);
  EXPECT_EQ(back.projection, c.projection);
  EXPECT_EQ(back.orthoHeight, c.orthoHeight);
}

TEST(ClientUrl, ParsesAndRejects) {
  const auto e = parseUrl("ws://127.0.0.1:8080/ws");
  EXPECT_EQ(e.host, "127.0.0.1");
  EXPECT_EQ(e.port, "8080");
  EXPECT_EQ(e.target, "/ws");
  EXPECT_EQ(parseUrl("http://localhost:9").target, "/");
  EXPECT_THROW(parseUrl("wss://h:1/ws"), std::invalid_argument);
  EXPECT_THROW(parseUrl("ws://h/ws"), std::invalid_argument);
  EXPECT_THROW(parseUrl("ws://h:0/ws"), std::invalid_argument);
  EXPECT_THROW(parseUrl("ws://h:80x/ws"), std::invalid_argument);
}

TEST(ClientStatistics, PercentilesInterpolateBetweenRanks) {
  const std::vector<double> v{4, 1, 3, 2, 5};
  EXPECT_DOUBLE_EQ(percentile(v, 0), 1.0);
  EXPECT_DOUBLE_EQ(percentile(v, 50), 3.0);
  EXPECT_DOUBLE_EQ(percentile(v, 100), 5.0);
  EXPECT_DOUBLE_EQ(percentile(v, 25), 2.0);
  EXPECT_DOUBLE_EQ(percentile(v, 90), 4.6);
  EXPECT_TRUE(std::isnan(percentile(std::vector<double>{}, 50)));
}

TEST(ClientStatistics, ReadsPrometheusGauges) {
  const auto values = parsePrometheus("# HELP apbr_sessions x\n# TYPE apbr_sessions gauge\napbr_sessions 3\n"
                                      "apbr_gpu_budget_used_bytes 1.5e6\nlabelled{a=\"b\"} 4\nbroken\n");
  EXPECT_EQ(values.at("apbr_sessions"), 3.0);
  EXPECT_EQ(values.at("apbr_gpu_budget_used_bytes"), 1.5e6);
  EXPECT_EQ(values.count("labelled{a=\"b\"}"), 0u);
  EXPECT_EQ(values.count("broken"), 0u);
}

} // namespace
} // namespace apbr::client
