// The server as a client written from protocol/README.md alone sees it: a raw WebSocket over a
// socket (frames built by hand, so that the tests can send what a library would refuse to: a
// binary frame, invalid UTF-8, a header announcing 2^40 bytes), and only documented messages.
// Each fatal case: an `error` first, then the close code the spec's table names.
#include "server_harness.hpp"

#include "apbr/bridge/image_budget.hpp"
#include "apbr/protocol/frame.hpp"
#include "apbr/server/server.hpp"

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/read.hpp>
#include <boost/asio/read_until.hpp>
#include <boost/asio/write.hpp>

#include <fstream>
#include <functional>
#include <memory>
#include <span>
#include <string>
#include <thread>

namespace {

using namespace apbr::test;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using boost::system::error_code;

/// One WebSocket frame as the server sent it.
struct Frame {
  unsigned opcode = 0;
  std::string payload;
  bool fin = true; // the last frame of its message
};

/// A WebSocket client of a few lines: the upgrade by hand, frames written with a zero mask key
/// (masked as RFC 6455 requires, the payload unchanged), reads bounded by kReplyTimeout.
class RawClient {
public:
  explicit RawClient(unsigned short port, const Headers& headers = {}) : socket_(ioc_) {
    socket_.connect(tcp::endpoint(net::ip::make_address("127.0.0.1"), port));
    std::string request = "GET /ws HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) +
                          "\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n"
                          "Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n";
    for (const auto& [name, value] : headers) request += name + ": " + value + "\r\n";
    net::write(socket_, net::buffer(request + "\r\n"));
    const auto end = net::read_until(socket_, net::dynamic_buffer(buffer_), "\r\n\r\n");
    status_ = std::stoi(buffer_.substr(9, 3));
    buffer_.erase(0, end);
  }

  int status() const { return status_; }

  /// A frame with `payload`, announcing `announced` bytes (default: the payload's length).
  void sendFrame(unsigned opcode, const std::string& payload, std::optional<std::uint64_t> announced = {},
                 bool fin = true) {
    const std::uint64_t length = announced.value_or(payload.size());
    std::string frame(1, static_cast<char>((fin ? 0x80 : 0) | opcode));
    if (length < 126) {
      frame += static_cast<char>(0x80 | length);
    } else if (length <= 0xFFFF) {
      frame += static_cast<char>(0x80 | 126);
      frame += static_cast<char>(length >> 8);
      frame += static_cast<char>(length & 0xFF);
    } else {
      frame += static_cast<char>(0x80 | 127);
      for (int shift = 56; shift >= 0; shift -= 8) frame += static_cast<char>((length >> shift) & 0xFF);
    }
    frame += std::string(4, '\0'); // the mask key
    error_code ec;          // the server may close while a large frame is still going out
    net::write(socket_, net::buffer(frame + payload), ec);
  }
  void sendText(const std::string& text) { sendFrame(0x1, text); }

  std::optional<Frame> readFrame() {
    if (!fill(2)) return std::nullopt;
    const auto byte = [&](std::size_t i) { return static_cast<unsigned char>(buffer_[i]); };
    Frame frame;
    frame.opcode = byte(0) & 0x0F;
    frame.fin = (byte(0) & 0x80) != 0;
    std::uint64_t length = byte(1) & 0x7F;
    std::size_t header = 2;
    if (length >= 126) {
      const std::size_t extra = length == 126 ? 2 : 8;
      if (!fill(2 + extra)) return std::nullopt;
      length = 0;
      for (std::size_t i = 0; i < extra; ++i) length = (length << 8) | byte(2 + i);
      header += extra;
    }
    if (!fill(header + length)) return std::nullopt;
    frame.payload = buffer_.substr(header, length);
    buffer_.erase(0, header + length);
    return frame;
  }

