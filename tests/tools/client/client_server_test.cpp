// apbr-client and apbr-load against a real apbr-server, started by the test on a free port over
// datasets made for it: a short load run, a script run compared with the offline renderer, and
// bad scripts and server errors turned into clear failures.
#include "apbr/renderer/image.hpp"

#include "server_process.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <chrono>
#include <fstream>
#include <map>
#include <sstream>

namespace apbr::test {
namespace {

std::string quoted(const std::filesystem::path& p) { return "'" + p.string() + "'"; }

/// One server for the suite: starting it and making the datasets costs a few seconds.
class ClientServer : public ::testing::Test {
protected:
  static void SetUpTestSuite() {
    dir_ = std::make_unique<TempDir>();
    const auto roots = dir_->path() / "roots";
    std::filesystem::create_directories(roots);
    // A dataset with meshes and two steps for the load run (the mix plays and steps time) ...
    auto r = runCommand(apbrTool() + " synth --out " + quoted(roots / "flow.zarr") + " --dims 64,32,32 --steps 2");
    ASSERT_EQ(r.exitCode, 0) << r.output;
    // ... and one without meshes for the comparison: with meshes even the expected estimator is
    // noisy (stochastic transparency, protocol/README.md 5.7).
    if (!sharedData("").empty()) {
      r = runCommand(apbrTool() + " convert --out " + quoted(roots / "nucleon.zarr") + " " +
                     quoted(sharedData("nucleon/nucleon.nrrd")));
      ASSERT_EQ(r.exitCode, 0) << r.output;
    }
    // Four sessions of 32 MiB each fill the 128 MiB total exactly: the sum of what they may use
    // reaches the budget, which the run checks is never passed.
    server_ = std::make_unique<ServerProcess>(
        APBR_TOOL_SERVER, std::vector<std::string>{"--port", "0", "--data-root", roots.string(), "--gpu-budget-mb", "128",
                                 "--session-budget-mb", "32", "--max-sessions", "8", "--max-sessions-per-address", "64",
                                 "--log-level", "warn"},
        testOutputDir() / "client_server_test.server.log");
  }
  static void TearDownTestSuite() {
    server_.reset();
    dir_.reset();
  }

  static std::string client() { return APBR_TOOL_CLIENT; }
  static std::string load() { return APBR_TOOL_LOAD; }

