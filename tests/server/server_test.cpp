// The server over real sockets on loopback: HTTP endpoints, the static file guard, metrics, bad
// and refused messages, admission and the session limits, and the configuration (protocol/README.md
// sections 4, 7, 10). Frames: server_frames_test.cpp; histograms, playback, scripts and budgets:
// server_sessions_test.cpp. Each ServerFixture case runs on the CPU back end and on GL.
#include "server_fixture.hpp"

namespace {

using namespace apbr::test; // the harness and the fixture: ServerFixture, WsClient, decode, ...

TEST_P(ServerFixture, HealthzAnswersOk) {
  const auto res = httpGet(port(), "/healthz");
  EXPECT_EQ(res.status, 200);
  EXPECT_EQ(res.body, "ok\n");
}

TEST_P(ServerFixture, DatasetsListsTheStoreByFolderName) {
  const auto res = httpGet(port(), "/api/datasets");
  ASSERT_EQ(res.status, 200);
  EXPECT_EQ(res.contentType, "application/json");
  const auto j = nlohmann::json::parse(res.body);
  ASSERT_EQ(j.at("list").size(), 2u);
  std::map<std::string, nlohmann::json> byName;
  for (const auto& d : j["list"]) byName[d.at("name")] = d;
  ASSERT_EQ(byName.count("tiny"), 1u);
  EXPECT_EQ(byName["tiny"].at("dims"), nlohmann::json({48, 24, 24}));
  EXPECT_EQ(byName["steps"].at("steps"), 4);
}

TEST_P(ServerFixture, ServesIndexWithItsMimeType) {
  const auto res = httpGet(port(), "/");
  ASSERT_EQ(res.status, 200);
  EXPECT_EQ(res.contentType, "text/html; charset=utf-8");
  EXPECT_NE(res.body.find("<title>test</title>"), std::string::npos);
  EXPECT_EQ(httpGet(port(), "/missing.js").status, 404);
}

TEST_P(ServerFixture, StaticServerRefusesDotDot) {
  for (const char* target : {"/../secret.txt", "/a/../../secret.txt", "/%2e%2e/secret.txt", "/..%2fsecret.txt"}) {
    const auto res = httpGet(port(), target);
    EXPECT_EQ(res.status, 400) << target;
    EXPECT_EQ(res.body.find("secret\n"), std::string::npos) << target;
  }
}

TEST_P(ServerFixture, StaticServerRefusesAbsolutePath) {
  const std::string secret = (*dir_ / "secret.txt").string();
  for (const std::string& target : {"/" + secret, "/%2F" + secret.substr(1), std::string("//etc/passwd")}) {
    const auto res = httpGet(port(), target);
    EXPECT_EQ(res.status, 400) << target;
    EXPECT_EQ(res.body.find("secret\n"), std::string::npos) << target;
  }
}

TEST_P(ServerFixture, StaticServerRefusesSymlinkOutOfRoot) {
  std::error_code ec;
  // The suite's folder is shared by both back ends' instances: the first one's link is still there.
  const auto link = *dir_ / "static" / "link.txt";
  std::filesystem::remove(link, ec);
  std::filesystem::create_symlink(*dir_ / "secret.txt", link, ec);
  if (ec) GTEST_SKIP() << "cannot create a symlink: " << ec.message();
  const auto res = httpGet(port(), "/link.txt");
  EXPECT_EQ(res.status, 403);
}

TEST_P(ServerFixture, MetricsAreInPrometheusTextFormat) {
  const auto res = httpGet(port(), "/metrics");
  ASSERT_EQ(res.status, 200);
  for (const char* name : {"apbr_sessions ", "apbr_frames_sent_total ", "apbr_bytes_sent_total ", "apbr_errors_total ",
                           "apbr_render_seconds_count ", "apbr_gpu_budget_used_bytes "})
    EXPECT_NE(res.body.find(std::string("\n") + name), std::string::npos) << name;
}

TEST_P(ServerFixture, StatsAndMetricsNameTheBackEnd) {
  WsClient client(port());
  startSession(client);
  client.send(kCamera);
  ASSERT_TRUE(client.readFrame()); // the back end is known once a frame is rendered
  client.send(R"({"type":"stats_request","id":"s"})");
  const auto stats = client.readText("stats");
  ASSERT_TRUE(stats);
  const std::string expected = gl() ? "gl" : "cpu";
  EXPECT_EQ(stats->at("backend"), expected);
  const auto res = httpGet(port(), "/metrics");
  ASSERT_EQ(res.status, 200);
  EXPECT_EQ(metric(res.body, "apbr_render_backend{backend=\"" + expected + "\"}"), 1.0) << res.body;
  EXPECT_EQ(metric(res.body, std::string("apbr_render_backend{backend=\"") + (gl() ? "cpu" : "gl") + "\"}"), 0.0);
}

TEST_P(ServerFixture, BadMessagesGetErrorsAndTheSessionGoesOn) {
  WsClient client(port());
  startSession(client);
  auto first = client.readFrame();
  ASSERT_TRUE(first);
  client.send(R"({"type":"ack","frame":)" + std::to_string(decode(*first).header.frame) + "}");
  const std::pair<std::string, std::string> cases[] = {
      {"{not json", "bad_json"},
      {R"({"type":"teleport","id":7})", "unknown_type"},
      {R"({"type":"camera","id":8,"eye":[1,2,3],"target":[0,0,0],"zoom":2})", "unknown_field"},
      {R"({"type":"camera","id":9,"eye":[1,1,1],"target":[1,1,1]})", "bad_value"},
      {R"({"type":"hello","id":10,"protocol":1,"viewport":{"width":8,"height":8}})", "duplicate_hello"},
      {R"({"type":"ack","id":11,"frame":99})", "out_of_range"},
  };
  for (const auto& [text, code] : cases) {
    client.send(text);
    const auto error = client.readText("error");
    ASSERT_TRUE(error) << text;
    EXPECT_EQ(error->at("code"), code) << text;
    EXPECT_EQ(error->at("fatal"), false) << text;
  }
  // readText skipped the open's refinement frames without acknowledging them: ack them all,
  // or flow control holds the next frame back (README 8).
  client.send(R"({"type":"stats_request","id":"s"})");
  const auto stats = client.readText("stats");
  ASSERT_TRUE(stats);
  if (stats->at("frames_sent").get<std::int64_t>() > 0)
    client.send(R"({"type":"ack","frame":)" + stats->at("frames_sent").dump() + "}");
  client.send(kCamera);
  // The open's refinement frames come first; a client acks every frame it draws.
  const auto image = readFramesUntil(client, [](const DecodedImage& f) { return isRequest(f.header.requestId, std::string("cam")); });
  ASSERT_TRUE(image);
  EXPECT_FALSE(blank(*image));
}

TEST_P(ServerFixture, ErrorRepliesCarryTheRequestId) {
  WsClient client(port());
  client.send(R"({"type":"open","id":"before-hello","dataset":"tiny"})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "hello_required");
  EXPECT_EQ(error->at("request_id"), "before-hello");
}

TEST_P(ServerFixture, UnknownDatasetIsReported) {
  WsClient client(port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  client.send(R"({"type":"open","id":5,"dataset":"nonexistent"})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "unknown_dataset");
  EXPECT_EQ(error->at("request_id"), 5);
  client.send(R"({"type":"ping","id":6})"); // the session goes on
  EXPECT_TRUE(client.readText("pong"));
}

TEST_P(ServerFixture, VersionMismatchIsFatal) {
  WsClient client(port());
  client.send(R"({"type":"hello","id":1,"protocol":2,"viewport":{"width":8,"height":8}})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "version_mismatch");
  EXPECT_EQ(error->at("fatal"), true);
  EXPECT_FALSE(client.read()); // the server closed the connection
  EXPECT_EQ(client.closeReason().code, 1008);
  EXPECT_EQ(std::string(client.closeReason().reason.data(), client.closeReason().reason.size()), "version_mismatch");
}

TEST_P(ServerFixture, OversizedMessageIsTooLargeThenClosed) {
  WsClient client(port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  (void)client.trySend(R"({"type":"ping","id":"x","pad":")" + std::string(std::size_t{1} << 20, 'a') + "\"}");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "too_large");
  EXPECT_EQ(error->at("fatal"), true);
  EXPECT_FALSE(client.read());
  EXPECT_EQ(client.closeReason().code, 1009);
}

TEST_P(ServerFixture, MessagesOverTheRateLimitAreDropped) {
  WsClient client(port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  const int limit = static_cast<int>(apbr::protocol::Limits{}.maxMessagesPerSecond);
  for (int i = 0; i < limit + 10; ++i) client.send(R"({"type":"ping"})");
  // The hello counts too: at most limit - 1 pongs, then one rate_limited error.
  int pongs = 0;
  std::optional<nlohmann::json> error;
  for (int i = 0; i < limit + 10 && !error; ++i) {
    const auto message = client.read();
    ASSERT_TRUE(message);
    auto j = nlohmann::json::parse(message->data);
    if (j.at("type") == "pong") ++pongs;
    else if (j.at("type") == "error") error = j;
  }
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "rate_limited");
  EXPECT_LE(pongs, limit - 1);
}

TEST_P(ServerFixture, SessionBeyondMaxSessionsIsRefused) {
  auto server = smallServer(*dir_ / "data", 1, 600.0);
  WsClient first(server->port());
  first.send(kHello);
  ASSERT_TRUE(first.readText("welcome"));
  WsClient second(server->port());
  second.send(kHello);
  const auto error = second.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "server_full");
  EXPECT_EQ(error->at("fatal"), true);
  EXPECT_EQ(server->sessionCount(), 1);
}

TEST_P(ServerFixture, IdleSessionIsClosed) {
  auto server = smallServer(*dir_ / "data", 4, 0.2);
  WsClient client(server->port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  const auto warning = client.readText("error");
  ASSERT_TRUE(warning);
  EXPECT_EQ(warning->at("code"), "idle_timeout");
  EXPECT_EQ(warning->at("fatal"), false);
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "idle_timeout");
  EXPECT_EQ(error->at("fatal"), true);
  EXPECT_FALSE(client.read());
  EXPECT_EQ(client.closeReason().code, 1000);
}

TEST(ServerConfig, UnknownKeyIsAnError) {
  apbr::server::ServerConfig config;
  EXPECT_THROW(apbr::server::applyConfigJson(nlohmann::json{{"prot", 80}}, ".", config), apbr::server::ConfigError);
  EXPECT_THROW(apbr::server::applyConfigJson(nlohmann::json{{"port", "80"}}, ".", config), apbr::server::ConfigError);
  apbr::server::applyConfigJson(nlohmann::json{{"port", 0}, {"data_roots", {"d"}}}, "/base", config);
  EXPECT_EQ(config.port, 0);
  ASSERT_EQ(config.dataRoots.size(), 1u);
  EXPECT_EQ(config.dataRoots[0], std::filesystem::path("/base/d"));
}

TEST(ServerConfig, BackendAndGpuAreCheckedWithAClearError) {
  for (const auto& [key, value, message] :
       {std::tuple{"backend", "vulkan", "backend must be one of auto, gpu, cpu (got 'vulkan')"},
        std::tuple{"gpu", "llvmpipe", "gpu must be one of any, hardware, software (got 'llvmpipe')"}}) {
    apbr::server::ServerConfig config;
    apbr::server::applyConfigJson(nlohmann::json{{key, value}}, ".", config);
    try {
      config.validate();
      ADD_FAILURE() << key << " '" << value << "' was accepted";
    } catch (const apbr::server::ConfigError& e) {
      EXPECT_NE(std::string(e.what()).find(message), std::string::npos) << e.what();
    }
  }
  apbr::server::ServerConfig config;
  apbr::server::applyConfigJson(nlohmann::json{{"backend", "cpu"}, {"gpu", "software"}}, ".", config);
  EXPECT_NO_THROW(config.validate());
  EXPECT_EQ(config.backend, "cpu");
  EXPECT_EQ(apbr::server::ServerConfig{}.backend, "auto") << "auto is the default";
}

TEST(ServerConfig, ShippedConfigLoads) {
  apbr::server::ServerConfig config;
  apbr::server::applyConfigFile(apbr::test::sourceDir() / "config" / "server.json", config);
  EXPECT_NO_THROW(config.validate());
}
INSTANTIATE_TEST_SUITE_P(Backends, ServerFixture, ::testing::Values(kCpuBackend, kGlSoftwareBackend),
                         [](const ::testing::TestParamInfo<ServerBackend>& param) { return std::string(param.param.name); });


} // namespace