  /// The next text message (frames and stats skipped), or the close frame's code and reason.
  std::optional<nlohmann::json> readText() {
    for (int i = 0; i < 256; ++i) {
      auto frame = readFrame();
      if (!frame) return std::nullopt;
      if (frame->opcode == 0x8) {
        closeCode_ = frame->payload.size() >= 2 ? (static_cast<unsigned char>(frame->payload[0]) << 8) |
                                                      static_cast<unsigned char>(frame->payload[1])
                                                : 1005;
        closeReason_ = frame->payload.size() > 2 ? frame->payload.substr(2) : "";
        return std::nullopt;
      }
      if (frame->opcode != 0x1) continue;
      auto j = nlohmann::json::parse(frame->payload);
      if (j.at("type") == "stats") continue;
      return j;
    }
    return std::nullopt;
  }
  /// The next text message of `type`, others skipped.
  std::optional<nlohmann::json> readText(const std::string& type) {
    for (int i = 0; i < 64; ++i) {
      auto j = readText();
      if (!j || j->at("type") == type) return j;
    }
    return std::nullopt;
  }
  std::optional<int> closeCode() const { return closeCode_; }
  std::string closeReason() const { return closeReason_; }

private:
  bool fill(std::size_t bytes) {
    while (buffer_.size() < bytes) {
      char chunk[65536];
      bool done = false;
      error_code ec;
      std::size_t n = 0;
      socket_.async_read_some(net::buffer(chunk), [&](error_code e, std::size_t got) {
        ec = e;
        n = got;
        done = true;
      });
      ioc_.restart();
      ioc_.run_for(kReplyTimeout);
      if (!done) {
        socket_.cancel();
        ioc_.restart();
        ioc_.run();
        return false;
      }
      if (ec) return false;
      buffer_.append(chunk, n);
    }
    return true;
  }

  net::io_context ioc_;
  tcp::socket socket_;
  std::string buffer_;
  int status_ = 0;
  std::optional<int> closeCode_;
  std::string closeReason_;
};

const std::string kHelloText = R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":32,"height":24}})";

/// The fatal case's contract: one error with `code` and fatal: true, nothing after it but the
/// close frame with `closeCode` and the code as its reason.
void expectFatal(RawClient& client, const std::string& code, int closeCode) {
  const auto error = client.readText();
  ASSERT_TRUE(error) << "no error before the close (close " << client.closeCode().value_or(0) << ")";
  EXPECT_EQ(error->at("type"), "error");
  EXPECT_EQ(error->at("code"), code) << error->dump();
  EXPECT_EQ(error->at("fatal"), true);
  EXPECT_FALSE(client.readText()) << "a message after the fatal error";
  EXPECT_EQ(client.closeCode(), closeCode);
  EXPECT_EQ(client.closeReason(), code);
}

/// What came next: a frame's header, or a text message (stats skipped); nothing at a close.
struct Reply {
  std::optional<apbr::protocol::FrameHeader> frame;
  nlohmann::json text;
};
std::optional<Reply> readReply(RawClient& client) {
  for (int i = 0; i < 256; ++i) {
    auto frame = client.readFrame();
    if (!frame || frame->opcode == 0x8) return std::nullopt;
    if (frame->opcode == 0x2) {
      // A large binary message may come in several frames: its continuations follow.
      for (bool fin = frame->fin; !fin;) {
        const auto next = client.readFrame();
        if (!next || next->opcode != 0x0) return std::nullopt;
        frame->payload += next->payload;
        fin = next->fin;
      }
      const auto bytes = std::as_bytes(std::span(frame->payload.data(), frame->payload.size()));
      return Reply{apbr::protocol::decodeFrame(bytes).header, {}};
    }
    if (frame->opcode != 0x1) continue;
    auto j = nlohmann::json::parse(frame->payload);
    if (j.at("type") != "stats") return Reply{std::nullopt, std::move(j)};
  }
  return std::nullopt;
}

/// Reads, acking every frame, until a frame of width x height or an error: which came.
std::optional<Reply> frameOfSizeOrError(RawClient& client, std::int64_t width, std::int64_t height) {
  for (int i = 0; i < 64; ++i) {
    auto reply = readReply(client);
    if (!reply) return std::nullopt;
    if (reply->frame) {
      client.sendText(R"({"type":"ack","frame":)" + std::to_string(reply->frame->frame) + "}");
      if (reply->frame->width == width && reply->frame->height == height) return reply;
    } else if (reply->text.at("type") == "error") {
      return reply;
    }
  }
  return std::nullopt;
}

class Conformance : public ::testing::Test {
protected:
  static void SetUpTestSuite() {
    dir_ = new TempDir();
    std::filesystem::create_directories(*dir_ / "data");
    writeTestStore(*dir_ / "data" / "tiny.zarr", {32, 16, 16}, 2);
  }
  static void TearDownTestSuite() {
    delete dir_;
    dir_ = nullptr;
  }
  static std::unique_ptr<apbr::server::Server> startServer(const std::function<void(apbr::server::ServerConfig&)>& change = {}) {
    apbr::server::ServerConfig config;
    config.port = 0;
    config.dataRoots = {*dir_ / "data"};
    config.staticRoot = *dir_ / "data";
    config.gpuBudgetMb = 256;
    config.sessionBudgetMb = 64;
    config.logLevel = "warn";
    if (change) change(config);
    auto server = std::make_unique<apbr::server::Server>(config);
    server->start(2);
    return server;
  }
  static void hello(RawClient& client) {
    client.sendText(kHelloText);
    ASSERT_TRUE(client.readText("welcome"));
    ASSERT_TRUE(client.readText("datasets"));
  }
  static TempDir* dir_;
};
TempDir* Conformance::dir_ = nullptr;

TEST_F(Conformance, InvalidUtf8IsBadJsonAndTheSessionGoesOn) {
  auto server = startServer();
  RawClient client(server->port());
  hello(client);
  client.sendText("{\"type\":\"ping\",\"id\":\"a\xff\xfe\"}");
  const auto error = client.readText();
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "bad_json");
  EXPECT_EQ(error->at("fatal"), false);
  client.sendText(R"({"type":"ping","id":2})");
  const auto pong = client.readText();
  ASSERT_TRUE(pong);
  EXPECT_EQ(pong->at("type"), "pong");
}