  static inline std::unique_ptr<TempDir> dir_;
  static inline std::unique_ptr<ServerProcess> server_;
};

std::vector<std::map<std::string, std::string>> readCsv(const std::filesystem::path& path) {
  std::ifstream in(path);
  std::string line;
  std::vector<std::string> names;
  std::vector<std::map<std::string, std::string>> rows;
  auto split = [](const std::string& s) {
    std::vector<std::string> cells;
    std::stringstream ss(s);
    std::string cell;
    while (std::getline(ss, cell, ',')) cells.push_back(cell);
    return cells;
  };
  if (std::getline(in, line)) names = split(line);
  while (std::getline(in, line)) {
    const auto cells = split(line);
    std::map<std::string, std::string> row;
    for (std::size_t i = 0; i < names.size() && i < cells.size(); ++i) row[names[i]] = cells[i];
    rows.push_back(row);
  }
  return rows;
}

// Slow (about 15 s on a 2-core llvmpipe machine): the issue asks for a 10 s run.
TEST_F(ClientServer, LoadRunOfFourSessionsHasNoErrorsAndKeepsTheBudget) {
  const auto json = dir_->path() / "load.json";
  const auto r = runCommand(load() + " --url " + server_->url() + " --dataset flow --sessions 4 --duration 10 --json " +
                            quoted(json));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  std::ifstream in(json);
  const auto report = nlohmann::json::parse(in);
  const auto& total = report.at("total");
  EXPECT_EQ(total.at("errors").get<int>(), 0) << r.output;
  EXPECT_EQ(total.at("refusals").get<int>(), 0) << r.output;
  EXPECT_EQ(total.at("failed_sessions").get<int>(), 0) << r.output;
  ASSERT_EQ(report.at("per_session").size(), 4u);
  for (const auto& s : report.at("per_session")) {
    EXPECT_GT(s.at("frames").get<int>(), 0) << s.dump();
    EXPECT_GT(s.at("latencies_measured").get<int>(), 0) << s.dump();
    EXPECT_TRUE(s.at("completed").get<bool>()) << s.dump();
  }
  const auto& metrics = report.at("metrics");
  // 10 s at 10 Hz is 100 samples; a loaded machine delays some (a late sample skips its missed
  // ticks). At least 2 a second is what "never exceeded" needs to mean something.
  EXPECT_GE(metrics.at("samples").get<int>(), 20) << metrics.dump();
  EXPECT_EQ(metrics.at("budget_bytes").get<double>(), 128.0 * 1048576.0);
  EXPECT_EQ(metrics.at("samples_over_budget").get<int>(), 0) << metrics.dump();
  EXPECT_LE(metrics.at("max_budget_used_bytes").get<double>(), metrics.at("budget_bytes").get<double>());
  EXPECT_GT(metrics.at("max_budget_used_bytes").get<double>(), 0.0) << "the sessions rendered without GPU memory?";
  EXPECT_EQ(metrics.at("max_sessions").get<double>(), 4.0);
}

// Six sessions ask for 6 x 32 MiB of a 128 MiB total: four are admitted and render, two are
// refused with a clear error (admission control), and the total is never passed.
TEST_F(ClientServer, SessionsAskingMoreThanTheTotalAreRefusedAndTheBudgetHolds) {
  const auto json = dir_->path() / "load-over.json";
  const auto r = runCommand(load() + " --url " + server_->url() + " --dataset flow --sessions 6 --duration 4 --json " +
                            quoted(json));
  std::ifstream in(json);
  ASSERT_TRUE(in) << r.output;
  const auto report = nlohmann::json::parse(in);
  const auto& total = report.at("total");
  EXPECT_EQ(total.at("refusals").get<int>(), 2) << r.output;
  int rendering = 0;
  for (const auto& s : report.at("per_session"))
    if (s.at("frames").get<int>() > 0) ++rendering;
  EXPECT_EQ(rendering, 4) << report.dump();
  const auto& metrics = report.at("metrics");
  EXPECT_EQ(metrics.at("samples_over_budget").get<int>(), 0) << metrics.dump();
  EXPECT_LE(metrics.at("max_budget_used_bytes").get<double>(), metrics.at("budget_bytes").get<double>());
  EXPECT_LE(metrics.at("max_sessions").get<double>(), 4.0);
}

TEST_F(ClientServer, ScriptFramesMatchTheOfflineRenderer) {
  APBR_REQUIRE_SHARED_DATA();
  const int width = 64, height = 48;
  // nucleon: 41^3 voxels at spacing 1, centre (20, 20, 20).
  const std::string path = R"({"frames": 4, "interpolation": "smooth", "keyframes": [
      {"time": 0, "camera": {"eye": [20, -70, 40], "target": [20, 20, 20], "up": [0, 0, 1], "fov_y_deg": 40, "near": 1, "far": 500}},
      {"time": 1, "camera": {"eye": [110, 20, 50], "target": [20, 20, 20], "up": [0, 0, 1], "fov_y_deg": 40, "near": 1, "far": 500}},
      {"time": 2, "camera": {"eye": [20, 110, 30], "target": [20, 20, 20], "up": [0, 0, 1], "fov_y_deg": 40, "near": 1, "far": 500}}]})";
  {
    std::ofstream(dir_->path() / "path.json") << path;
    // The expected estimator with no meshes has no variance (README 5.7): a server frame and the
    // offline frame come from the same shader, camera and TF, so they differ by the codec alone.
    // Quality 100 (and PNG, where the server honours it) keeps that small.
    std::ofstream(dir_->path() / "compare.json")
        << R"({"viewport": {"width": )" << width << R"(, "height": )" << height << R"(}, "commands": [
        {"type": "render", "mode": "ipbr", "estimator": "expected", "ensembles": 1, "lr": 1, "codec": "png",
         "jpeg_quality_moving": 100, "jpeg_quality_still": 100, "target_quality": {"ensembles": 1},
         "resolution_scale_moving": 1},
        {"type": "transfer_function", "field": "nucleon", "preset": "grey-ramp"},
        {"type": "path", )"
        << path.substr(1) << R"(,
        {"type": "wait_until_still", "timeout_seconds": 30}]})";
  }
  const auto out = dir_->path() / "client";
  auto r = runCommand(client() + " --url " + server_->url() + " --dataset nucleon --script " +
                      quoted(dir_->path() / "compare.json") + " --out " + quoted(out));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  const auto offline = dir_->path() / "offline";
  r = runCommand(apbrTool() + " render --renderer ipbr --estimator expected --ensembles 1 --dataset " +
                 quoted(dir_->path() / "roots" / "nucleon.zarr") + " --tf grey-ramp --size " + std::to_string(width) +
                 "x" + std::to_string(height) + " --script " + quoted(dir_->path() / "path.json") + " --out " +
                 quoted(offline));
  ASSERT_EQ(r.exitCode, 0) << r.output;

  // The newest frame the client saved for each path camera (a refining server sends several).
  std::map<int, std::map<std::string, std::string>> byPathFrame;
  for (const auto& row : readCsv(out / "frames.csv"))
    if (row.at("command_type") == "path" && std::stoi(row.at("path_frame")) >= 0) byPathFrame[std::stoi(row.at("path_frame"))] = row;
  ASSERT_EQ(byPathFrame.size(), 4u);

  // The server composites the premultiplied image over its background before encoding.
  const float background[3] = {0.08f, 0.08f, 0.1f};
  auto composite = [&](renderer::Image image) {
    for (std::size_t i = 0; i < image.pixelCount(); ++i) {
      const float a = image.rgba[4 * i + 3];
      for (int c = 0; c < 3; ++c) image.rgba[4 * i + c] += (1.0f - a) * background[c];
      image.rgba[4 * i + 3] = 1.0f;
    }
    return image;
  };
  std::vector<renderer::Image> expected, actual;
  for (const auto& [k, row] : byPathFrame) {
    char name[32];
    std::snprintf(name, sizeof name, "frame_%05d.png", k);
    expected.push_back(composite(renderer::readImage((offline / name).string())));
    std::snprintf(name, sizeof name, "frame_%05d.png", std::stoi(row.at("index")));
    actual.push_back(renderer::readImage((out / name).string()));
    EXPECT_EQ(row.at("renderer"), "ipbr");
  }
  // The bound, in 8-bit levels of RMSE per channel. JPEG at quality 100 quantises every DCT
  // coefficient with step 1: uniform rounding, sqrt(1/12) = 0.29 levels; the colour conversion
  // and the two 8-bit roundings (server, decoder) at most 0.5 each; the fast integer DCT about
  // 1 more. The grey TF leaves chroma almost constant, so 4:2:0 subsampling adds little.
  // Lossless PNG leaves only the roundings.
  const bool png = byPathFrame.begin()->second.count("codec") && byPathFrame.begin()->second.at("codec") == "png";
  const double bound = (png ? 1.0 : 0.29 + 0.5 + 0.5 + 0.5 + 1.0) / 255.0;
  for (std::size_t k = 0; k < actual.size(); ++k) {
    const auto d = renderer::compareImages(actual[k], expected[k]);
    std::printf("path frame %zu: RMSE %.5f (bound %.5f, %s), PSNR %.1f dB\n", k, d.rmse, bound, png ? "png" : "jpeg", d.psnr);
    EXPECT_LE(d.rmse, bound) << "path frame " << k << ": PSNR " << d.psnr << " dB";
    if (d.rmse > bound) {
      const auto stem = (testOutputDir() / ("client_compare_" + std::to_string(k))).string();
      renderer::writeImage(actual[k], stem + "_actual.png");
      renderer::writeImage(expected[k], stem + "_expected.png");
      renderer::writeImage(renderer::differenceImage(actual[k], expected[k]), stem + "_diff.png");
    }
  }
  // The comparison can tell the frames apart: each frame is at least twice as close to its own
  // offline frame as to any other camera's.
  for (std::size_t k = 0; k < actual.size(); ++k) {
    const double own = renderer::compareImages(actual[k], expected[k]).rmse;
    for (std::size_t j = 0; j < expected.size(); ++j) {
      if (j == k) continue;
      const double other = renderer::compareImages(actual[k], expected[j]).rmse;
      EXPECT_GT(other, 2.0 * own) << "path frame " << k << " against offline frame " << j;
    }
  }
}

