// The server's access controls and limits over real sockets (server/README.md "Security",
// protocol/README.md sections 4, 10, 11): the token on /ws, /api/* and /metrics, the origin
// allow-list, sessions per client address, the refusal counters, the data roots against
// symlinks, the configuration keys, and TLS.
#include "server_harness.hpp"
#include "test_support.hpp"

#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/limits.hpp"
#include "apbr/server/config.hpp"
#include "apbr/server/server.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <cstdlib>
#include <fstream>
#include <functional>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <thread>

namespace {

using namespace apbr::test;

// RFC 6455 section 7.4.1: the close code the server sends with a fatal refusal.
constexpr int kPolicyViolation = 1008;

const std::string kToken = "0123456789abcdef-test-token";

/// Test servers share one folder of data and static files; each test starts the server it needs
/// (they start in milliseconds) so that every limit is set where it is tested.
class Security : public ::testing::Test {
protected:
  static void SetUpTestSuite() {
    dir_ = new TempDir();
    std::filesystem::create_directories(*dir_ / "data");
    std::filesystem::create_directories(*dir_ / "static");
    writeTestStore(*dir_ / "data" / "tiny.zarr", {32, 16, 16}, 1);
    std::ofstream(*dir_ / "static" / "index.html") << "<!doctype html><title>test</title>\n";
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }

  static apbr::server::ServerConfig baseConfig() {
    apbr::server::ServerConfig config;
    config.port = 0;
    config.dataRoots = {*dir_ / "data"};
    config.staticRoot = *dir_ / "static";
    config.gpuBudgetMb = 256;
    config.sessionBudgetMb = 64;
    config.maxSessionsPerAddress = 64; // the tests of the limit set their own
    config.logLevel = "warn";
    return config;
  }

  static std::unique_ptr<apbr::server::Server> startServer(const std::function<void(apbr::server::ServerConfig&)>& change = {}) {
    auto config = baseConfig();
    if (change) change(config);
    auto server = std::make_unique<apbr::server::Server>(config);
    server->start(2);
    return server;
  }