TEST_F(Conformance, ABinaryFrameIsBadJsonThenClose1003) {
  auto server = startServer();
  RawClient client(server->port());
  hello(client);
  client.sendFrame(0x2, R"({"type":"ping"})");
  expectFatal(client, "bad_json", 1003);
}

TEST_F(Conformance, AMessageOverTheLimitIsTooLargeThenClose1009) {
  auto server = startServer([](auto& c) { c.maxMessageBytes = 1024; });
  RawClient client(server->port());
  hello(client);
  client.sendText(R"({"type":"ping","pad":")" + std::string(1500, 'a') + "\"}");
  expectFatal(client, "too_large", 1009);
}

TEST_F(Conformance, AnyAnnouncedSizeIsAnsweredFromTheFrameHeader) {
  // 2^40 bytes announced and 16 sent: the answer cannot wait for the rest.
  auto server = startServer();
  RawClient client(server->port());
  hello(client);
  client.sendFrame(0x1, std::string(16, ' '), std::uint64_t{1} << 40);
  const auto error = client.readText();
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "too_large");
  EXPECT_NE(error->at("message").get<std::string>().find("1099511627776 bytes"), std::string::npos) << error->dump();
  EXPECT_EQ(error->at("fatal"), true);
  EXPECT_FALSE(client.readText());
  EXPECT_EQ(client.closeCode(), 1009);
}

TEST_F(Conformance, FramesThatAddUpToOverTheLimitAreTooLarge) {
  auto server = startServer([](auto& c) { c.maxMessageBytes = 1024; });
  RawClient client(server->port());
  hello(client);
  client.sendFrame(0x1, R"({"type":"ping","pad":")" + std::string(700, 'a'), {}, false);
  client.sendFrame(0x0, std::string(700, 'a') + "\"}");
  expectFatal(client, "too_large", 1009);
}

TEST_F(Conformance, AMessageAtTheLimitIsParsed) {
  auto server = startServer([](auto& c) { c.maxMessageBytes = 1024; });
  RawClient client(server->port());
  hello(client);
  const std::string prefix = R"({"type":"ping","id":")";
  client.sendText(prefix + std::string(1024 - prefix.size() - 2, 'a') + "\"}"); // 1024 bytes: too long an id
  const auto error = client.readText();
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "too_large"); // the parser's string bound, not the byte limit
  EXPECT_EQ(error->at("fatal"), false);
  client.sendText(R"({"type":"ping","id":2})");
  EXPECT_TRUE(client.readText("pong"));
}

