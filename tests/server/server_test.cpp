// The server over real sockets on loopback: HTTP endpoints, the static file guard, and
// WebSocket sessions with a Beast client (protocol/README.md sections 4, 7, 8, 10).
#include "test_support.hpp"

#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/json_codec.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/synthetic_scene.hpp"
#include "apbr/server/config.hpp"
#include "apbr/server/server.hpp"

// GCC 12 with -fsanitize=address reports -Wmaybe-uninitialized falsely inside Beast's HTTP
// parser (boost::optional in basic_parser::content_length); the pragma covers Beast's code only.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/read.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/websocket.hpp>
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <turbojpeg.h>

#include <chrono>
#include <fstream>
#include <functional>
#include <memory>
#include <optional>
#include <sstream>
#include <thread>

namespace {

namespace beast = boost::beast;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using namespace std::chrono_literals;

// Renders on llvmpipe with 2 shared cores take well under a second at these sizes; the bound is
// for a loaded CI machine, and a test that hits it fails instead of hanging.
constexpr auto kReplyTimeout = 60s;

class ServerFixture : public ::testing::Test {
protected:
  static void SetUpTestSuite() {
    dir_ = new apbr::test::TempDir();
    std::filesystem::create_directories(*dir_ / "data");
    std::filesystem::create_directories(*dir_ / "static");
    apbr::renderer::SynthOptions options;
    options.dims = {48, 24, 24};
    options.steps = 1;
    options.brickSize = 16;
    options.threads = 2;
    apbr::renderer::StoreWriteOptions storeOptions;
    storeOptions.threads = 2;
    apbr::renderer::writeSyntheticScene(*dir_ / "data" / "tiny.zarr", options, storeOptions);
    std::ofstream(*dir_ / "static" / "index.html") << "<!doctype html><title>test</title>\n";
    std::ofstream(*dir_ / "secret.txt") << "secret\n";
    apbr::server::ServerConfig config;
    config.port = 0;
    config.dataRoots = {*dir_ / "data"};
    config.staticRoot = *dir_ / "static";
    config.gpuBudgetMb = 512;
    config.sessionBudgetMb = 128;
    config.logLevel = "warn";
    server_ = new apbr::server::Server(config);
    server_->start(2);
  }
  static void TearDownTestSuite() {
    delete server_;
    server_ = nullptr;
    delete dir_;
    dir_ = nullptr;
  }

  static unsigned short port() { return server_->port(); }

  static apbr::test::TempDir* dir_;
  static apbr::server::Server* server_;
};
apbr::test::TempDir* ServerFixture::dir_ = nullptr;
apbr::server::Server* ServerFixture::server_ = nullptr;

struct HttpReply {
  int status = 0;
  std::string contentType;
  std::string body;
};

/// One GET over a raw socket, read to the end (Connection: close). The reply is parsed by hand:
/// the target goes out exactly as given ('..' included), and the test needs no HTTP parser.
HttpReply httpGet(unsigned short port, const std::string& target) {
  net::io_context ioc;
  tcp::socket socket(ioc);
  socket.connect(tcp::endpoint(net::ip::make_address("127.0.0.1"), port));
  const std::string request = "GET " + target + " HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n";
  net::write(socket, net::buffer(request));
  std::string raw;
  beast::error_code ec;
  net::read(socket, net::dynamic_buffer(raw), ec); // ends with eof once the server has replied
  HttpReply reply;
  const auto headerEnd = raw.find("\r\n\r\n");
  if (raw.size() < 12 || headerEnd == std::string::npos) return reply;
  reply.status = std::stoi(raw.substr(9, 3)); // "HTTP/1.1 200 OK"
  std::istringstream headers(raw.substr(0, headerEnd));
  for (std::string line; std::getline(headers, line);) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const std::string key = "Content-Type: ";
    if (line.rfind(key, 0) == 0) reply.contentType = line.substr(key.size());
  }
  reply.body = raw.substr(headerEnd + 4);
  return reply;
}

bool isRequest(const apbr::protocol::RequestId& id, std::int64_t expected) {
  return id && std::holds_alternative<std::int64_t>(*id) && std::get<std::int64_t>(*id) == expected;
}
bool isRequest(const apbr::protocol::RequestId& id, const std::string& expected) {
  return id && std::holds_alternative<std::string>(*id) && std::get<std::string>(*id) == expected;
}

