// The client tools against a server that requires a token (server/README.md, "Security"):
// with --token (or APBR_AUTH_TOKEN) apbr-load's sessions render and its /metrics samples are
// read; without it every session is refused and the tool says why, naming the error.
#include "server_process.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <fstream>

namespace apbr::test {
namespace {

std::string quoted(const std::filesystem::path& p) { return "'" + p.string() + "'"; }

class ClientToken : public ::testing::Test {
protected:
  static constexpr const char* kToken = "tools-test-token-0123456789";

  static void SetUpTestSuite() {
    dir_ = std::make_unique<TempDir>();
    const auto roots = dir_->path() / "roots";
    std::filesystem::create_directories(roots);
    const auto r = runCommand(apbrTool() + " synth --out " + quoted(roots / "flow.zarr") + " --dims 48,24,24 --steps 1");
    ASSERT_EQ(r.exitCode, 0) << r.output;
    std::ofstream(dir_->path() / "token") << kToken << "\n";
    server_ = std::make_unique<ServerProcess>(
        APBR_TOOL_SERVER,
        std::vector<std::string>{"--port", "0", "--data-root", roots.string(), "--auth-token-file",
                                 (dir_->path() / "token").string(), "--log-level", "warn"},
        testOutputDir() / "token_test.server.log");
  }
  static void TearDownTestSuite() {
    server_.reset();
    dir_.reset();
  }

  static std::string load(const std::string& extra) {
    return std::string(APBR_TOOL_LOAD) + " --url " + server_->url() +
           " --dataset flow --sessions 2 --duration 3 --script " + quoted(std::filesystem::path(APBR_SOURCE_DIR) / "config/scripts/load-orbit.json") +
           " --json " + quoted(dir_->path() / "load.json") + " " + extra;
  }

  static inline std::unique_ptr<TempDir> dir_;
  static inline std::unique_ptr<ServerProcess> server_;
};

TEST_F(ClientToken, WithTheTokenSessionsRenderAndMetricsAreRead) {
  const auto r = runCommand(load(std::string("--token ") + kToken));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  const auto report = nlohmann::json::parse(std::ifstream(dir_->path() / "load.json"));
  const auto& total = report.at("total");
  EXPECT_GT(total.at("frames").get<double>(), 0.0) << report.dump(2);
  EXPECT_EQ(total.at("errors").get<double>(), 0.0) << report.dump(2);
  EXPECT_GT(report.at("metrics").at("samples").get<double>(), 0.0) << "/metrics answered the token";
  EXPECT_EQ(report.at("metrics").at("failures").get<double>(), 0.0) << report.at("metrics").dump(2);
}

TEST_F(ClientToken, TheTokenMayComeFromTheEnvironment) {
  const auto r = runCommand(std::string("APBR_AUTH_TOKEN=") + kToken + " " + load(""));
  EXPECT_EQ(r.exitCode, 0) << r.output;
}

TEST_F(ClientToken, WithoutItTheToolFailsAndSaysWhy) {
  const auto r = runCommand("env -u APBR_AUTH_TOKEN " + load(""));
  EXPECT_NE(r.exitCode, 0) << r.output;
  EXPECT_NE(r.output.find("unauthorized"), std::string::npos) << r.output;
  EXPECT_EQ(r.output.find(kToken), std::string::npos) << "the token is never printed";
}

} // namespace
} // namespace apbr::test