  static TempDir* dir_;
};
TempDir* Security::dir_ = nullptr;

std::string bearer(const std::string& token) { return "Bearer " + token; }

double refusals(unsigned short port, const std::string& reason, const Headers& headers = {}) {
  return metric(httpGet(port, "/metrics", headers).body, "apbr_refusals_total{reason=\"" + reason + "\"}");
}

/// A session refused at the upgrade: the one error, then close code 1008 with the code as reason.
template <typename Client>
void expectRefusedWith(Client& client, const std::string& code) {
  const auto first = client.read();
  ASSERT_TRUE(first) << "no message before the close";
  ASSERT_FALSE(first->binary);
  const auto error = nlohmann::json::parse(first->data);
  EXPECT_EQ(error.at("type"), "error");
  EXPECT_EQ(error.at("code"), code);
  EXPECT_EQ(error.at("fatal"), true);
  EXPECT_TRUE(error.at("request_id").is_null());
  EXPECT_FALSE(client.read());
  EXPECT_TRUE(client.closedByServer()) << client.lastError().message();
  EXPECT_EQ(client.closeReason().code, kPolicyViolation);
  EXPECT_EQ(std::string(client.closeReason().reason.c_str()), code);
}

/// Reads frames, acknowledging each so that flow control never stalls the session, until one
/// whose header satisfies `done` (nothing after 64 frames or on a timeout).
std::optional<apbr::protocol::FrameHeader> readFramesUntil(WsClient& client,
                                                           const std::function<bool(const apbr::protocol::FrameHeader&)>& done) {
  for (int i = 0; i < 64; ++i) {
    const auto frame = client.readFrame();
    if (!frame) return std::nullopt;
    const auto header =
        apbr::protocol::decodeFrame(std::span(reinterpret_cast<const std::byte*>(frame->data()), frame->size())).header;
    client.send(R"({"type":"ack","frame":)" + std::to_string(header.frame) + "}");
    if (done(header)) return header;
  }
  return std::nullopt;
}

/// Polls `value` until it reaches `expected` or kReplyTimeout passes (the server counts some
/// refusals on its own threads after the client has seen the effect).
double waitFor(const std::function<double()>& value, double expected) {
  const auto deadline = std::chrono::steady_clock::now() + kReplyTimeout;
  double v = value();
  while (v < expected && std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(20ms);
    v = value();
  }
  return v;
}

// ----- the token

TEST_F(Security, HealthzAndStaticFilesNeedNoToken) {
  auto server = startServer([](auto& c) { c.authToken = kToken; });
  EXPECT_EQ(httpGet(server->port(), "/healthz").status, 200);
  const auto page = httpGet(server->port(), "/");
  EXPECT_EQ(page.status, 200);
  EXPECT_NE(page.body.find("<title>test</title>"), std::string::npos);
}

TEST_F(Security, ApiAndMetricsRefuseAMissingOrWrongTokenAndTakeTheRightOne) {
  auto server = startServer([](auto& c) { c.authToken = kToken; });
  const auto port = server->port();
  for (const std::string endpoint : {"/api/datasets", "/metrics"}) {
    const auto none = httpGet(port, endpoint);
    EXPECT_EQ(none.status, 401) << endpoint;
    EXPECT_NE(none.body.find("a token is required"), std::string::npos) << none.body;
    EXPECT_EQ(none.headers.at("WWW-Authenticate"), "Bearer realm=\"apbr\"");
    const auto wrong = httpGet(port, endpoint, {{"Authorization", bearer(kToken + "x")}});
    EXPECT_EQ(wrong.status, 401) << endpoint;
    EXPECT_NE(wrong.body.find("not the server's"), std::string::npos) << wrong.body;
    EXPECT_EQ(httpGet(port, endpoint + "?token=" + kToken.substr(1)).status, 401) << endpoint;
    EXPECT_EQ(httpGet(port, endpoint, {{"Authorization", bearer(kToken)}}).status, 200) << endpoint;
    EXPECT_EQ(httpGet(port, endpoint, {{"Authorization", "bearer " + kToken}}).status, 200) << endpoint;
    EXPECT_EQ(httpGet(port, endpoint + "?token=" + kToken).status, 200) << endpoint;
    EXPECT_EQ(httpGet(port, endpoint + "?x=1&token=" + kToken).status, 200) << endpoint;
  }
  const auto datasets = httpGet(port, "/api/datasets", {{"Authorization", bearer(kToken)}});
  EXPECT_NE(datasets.body.find("\"tiny\""), std::string::npos);
  // 2 endpoints x 3 refusals.
  EXPECT_EQ(refusals(port, "unauthorized", {{"Authorization", bearer(kToken)}}), 6.0);
}

TEST_F(Security, WebSocketWithoutTheRightTokenIsRefusedWithUnauthorized) {
  auto server = startServer([](auto& c) { c.authToken = kToken; });
  {
    WsClient none(server->port());
    expectRefusedWith(none, "unauthorized");
  }
  {
    WsClient wrong(server->port(), "/ws?token=not-the-token-at-all");
    expectRefusedWith(wrong, "unauthorized");
  }
  {
    WsClient wrongHeader(server->port(), "/ws", {{"Authorization", bearer("0123456789abcdef-test-tokem")}});
    expectRefusedWith(wrongHeader, "unauthorized");
  }
  EXPECT_EQ(waitFor([&] { return refusals(server->port(), "unauthorized", {{"Authorization", bearer(kToken)}}); }, 3.0), 3.0);
  EXPECT_EQ(server->sessionCount(), 0);
}

TEST_F(Security, WebSocketWithTheTokenInTheHeaderOrTheQueryStarts) {
  auto server = startServer([](auto& c) { c.authToken = kToken; });
  WsClient header(server->port(), "/ws", {{"Authorization", bearer(kToken)}});
  header.send(kHello);
  EXPECT_TRUE(header.readText("welcome"));
  WsClient query(server->port(), "/ws?token=" + kToken);
  query.send(kHello);
  EXPECT_TRUE(query.readText("welcome"));
  EXPECT_EQ(server->sessionCount(), 2);
}

TEST_F(Security, WithoutATokenConfiguredNothingIsAsked) {
  auto server = startServer();
  EXPECT_EQ(httpGet(server->port(), "/api/datasets").status, 200);
  EXPECT_EQ(httpGet(server->port(), "/metrics").status, 200);
  WsClient client(server->port());
  client.send(kHello);
  EXPECT_TRUE(client.readText("welcome"));
}

// ----- origins

TEST_F(Security, ByDefaultOnlyTheServersOwnOriginAndToolsMayConnect) {
  auto server = startServer();
  const auto port = server->port();
  const std::string own = "http://127.0.0.1:" + std::to_string(port); // the handshake's Host
  {
    WsClient tool(port); // no Origin header
    tool.send(kHello);
    EXPECT_TRUE(tool.readText("welcome"));
  }
  {
    WsClient page(port, "/ws", {{"Origin", own}});
    page.send(kHello);
    EXPECT_TRUE(page.readText("welcome"));
  }
  for (const std::string origin : {"https://evil.example", "http://127.0.0.1:1", "null", "http://127.0.0.1.evil.example"}) {
    WsClient other(port, "/ws", {{"Origin", origin}});
    expectRefusedWith(other, "origin_not_allowed");
  }
  const auto api = httpGet(port, "/api/datasets", {{"Origin", "https://evil.example"}});
  EXPECT_EQ(api.status, 403);
  EXPECT_NE(api.body.find("origin 'https://evil.example' is not allowed"), std::string::npos) << api.body;
  EXPECT_EQ(httpGet(port, "/api/datasets", {{"Origin", own}}).status, 200);
  EXPECT_EQ(waitFor([&] { return refusals(port, "origin"); }, 5.0), 5.0);
}

TEST_F(Security, AllowedOriginsAdmitExactlyThoseListed) {
  auto server = startServer([](auto& c) { c.allowedOrigins = {"https://viz.example.org"}; });
  const auto port = server->port();
  {
    WsClient listed(port, "/ws", {{"Origin", "https://viz.example.org"}});
    listed.send(kHello);
    EXPECT_TRUE(listed.readText("welcome"));
  }
  for (const std::string origin : {"https://viz.example.org:8443", "http://viz.example.org", "https://example.org"}) {
    WsClient other(port, "/ws", {{"Origin", origin}});
    expectRefusedWith(other, "origin_not_allowed");
  }
}

TEST_F(Security, AStarAllowsAnyOrigin) {
  auto server = startServer([](auto& c) { c.allowedOrigins = {"*"}; });
  WsClient any(server->port(), "/ws", {{"Origin", "https://anywhere.example"}});
  any.send(kHello);
  EXPECT_TRUE(any.readText("welcome"));
}

// ----- sessions per client address

TEST_F(Security, SessionBeyondTheAddressLimitIsRefusedAndTheOthersKeepRendering) {
  REQUIRE_GPU();
  auto server = startServer([](auto& c) { c.maxSessionsPerAddress = 2; });
  const auto port = server->port();
  WsClient a(port), b(port);
  startSession(a);
  startSession(b);
  ASSERT_TRUE(a.readFrame());
  ASSERT_TRUE(b.readFrame());
  {
    WsClient third(port);
    const auto first = third.read();
    ASSERT_TRUE(first);
    const auto error = nlohmann::json::parse(first->data);
    EXPECT_EQ(error.at("code"), "server_full");
    EXPECT_NE(error.at("message").get<std::string>().find("max_sessions_per_address"), std::string::npos);
    EXPECT_FALSE(third.read());
    EXPECT_EQ(third.closeReason().code, kPolicyViolation);
  }
  EXPECT_EQ(refusals(port, "address_limit"), 1.0);
  EXPECT_EQ(refusals(port, "server_full"), 0.0); // the server itself is not full
  // The admitted two go on: a new camera brings each a frame that shows it.
  for (WsClient* client : {&a, &b}) {
    client->send(R"({"type":"camera","id":"after","eye":[30,-40,25],"target":[16,8,8],"up":[0,0,1]})");
    EXPECT_TRUE(readFramesUntil(*client, [](const apbr::protocol::FrameHeader& header) {
      return header.requestId && *header.requestId == apbr::protocol::RequestId::value_type(std::string("after"));
    }));
  }
  // A place freed is a place again (the count follows the sessions, bounded wait for the close).
  b.drop();
  const auto deadline = std::chrono::steady_clock::now() + kReplyTimeout;
  while (server->sessionCount() > 1 && std::chrono::steady_clock::now() < deadline) std::this_thread::sleep_for(20ms);
  WsClient again(port);
  again.send(kHello);
  EXPECT_TRUE(again.readText("welcome"));
}

TEST_F(Security, ForwardedForCountsOnlyWhenTrusted) {
  {
    auto server = startServer([](auto& c) {
      c.maxSessionsPerAddress = 1;
      c.trustForwardedFor = true;
    });
    WsClient one(server->port(), "/ws", {{"X-Forwarded-For", "10.0.0.1"}});
    WsClient two(server->port(), "/ws", {{"X-Forwarded-For", "10.0.0.2, 127.0.0.1"}});
    for (WsClient* client : {&one, &two}) {
      client->send(kHello);
      EXPECT_TRUE(client->readText("welcome"));
    }
    WsClient again(server->port(), "/ws", {{"X-Forwarded-For", "10.0.0.1, 10.9.9.9"}});
    expectRefusedWith(again, "server_full");
  }
  {
    auto server = startServer([](auto& c) { c.maxSessionsPerAddress = 1; }); // the peer address counts
    WsClient one(server->port(), "/ws", {{"X-Forwarded-For", "10.0.0.1"}});
    one.send(kHello);
    EXPECT_TRUE(one.readText("welcome"));
    WsClient forged(server->port(), "/ws", {{"X-Forwarded-For", "10.0.0.2"}});
    expectRefusedWith(forged, "server_full");
  }
}

// ----- message limits and their counters

TEST_F(Security, MessagesOverTheRateAreRefusedAndCounted) {
  auto server = startServer([](auto& c) { c.maxMessagesPerSecond = 1; });
  const auto port = server->port();
  WsClient client(port);
  client.send(kHello); // the one message of this second
  ASSERT_TRUE(client.readText("welcome"));
  constexpr int kPings = 10;
  for (int i = 0; i < kPings; ++i) client.send(R"({"type":"ping"})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "rate_limited");
  EXPECT_NE(error->at("message").get<std::string>().find("over 1 messages a second"), std::string::npos);
  client.drop();
  // Every dropped message counts, not only the one reported; a ping may pass if the server
  // reaches it over a second after the hello, so the count is bounded, not fixed.
  const double dropped = waitFor([&] { return refusals(port, "rate_limited"); }, double(kPings));
  EXPECT_GE(dropped, 1.0);
  EXPECT_LE(dropped, double(kPings));
}

TEST_F(Security, OversizedMessagesAreCounted) {
  auto server = startServer([](auto& c) { c.maxMessageBytes = 1024; });
  const auto port = server->port();
  for (const std::size_t pad : {std::size_t{1500}, std::size_t{1} << 20}) {
    // Any size over the limit: the error from the frame header, then close 1009.
    WsClient client(port);
    client.send(kHello);
    ASSERT_TRUE(client.readText("welcome"));
    // The write itself may fail: the server can close before the client has written it all.
    (void)client.trySend(R"({"type":"ping","pad":")" + std::string(pad, 'a') + "\"}");
    const auto error = client.readText("error");
    ASSERT_TRUE(error) << pad;
    EXPECT_EQ(error->at("code"), "too_large");
    EXPECT_EQ(error->at("fatal"), true);
    EXPECT_FALSE(client.read());
    EXPECT_EQ(client.closeReason().code, 1009);
  }
  EXPECT_EQ(waitFor([&] { return refusals(port, "too_large"); }, 2.0), 2.0);
  EXPECT_EQ(httpGet(port, "/healthz").status, 200);
}

TEST_F(Security, FramesNeverExceedTheConfiguredImageSize) {
  REQUIRE_GPU();
  auto server = startServer([](auto& c) { c.maxImageSize = 40; });
  WsClient client(server->port());
  // README 5.1: a larger viewport is scaled down to the limit with its aspect kept.
  client.send(R"({"type":"hello","protocol":1,"viewport":{"width":200,"height":100}})");
  const auto welcome = client.readText("welcome");
  ASSERT_TRUE(welcome);
  EXPECT_EQ(welcome->at("limits").at("max_image_size"), 40);
  client.send(R"({"type":"render","target_quality":{"ensembles":4}})");
  client.send(kOpen);
  ASSERT_TRUE(client.readText("opened"));
  const auto still = readFramesUntil(client, [](const apbr::protocol::FrameHeader& header) {
    EXPECT_LE(header.width, 40);
    EXPECT_LE(header.height, 40);
    return header.still;
  });
  ASSERT_TRUE(still);
  EXPECT_EQ(still->width, 40); // the full size: 200 x 100 scaled to fit 40
  EXPECT_EQ(still->height, 20);
  // Beyond the protocol's own bound a viewport is an error, and the session goes on.
  client.send(R"({"type":"resize","id":"big","viewport":{"width":20000,"height":100}})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "out_of_range");
  EXPECT_NE(error->at("message").get<std::string>().find("resize.viewport.width"), std::string::npos);
  client.send(R"({"type":"ping","id":3})");
  EXPECT_TRUE(client.readText("pong"));
}

// ----- data roots

TEST_F(Security, AStoreLinkedFromOutsideTheRootsIsNotServed) {
  TempDir outside;
  writeTestStore(outside / "elsewhere.zarr", {16, 16, 16}, 1);
  TempDir root;
  std::error_code ec;
  std::filesystem::create_directory_symlink(outside / "elsewhere.zarr", root / "escaped.zarr", ec);
  if (ec) GTEST_SKIP() << "cannot create a symlink: " << ec.message();
  // A link to a store inside another configured root is no escape.
  std::filesystem::create_directory_symlink(*dir_ / "data" / "tiny.zarr", root / "inside.zarr", ec);
  ASSERT_FALSE(ec) << ec.message();
  auto server = startServer([&](auto& c) { c.dataRoots = {root.path(), *dir_ / "data"}; });
  const auto body = httpGet(server->port(), "/api/datasets").body;
  EXPECT_EQ(body.find("escaped"), std::string::npos) << body;
  EXPECT_NE(body.find("\"inside\""), std::string::npos) << body;
  WsClient client(server->port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  client.send(R"({"type":"open","id":"o","dataset":"escaped"})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "unknown_dataset");
}

// ----- TLS

/// A throw-away self-signed certificate for 127.0.0.1 (P-256: made in milliseconds), written
/// by the openssl command; nothing when the command is absent.
std::optional<std::pair<std::filesystem::path, std::filesystem::path>> selfSignedCertificate(const TempDir& dir) {
  if (runCommand("command -v openssl").exitCode != 0) return std::nullopt;
  const auto cert = dir / "cert.pem", key = dir / "key.pem";
  const auto made = runCommand("openssl req -x509 -newkey ec -pkeyopt ec_paramgen_curve:prime256v1 -nodes -days 1 "
                               "-subj /CN=127.0.0.1 -addext subjectAltName=IP:127.0.0.1 -keyout '" + key.string() +
                               "' -out '" + cert.string() + "'");
  EXPECT_EQ(made.exitCode, 0) << made.output;
  if (made.exitCode != 0) return std::nullopt;
  return std::pair{cert, key};
}

/// A client context that trusts exactly the test's certificate.
std::unique_ptr<TlsClientContext> clientContext(const std::filesystem::path& cert) {
  return std::make_unique<TlsClientContext>(cert);
}

#define REQUIRE_CERTIFICATE(dir, certificate)                                      \
  const auto certificate = selfSignedCertificate(dir);                             \
  APBR_REQUIRE_RESOURCE(certificate.has_value(), "no openssl command to make a test certificate")

TEST_F(Security, TlsServesHttpsAndTheSameChecks) {
  TempDir dir;
  REQUIRE_CERTIFICATE(dir, certificate);
  auto server = startServer([&](auto& c) {
    c.tlsCertFile = certificate->first;
    c.tlsKeyFile = certificate->second;
    c.authToken = kToken;
  });
  const auto context = clientContext(certificate->first);
  const auto health = httpsGet(server->port(), *context, "/healthz");
  EXPECT_EQ(health.status, 200);
  EXPECT_EQ(health.body, "ok\n");
  EXPECT_EQ(httpsGet(server->port(), *context, "/api/datasets").status, 401);
  EXPECT_EQ(httpsGet(server->port(), *context, "/api/datasets", {{"Authorization", bearer(kToken)}}).status, 200);
  WsClient refused(server->port(), *context);
  expectRefusedWith(refused, "unauthorized");
}

TEST_F(Security, WssSessionGetsFrames) {
  REQUIRE_GPU();
  TempDir dir;
  REQUIRE_CERTIFICATE(dir, certificate);
  auto server = startServer([&](auto& c) {
    c.tlsCertFile = certificate->first;
    c.tlsKeyFile = certificate->second;
  });
  const auto context = clientContext(certificate->first);
  WsClient client(server->port(), *context);
  startSession(client);
  const auto frame = client.readFrame();
  ASSERT_TRUE(frame);
  EXPECT_GT(frame->size(), 100u);
}

TEST_F(Security, PlainHttpToTheTlsPortFailsAndTheServerGoesOn) {
  TempDir dir;
  REQUIRE_CERTIFICATE(dir, certificate);
  auto server = startServer([&](auto& c) {
    c.tlsCertFile = certificate->first;
    c.tlsKeyFile = certificate->second;
  });
  const auto context = clientContext(certificate->first);
  const auto plain = httpGet(server->port(), "/healthz");
  EXPECT_EQ(plain.status, 0) << "a plain reply from the TLS port: " << plain.body;
  EXPECT_EQ(httpsGet(server->port(), *context, "/healthz").status, 200);
  const double failed = waitFor([&] { return metric(httpsGet(server->port(), *context, "/metrics").body,
                                                    "apbr_refusals_total{reason=\"tls_handshake\"}"); }, 1.0);
  EXPECT_EQ(failed, 1.0);
}

TEST_F(Security, UnreadableCertificateIsAConfigError) {
  TempDir dir;
  std::ofstream(dir / "cert.pem") << "not a certificate\n";
  std::ofstream(dir / "key.pem") << "not a key\n";
  auto config = baseConfig();
  config.tlsCertFile = dir / "cert.pem";
  config.tlsKeyFile = dir / "key.pem";
  try {
    apbr::server::Server server(config);
    FAIL() << "a server started with a broken certificate";
  } catch (const apbr::server::ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("tls_cert_file"), std::string::npos) << e.what();
  }
}

// ----- configuration

TEST(SecurityConfig, NewKeysReadFromJson) {
  apbr::server::ServerConfig config;
  apbr::server::applyConfigJson(nlohmann::json{{"auth_token_file", "token.txt"},
                                               {"allowed_origins", {"https://viz.example.org"}},
                                               {"max_messages_per_second", 30},
                                               {"max_image_size", 2048},
                                               {"max_sessions_per_address", 64},
                                               {"trust_forwarded_for", true},
                                               {"tls_cert_file", "cert.pem"},
                                               {"tls_key_file", "/abs/key.pem"}},
                                "/etc/apbr", config);
  EXPECT_EQ(config.authTokenFile, std::filesystem::path("/etc/apbr/token.txt"));
  EXPECT_EQ(config.allowedOrigins, std::vector<std::string>{"https://viz.example.org"});
  EXPECT_EQ(config.maxMessagesPerSecond, 30);
  EXPECT_EQ(config.maxImageSize, 2048);
  EXPECT_EQ(config.maxSessionsPerAddress, 64);
  EXPECT_TRUE(config.trustForwardedFor);
  EXPECT_EQ(config.tlsCertFile, std::filesystem::path("/etc/apbr/cert.pem"));
  EXPECT_EQ(config.tlsKeyFile, std::filesystem::path("/abs/key.pem"));
  EXPECT_NO_THROW(config.validate());
  EXPECT_THROW(apbr::server::applyConfigJson(nlohmann::json{{"trust_forwarded_for", 1}}, ".", config),
               apbr::server::ConfigError);
  EXPECT_THROW(apbr::server::applyConfigJson(nlohmann::json{{"allowed_origins", "https://a.example"}}, ".", config),
               apbr::server::ConfigError);
}

TEST(SecurityConfig, ValuesOutOfRangeAreErrors) {
  const auto invalid = [](const std::function<void(apbr::server::ServerConfig&)>& change) {
    apbr::server::ServerConfig config;
    change(config);
    EXPECT_THROW(config.validate(), apbr::server::ConfigError);
  };
  invalid([](auto& c) { c.maxSessionsPerAddress = -1; });
  invalid([](auto& c) { c.helloTimeoutSeconds = 0.0; });
  invalid([](auto& c) { c.maxMessagesPerSecond = 0; });
  invalid([](auto& c) { c.maxImageSize = 16385; });
  invalid([](auto& c) { c.tlsCertFile = "cert.pem"; });
  invalid([](auto& c) { c.tlsKeyFile = "key.pem"; });
  invalid([](auto& c) { c.allowedOrigins = {"viz.example.org"}; });
  invalid([](auto& c) { c.allowedOrigins = {"https://viz.example.org/"}; });
  invalid([](auto& c) { c.authToken = "short"; });
}

/// APBR_AUTH_TOKEN set for one test, restored after it.
class TokenEnvironment {
public:
  explicit TokenEnvironment(const char* value) {
    if (const char* old = std::getenv("APBR_AUTH_TOKEN")) old_ = old;
    value ? setenv("APBR_AUTH_TOKEN", value, 1) : unsetenv("APBR_AUTH_TOKEN");
  }
  ~TokenEnvironment() { old_ ? setenv("APBR_AUTH_TOKEN", old_->c_str(), 1) : unsetenv("APBR_AUTH_TOKEN"); }

private:
  std::optional<std::string> old_;
};

TEST(SecurityConfig, TokenFileIsTrimmedAndTheEnvironmentWins) {
  TempDir dir;
  std::ofstream(dir / "token") << "  " << kToken << "\n\n";
  apbr::server::ServerConfig config;
  config.authTokenFile = dir / "token";
  {
    TokenEnvironment environment(nullptr);
    apbr::server::loadAuthToken(config);
    EXPECT_EQ(config.authToken, kToken);
  }
  {
    TokenEnvironment environment("from-the-environment-1234");
    apbr::server::loadAuthToken(config);
    EXPECT_EQ(config.authToken, "from-the-environment-1234");
  }
  {
    TokenEnvironment environment(nullptr);
    config.authTokenFile.clear();
    apbr::server::loadAuthToken(config);
    EXPECT_TRUE(config.authToken.empty()); // no file, no variable: no auth
  }
}

TEST(SecurityConfig, ShortOrUnreadableTokenIsAnErrorThatDoesNotShowIt) {
  TokenEnvironment environment(nullptr);
  TempDir dir;
  std::ofstream(dir / "token") << "abc123secret\n"; // 12 characters
  apbr::server::ServerConfig config;
  config.authTokenFile = dir / "token";
  try {
    apbr::server::loadAuthToken(config);
    FAIL() << "a 12-character token was accepted";
  } catch (const apbr::server::ConfigError& e) {
    EXPECT_NE(std::string(e.what()).find("fewer than 16"), std::string::npos) << e.what();
    EXPECT_EQ(std::string(e.what()).find("abc123secret"), std::string::npos) << e.what();
  }
  config.authTokenFile = dir / "missing";
  EXPECT_THROW(apbr::server::loadAuthToken(config), apbr::server::ConfigError);
  std::ofstream(dir / "spaced") << "0123456789 abcdefghij\n";
  config.authTokenFile = dir / "spaced";
  EXPECT_THROW(apbr::server::loadAuthToken(config), apbr::server::ConfigError);
}

} // namespace