struct Message {
  bool binary = false;
  std::string data;
};

/// A WebSocket client whose reads are bounded by kReplyTimeout.
class WsClient {
public:
  explicit WsClient(unsigned short port) : ws_(ioc_) {
    beast::get_lowest_layer(ws_).connect(tcp::endpoint(net::ip::make_address("127.0.0.1"), port));
    ws_.handshake("127.0.0.1:" + std::to_string(port), "/ws");
  }

  void send(const std::string& text) {
    ws_.text(true);
    ws_.write(net::buffer(text));
  }

  std::optional<Message> read() {
    beast::flat_buffer buffer;
    bool done = false;
    beast::error_code ec;
    ws_.async_read(buffer, [&](beast::error_code e, std::size_t) {
      ec = e;
      done = true;
    });
    ioc_.restart();
    ioc_.run_for(kReplyTimeout);
    if (!done) {
      beast::get_lowest_layer(ws_).cancel();
      ioc_.restart();
      ioc_.run();
      return std::nullopt;
    }
    if (ec) return std::nullopt;
    return Message{ws_.got_binary(), beast::buffers_to_string(buffer.data())};
  }

  /// The next text message of the given type, skipping frames and stats.
  std::optional<nlohmann::json> readText(const std::string& type) {
    for (int i = 0; i < 64; ++i) { // bound: far more than any exchange here sends in between
      auto message = read();
      if (!message) return std::nullopt;
      if (message->binary) continue;
      auto j = nlohmann::json::parse(message->data);
      if (j.at("type") == type) return j;
    }
    return std::nullopt;
  }

  /// The next binary frame, skipping text messages (stats).
  std::optional<std::string> readFrame() {
    for (int i = 0; i < 64; ++i) {
      auto message = read();
      if (!message) return std::nullopt;
      if (message->binary) return message->data;
    }
    return std::nullopt;
  }

  void drop() { beast::get_lowest_layer(ws_).close(); }

private:
  net::io_context ioc_;
  websocket::stream<beast::tcp_stream> ws_;
};

const std::string kHello = R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":48,"height":32}})";
const std::string kOpen = R"({"type":"open","id":2,"dataset":"tiny"})";
const std::string kCamera = R"({"type":"camera","id":"cam","eye":[40,-30,30],"target":[12,6,6],"up":[0,0,1]})";

void startSession(WsClient& client) {
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  ASSERT_TRUE(client.readText("datasets"));
  client.send(kOpen);
  ASSERT_TRUE(client.readText("opened"));
}

struct DecodedImage {
  apbr::protocol::FrameHeader header;
  int width = 0;
  int height = 0;
  std::vector<unsigned char> rgb;
};

DecodedImage decode(const std::string& message) {
  const auto frame = apbr::protocol::decodeFrame(
      std::span(reinterpret_cast<const std::byte*>(message.data()), message.size()));
  DecodedImage image;
  image.header = frame.header;
  tjhandle handle = tjInitDecompress();
  int subsampling = 0, colourspace = 0;
  auto* jpeg = reinterpret_cast<const unsigned char*>(frame.image.data());
  const auto size = static_cast<unsigned long>(frame.image.size());
  if (tjDecompressHeader3(handle, jpeg, size, &image.width, &image.height, &subsampling, &colourspace) == 0) {
    image.rgb.resize(std::size_t(image.width) * image.height * 3);
    if (tjDecompress2(handle, jpeg, size, image.rgb.data(), image.width, 0, image.height, TJPF_RGB, 0) != 0)
      image.rgb.clear();
  }
  tjDestroy(handle);
  return image;
}

bool blank(const DecodedImage& image) {
  if (image.rgb.empty()) return true;
  const auto [lo, hi] = std::minmax_element(image.rgb.begin(), image.rgb.end());
  return *hi - *lo < 16; // JPEG noise on a flat background stays far below this
}

#define REQUIRE_GPU() \
  if (!apbr::renderer::gpuAvailable()) GTEST_SKIP() << "no EGL/GL 4.5 here"

TEST_F(ServerFixture, HealthzAnswersOk) {
  const auto res = httpGet(port(), "/healthz");
  EXPECT_EQ(res.status, 200);
  EXPECT_EQ(res.body, "ok\n");
}