TEST_F(Conformance, VersionMismatchThenClose1008) {
  auto server = startServer();
  RawClient client(server->port());
  client.sendText(R"({"type":"hello","id":1,"protocol":2,"viewport":{"width":8,"height":8},"future":true})");
  expectFatal(client, "version_mismatch", 1008);
}

TEST_F(Conformance, ServerFullAtHelloThenClose1008) {
  auto server = startServer([](auto& c) { c.maxSessions = 1; });
  RawClient first(server->port());
  hello(first);
  RawClient second(server->port());
  second.sendText(kHelloText);
  expectFatal(second, "server_full", 1008);
}

TEST_F(Conformance, NoHelloWithinTheHelloTimeoutIsIdleTimeoutThenClose1000) {
  auto server = startServer([](auto& c) { c.helloTimeoutSeconds = 0.2; });
  RawClient client(server->port());
  expectFatal(client, "idle_timeout", 1000);
}

TEST_F(Conformance, AnIdleSessionIsWarnedThenClosedAndAMessageInBetweenKeepsItOpen) {
  auto server = startServer([](auto& c) { c.idleTimeoutSeconds = 0.4; });
  RawClient client(server->port());
  hello(client);
  // The warning, not fatal, half the timeout before the close (the lead is 30 s or half).
  auto warning = client.readText();
  ASSERT_TRUE(warning);
  EXPECT_EQ(warning->at("code"), "idle_timeout");
  EXPECT_EQ(warning->at("fatal"), false);
  client.sendText(R"({"type":"ping","id":7})");
  EXPECT_TRUE(client.readText("pong"));
  // The ping started the wait again: a warning again, then the close.
  warning = client.readText();
  ASSERT_TRUE(warning);
  EXPECT_EQ(warning->at("code"), "idle_timeout");
  EXPECT_EQ(warning->at("fatal"), false);
  expectFatal(client, "idle_timeout", 1000);
}

TEST_F(Conformance, OneAddressOpensSessionsUpToItsLimitAndAnotherIsStillAdmitted) {
  // 256 MiB over 64 MiB sessions: 4 sessions, so 2 per address (max_sessions_per_address 0).
  auto server = startServer([](auto& c) { c.trustForwardedFor = true; });
  const Headers first{{"X-Forwarded-For", "10.0.0.1"}};
  RawClient a1(server->port(), first), a2(server->port(), first);
  hello(a1);
  hello(a2);
  RawClient a3(server->port(), first);
  expectFatal(a3, "server_full", 1008);
  RawClient b1(server->port(), {{"X-Forwarded-For", "10.0.0.2"}});
  hello(b1);
  const auto body = httpGet(server->port(), "/metrics").body;
  EXPECT_EQ(metric(body, "apbr_sessions_admitted_max"), 4.0);
  EXPECT_EQ(metric(body, "apbr_sessions_per_address_max"), 2.0);
  EXPECT_EQ(metric(body, "apbr_sessions"), 3.0);
  EXPECT_EQ(metric(body, "apbr_gpu_budget_reserved_bytes"), 3.0 * (64 << 20));
  int listed = 0;
  for (std::size_t at = 0; (at = body.find("\napbr_session_budget_bytes{", at)) != std::string::npos; ++at) ++listed;
  EXPECT_EQ(listed, 3);
  EXPECT_NE(body.find("address=\"10.0.0.2\"} 67108864"), std::string::npos) << body;
}

TEST_F(Conformance, AViewportOfZeroPixelsIsOutOfRangeAndNotAdmitted) {
  auto server = startServer([](auto& c) { c.maxSessions = 1; });
  RawClient client(server->port());
  client.sendText(R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":1,"height":8},"device_pixel_ratio":0.25})");
  const auto error = client.readText();
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "out_of_range");
  EXPECT_EQ(error->at("fatal"), false);
  hello(client); // the one slot was not taken by the refused hello
  client.sendText(R"({"type":"resize","id":3,"viewport":{"width":8,"height":1},"device_pixel_ratio":0.1})");
  const auto resize = client.readText();
  ASSERT_TRUE(resize);
  EXPECT_EQ(resize->at("code"), "out_of_range");
  EXPECT_EQ(resize->at("request_id"), 3);
}