TEST_F(ClientServer, ServerErrorEndsTheClientWithItsMessage) {
  std::ofstream(dir_->path() / "bad-camera.json")
      << R"({"commands": [{"type": "camera", "eye": [1, 1, 1], "target": [1, 1, 1]}]})";
  const auto r = runCommand(client() + " --url " + server_->url() + " --dataset flow --script " +
                            quoted(dir_->path() / "bad-camera.json") + " --out " + quoted(dir_->path() / "bad"));
  EXPECT_EQ(r.exitCode, 1) << r.output;
  EXPECT_NE(r.output.find("apbr-client: server error bad_value"), std::string::npos) << r.output;
}

TEST_F(ClientServer, UnknownDatasetEndsTheClientWithItsMessage) {
  std::ofstream(dir_->path() / "wait.json") << R"({"commands": [{"type": "wait", "seconds": 0.1}]})";
  const auto r = runCommand(client() + " --url " + server_->url() + " --dataset no-such --script " +
                            quoted(dir_->path() / "wait.json") + " --out " + quoted(dir_->path() / "none"));
  EXPECT_EQ(r.exitCode, 1) << r.output;
  EXPECT_NE(r.output.find("unknown_dataset"), std::string::npos) << r.output;
}

TEST(ClientTool, MalformedScriptIsAClearErrorBeforeConnecting) {
  TempDir dir;
  std::ofstream(dir / "bad.json") << R"({"commands": [{"type": "orbit", "frames": 4, "spin": true}]})";
  // Port 9 (discard) is never an apbr-server: the script must fail before any connection.
  const auto r = runCommand(std::string(APBR_TOOL_CLIENT) + " --url ws://127.0.0.1:9/ws --dataset x --script " +
                            quoted(dir / "bad.json") + " --out " + quoted(dir / "out"));
  EXPECT_EQ(r.exitCode, 1) << r.output;
  EXPECT_NE(r.output.find("bad.json: commands[0].spin: unknown key"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find("connect"), std::string::npos) << r.output;
}

TEST(ClientTool, UnreachableServerIsAClearError) {
  TempDir dir;
  std::ofstream(dir / "wait.json") << R"({"commands": [{"type": "wait", "seconds": 0.1}]})";
  const auto r = runCommand(std::string(APBR_TOOL_CLIENT) + " --url ws://127.0.0.1:9/ws --dataset x --script " +
                            quoted(dir / "wait.json") + " --out " + quoted(dir / "out") + " --connect-timeout 5");
  EXPECT_EQ(r.exitCode, 1) << r.output;
  EXPECT_NE(r.output.find("apbr-client: connect 127.0.0.1:9"), std::string::npos) << r.output;
}

TEST(LoadTool, MalformedScriptIsAClearError) {
  TempDir dir;
  std::ofstream(dir / "bad.json") << R"({"commands": [{"type": "zoom", "from": -1}]})";
  const auto r = runCommand(std::string(APBR_TOOL_LOAD) + " --url ws://127.0.0.1:9/ws --sessions 2 --duration 1 --script " +
                            quoted(dir / "bad.json"));
  EXPECT_EQ(r.exitCode, 1) << r.output;
  EXPECT_NE(r.output.find("bad.json: commands[0].from"), std::string::npos) << r.output;
}

} // namespace
} // namespace apbr::test