TEST_F(ServerFixture, DatasetsListsTheStoreByFolderName) {
  const auto res = httpGet(port(), "/api/datasets");
  ASSERT_EQ(res.status, 200);
  EXPECT_EQ(res.contentType, "application/json");
  const auto j = nlohmann::json::parse(res.body);
  ASSERT_EQ(j.at("list").size(), 1u);
  EXPECT_EQ(j["list"][0].at("name"), "tiny");
  EXPECT_EQ(j["list"][0].at("dims"), nlohmann::json({48, 24, 24}));
}

TEST_F(ServerFixture, ServesIndexWithItsMimeType) {
  const auto res = httpGet(port(), "/");
  ASSERT_EQ(res.status, 200);
  EXPECT_EQ(res.contentType, "text/html; charset=utf-8");
  EXPECT_NE(res.body.find("<title>test</title>"), std::string::npos);
  EXPECT_EQ(httpGet(port(), "/missing.js").status, 404);
}

TEST_F(ServerFixture, StaticServerRefusesDotDot) {
  for (const char* target : {"/../secret.txt", "/a/../../secret.txt", "/%2e%2e/secret.txt", "/..%2fsecret.txt"}) {
    const auto res = httpGet(port(), target);
    EXPECT_EQ(res.status, 400) << target;
    EXPECT_EQ(res.body.find("secret\n"), std::string::npos) << target;
  }
}

TEST_F(ServerFixture, StaticServerRefusesAbsolutePath) {
  const std::string secret = (*dir_ / "secret.txt").string();
  for (const std::string& target : {"/" + secret, "/%2F" + secret.substr(1), std::string("//etc/passwd")}) {
    const auto res = httpGet(port(), target);
    EXPECT_EQ(res.status, 400) << target;
    EXPECT_EQ(res.body.find("secret\n"), std::string::npos) << target;
  }
}

TEST_F(ServerFixture, StaticServerRefusesSymlinkOutOfRoot) {
  std::error_code ec;
  std::filesystem::create_symlink(*dir_ / "secret.txt", *dir_ / "static" / "link.txt", ec);
  if (ec) GTEST_SKIP() << "cannot create a symlink: " << ec.message();
  const auto res = httpGet(port(), "/link.txt");
  EXPECT_EQ(res.status, 403);
}

TEST_F(ServerFixture, MetricsAreInPrometheusTextFormat) {
  const auto res = httpGet(port(), "/metrics");
  ASSERT_EQ(res.status, 200);
  for (const char* name : {"apbr_sessions ", "apbr_frames_sent_total ", "apbr_bytes_sent_total ", "apbr_errors_total ",
                           "apbr_render_seconds_count ", "apbr_gpu_budget_used_bytes "})
    EXPECT_NE(res.body.find(std::string("\n") + name), std::string::npos) << name;
}

TEST_F(ServerFixture, CameraYieldsADecodableFrameOfTheRequestedSize) {
  REQUIRE_GPU();
  WsClient client(port());
  startSession(client);
  auto first = client.readFrame(); // open renders the framed view
  ASSERT_TRUE(first);
  client.send(kCamera);
  client.send(R"({"type":"render","id":4,"mode":"ipbr"})");
  // Frames coalesce: read until the one that shows the render message.
  std::optional<DecodedImage> image;
  for (int i = 0; i < 4 && !image; ++i) {
    auto frame = client.readFrame();
    ASSERT_TRUE(frame);
    auto decoded = decode(*frame);
    client.send(R"({"type":"ack","frame":)" + std::to_string(decoded.header.frame) + "}");
    if (isRequest(decoded.header.requestId, 4)) image = std::move(decoded);
  }
  ASSERT_TRUE(image);
  EXPECT_EQ(image->header.renderer, apbr::protocol::RenderMethod::Ipbr);
  EXPECT_EQ(image->header.width, 48);
  EXPECT_EQ(image->header.height, 32);
  EXPECT_EQ(image->width, 48);
  EXPECT_EQ(image->height, 32);
  EXPECT_FALSE(blank(*image));
}

TEST_F(ServerFixture, BadMessagesGetErrorsAndTheSessionGoesOn) {
  REQUIRE_GPU();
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
  client.send(kCamera);
  const auto frame = client.readFrame();
  ASSERT_TRUE(frame);
  const auto image = decode(*frame);
  EXPECT_TRUE(isRequest(image.header.requestId, std::string("cam")));
  EXPECT_FALSE(blank(image));
}