TEST_F(Conformance, WelcomeListsThePresetsAndAnUnknownPresetNamesThem) {
  auto server = startServer();
  RawClient client(server->port());
  client.sendText(kHelloText);
  const auto welcome = client.readText("welcome");
  ASSERT_TRUE(welcome);
  const auto presets = welcome->at("transfer_function_presets");
  ASSERT_FALSE(presets.empty());
  EXPECT_EQ(welcome->at("idle_timeout_s"), 300.0);
  client.sendText(R"({"type":"open","id":2,"dataset":"tiny"})");
  ASSERT_TRUE(client.readText("opened"));
  client.sendText(R"({"type":"transfer_function","id":3,"field":"rbc","preset":"no-such"})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "bad_value");
  const auto message = error->at("message").get<std::string>();
  for (const auto& name : presets) EXPECT_NE(message.find(name.get<std::string>()), std::string::npos) << message;
}

TEST_F(Conformance, ParseErrorsComeBeforeSessionChecks) {
  auto server = startServer();
  RawClient client(server->port());
  client.sendText(R"({"type":"camera","id":1,"eye":[0,0,1],"target":[0,0,0],"fov":30})");
  auto error = client.readText();
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "unknown_field"); // not hello_required
  client.sendText(R"({"type":"camera","id":2,"eye":[0,0,1],"target":[0,0,0]})");
  error = client.readText();
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "hello_required");
  hello(client);
  client.sendText(R"({"type":"camera","id":3,"eye":[0,0,"x"],"target":[0,0,0]})");
  error = client.readText();
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "bad_value"); // not not_open
  client.sendText(R"({"type":"camera","id":4,"eye":[0,0,1],"target":[0,0,0]})");
  error = client.readText();
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "not_open");
}