TEST_F(ServerFixture, ErrorRepliesCarryTheRequestId) {
  WsClient client(port());
  client.send(R"({"type":"open","id":"before-hello","dataset":"tiny"})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "hello_required");
  EXPECT_EQ(error->at("request_id"), "before-hello");
}

TEST_F(ServerFixture, UnknownDatasetIsReported) {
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

TEST_F(ServerFixture, TwoSessionsAtOnceBothGetFrames) {
  REQUIRE_GPU();
  WsClient a(port());
  WsClient b(port());
  startSession(a);
  startSession(b);
  EXPECT_EQ(server_->sessionCount(), 2);
  const auto frameA = a.readFrame();
  const auto frameB = b.readFrame();
  ASSERT_TRUE(frameA);
  ASSERT_TRUE(frameB);
  EXPECT_FALSE(blank(decode(*frameA)));
  EXPECT_FALSE(blank(decode(*frameB)));
}

TEST_F(ServerFixture, DisconnectMidFrameLeavesNoGpuMemoryCharged) {
  REQUIRE_GPU();
  {
    WsClient client(port());
    startSession(client);
    client.send(kCamera);
    client.drop(); // a render is in flight or queued
  }
  // The server notices the closed socket and frees the session's memory on the render thread.
  const auto deadline = std::chrono::steady_clock::now() + kReplyTimeout;
  while ((server_->sessionCount() != 0 || server_->gpuBytesUsed() != 0) && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(20ms);
  EXPECT_EQ(server_->sessionCount(), 0);
  EXPECT_EQ(server_->gpuBytesUsed(), 0);
}

/// A second server with its own small limits, over the same data, for admission and timeouts.
std::unique_ptr<apbr::server::Server> smallServer(const std::filesystem::path& dataRoot, int maxSessions,
                                                  double idleTimeoutSeconds) {
  apbr::server::ServerConfig config;
  config.port = 0;
  config.dataRoots = {dataRoot};
  config.maxSessions = maxSessions;
  config.idleTimeoutSeconds = idleTimeoutSeconds;
  config.gpuBudgetMb = 64;
  config.sessionBudgetMb = 64;
  config.logLevel = "warn";
  auto server = std::make_unique<apbr::server::Server>(config);
  server->start(1);
  return server;
}

TEST_F(ServerFixture, ClosedSessionReleasesTheGpuMemoryItHeld) {
  REQUIRE_GPU();
  {
    WsClient client(port());
    startSession(client);
    ASSERT_TRUE(client.readFrame());
    // The session's renderer keeps its buffers between frames, charged to its account.
    EXPECT_GT(server_->gpuBytesUsed(), 0);
  }
  const auto deadline = std::chrono::steady_clock::now() + kReplyTimeout;
  while ((server_->sessionCount() != 0 || server_->gpuBytesUsed() != 0) && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(20ms);
  EXPECT_EQ(server_->gpuBytesUsed(), 0);
}

TEST_F(ServerFixture, VersionMismatchIsFatal) {
  WsClient client(port());
  client.send(R"({"type":"hello","id":1,"protocol":2,"viewport":{"width":8,"height":8}})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "version_mismatch");
  EXPECT_EQ(error->at("fatal"), true);
  EXPECT_FALSE(client.read()); // the server closed the connection
}

TEST_F(ServerFixture, OversizedMessageIsTooLargeAndTheSessionGoesOn) {
  WsClient client(port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  client.send(R"({"type":"ping","id":"x","pad":")" + std::string(std::size_t{1} << 20, 'a') + "\"}");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "too_large");
  client.send(R"({"type":"ping","id":3})");
  EXPECT_TRUE(client.readText("pong"));
}

TEST_F(ServerFixture, MessagesOverTheRateLimitAreDropped) {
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

TEST_F(ServerFixture, SessionBeyondMaxSessionsIsRefused) {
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

TEST_F(ServerFixture, IdleSessionIsClosed) {
  auto server = smallServer(*dir_ / "data", 4, 0.2);
  WsClient client(server->port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "idle_timeout");
  EXPECT_EQ(error->at("fatal"), true);
  EXPECT_FALSE(client.read());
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

TEST(ServerConfig, ShippedConfigLoads) {
  apbr::server::ServerConfig config;
  apbr::server::applyConfigFile(apbr::test::sourceDir() / "config" / "server.json", config);
  EXPECT_NO_THROW(config.validate());
}

} // namespace