TEST_F(Conformance, ACameraThatCannotBeProjectedIsBadValueWithTheCamerasId) {
  REQUIRE_GPU();
  auto server = startServer();
  RawClient client(server->port());
  hello(client);
  client.sendText(R"({"type":"open","id":2,"dataset":"tiny"})");
  ASSERT_TRUE(client.readText("opened"));
  client.sendText(R"({"type":"camera","id":"far","eye":[16,8,60],"target":[16,8,8],"near":1e-300,"far":1e15})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "bad_value");
  EXPECT_EQ(error->at("request_id"), "far");
  EXPECT_NE(error->at("message").get<std::string>().find("cannot be projected in double precision"), std::string::npos)
      << error->dump();
}

TEST_F(Conformance, ErrorsNameTheDatasetAsOpenNamesIt) {
  auto server = startServer();
  RawClient client(server->port());
  hello(client);
  client.sendText(R"({"type":"open","id":2,"dataset":"tiny"})");
  ASSERT_TRUE(client.readText("opened"));
  client.sendText(R"({"type":"histogram_request","id":3,"field":"nope"})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_NE(error->at("message").get<std::string>().find("in dataset 'tiny'"), std::string::npos) << error->dump();
}

TEST_F(Conformance, AFrameOfTheLargestImageIsRenderedAndOneRowMoreIsBudgetExceeded) {
  // A 1 MiB session budget: the largest image is a few tens of thousands of pixels, quick to
  // render on any back end.
  auto server = startServer([](auto& c) { c.sessionBudgetMb = 1; });
  // The back end is resolved when the render thread starts; /metrics names it once it is, and
  // only then does opened carry that back end's figure rather than the least of both.
  const auto backEndKnown = [&] {
    const auto body = httpGet(server->port(), "/metrics").body;
    return metric(body, "apbr_render_backend{backend=\"cpu\"}") == 1.0 ||
           metric(body, "apbr_render_backend{backend=\"gl\"}") == 1.0;
  };
  for (int i = 0; i < 200 && !backEndKnown(); ++i) std::this_thread::sleep_for(std::chrono::milliseconds(50));
  RawClient client(server->port());
  client.sendText(kHelloText);
  const auto welcome = client.readText("welcome");
  ASSERT_TRUE(welcome);
  ASSERT_TRUE(welcome->at("max_image_pixels").is_number_integer()) << welcome->dump();
  ASSERT_TRUE(client.readText("datasets"));
  client.sendText(R"({"type":"open","id":2,"dataset":"tiny"})");
  const auto opened = client.readText("opened");
  ASSERT_TRUE(opened);
  const auto largest = opened->at("max_image_pixels").get<std::int64_t>();
  ASSERT_GT(largest, 0);
  EXPECT_EQ(largest, welcome->at("max_image_pixels").get<std::int64_t>()) << "the back end was known at hello";
  EXPECT_LE(largest, apbr::bridge::largestImagePixels(std::int64_t{1} << 20, apbr::bridge::BackEnd::Cpu));
  // The widest frame of the largest image with a whole number of rows.
  const std::int64_t width = 256;
  const std::int64_t height = largest / width;
  ASSERT_GT(height, 1);
  client.sendText(R"({"type":"resize","id":"fits","viewport":{"width":)" + std::to_string(width) + R"(,"height":)" +
                  std::to_string(height) + "}}");
  auto reply = frameOfSizeOrError(client, width, height);
  ASSERT_TRUE(reply);
  ASSERT_TRUE(reply->frame) << "the largest image was refused: " << reply->text.dump();
  // One row more: the full-size frame is refused, with the error the spec names.
  client.sendText(R"({"type":"resize","id":"over","viewport":{"width":)" + std::to_string(width) + R"(,"height":)" +
                  std::to_string(height + 1) + "}}");
  reply = frameOfSizeOrError(client, width, height + 1);
  ASSERT_TRUE(reply);
  ASSERT_FALSE(reply->frame) << "a frame one row over the largest image was rendered";
  EXPECT_EQ(reply->text.at("code"), "budget_exceeded") << reply->text.dump();
  EXPECT_EQ(reply->text.at("fatal"), false);
  EXPECT_EQ(reply->text.at("request_id"), "over");
  EXPECT_NE(reply->text.at("message").get<std::string>().find(std::to_string(largest)), std::string::npos)
      << reply->text.dump();
  // The session goes on: back to the largest image, which renders again.
  client.sendText(R"({"type":"resize","id":"back","viewport":{"width":)" + std::to_string(width) + R"(,"height":)" +
                  std::to_string(height) + "}}");
  reply = frameOfSizeOrError(client, width, height);
  ASSERT_TRUE(reply);
  EXPECT_TRUE(reply->frame) << reply->text.dump();
}

TEST_F(Conformance, AcksHaveTheirOwnRateWindowSoAckingEveryFrameIsNeverLimited) {
  // 4 messages a second: hello, open and the ping below fit; the acks have a window of their own.
  auto server = startServer([](auto& c) { c.maxMessagesPerSecond = 4; });
  RawClient client(server->port());
  hello(client);
  client.sendText(R"({"type":"open","id":2,"dataset":"tiny"})");
  ASSERT_TRUE(client.readText("opened"));
  std::optional<std::int64_t> frame;
  for (int i = 0; i < 64 && !frame; ++i) {
    const auto reply = readReply(client);
    ASSERT_TRUE(reply);
    if (reply->frame) frame = reply->frame->frame;
  }
  ASSERT_TRUE(frame) << "no frame";
  // Three times the limit of acks at once (an ack at or below an earlier one changes nothing),
  // then a ping: the acks fill their own window, never the messages'.
  for (int i = 0; i < 12; ++i) client.sendText(R"({"type":"ack","frame":)" + std::to_string(*frame) + "}");
  client.sendText(R"({"type":"ping","id":"after-acks"})");
  std::vector<nlohmann::json> errors;
  std::optional<nlohmann::json> pong;
  for (int i = 0; i < 64 && !pong; ++i) {
    const auto reply = readReply(client);
    ASSERT_TRUE(reply) << "the session closed";
    if (reply->frame) continue;
    if (reply->text.at("type") == "pong") pong = reply->text;
    if (reply->text.at("type") == "error") errors.push_back(reply->text);
  }
  ASSERT_TRUE(pong) << "the ping after the acks was dropped";
  EXPECT_EQ(pong->at("request_id"), "after-acks");
  // The acks' own limit: those beyond 4 within a second are dropped, reported at most once a
  // second, and the report names the acks' window.
  ASSERT_FALSE(errors.empty()) << "12 acks at once within the acks' limit of 4";
  for (const auto& error : errors) {
    EXPECT_EQ(error.at("code"), "rate_limited");
    EXPECT_NE(error.at("message").get<std::string>().find("acks"), std::string::npos) << error.dump();
  }
}

} // namespace
