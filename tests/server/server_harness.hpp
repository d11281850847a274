#pragma once
// What the server test suites share: a blocking HTTP GET over a raw socket, a Beast WebSocket
// client whose reads are bounded, the first messages of a session, small test stores, and the
// Prometheus sample reader. Everything is inline: several test files include it.
#include "test_support.hpp"
#include "require_gpu.hpp"

#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/synthetic_scene.hpp"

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

#include <array>
#include <chrono>
#include <filesystem>
#include <functional>
#include <map>
#include <optional>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

namespace apbr::test {

namespace beast = boost::beast;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;
using namespace std::chrono_literals;

// Renders on llvmpipe with 2 shared cores take well under a second at these sizes; the bound is
// for a loaded CI machine, and a test that hits it fails instead of hanging.
inline constexpr auto kReplyTimeout = 60s;

using Headers = std::vector<std::pair<std::string, std::string>>;

struct HttpReply {
  int status = 0;
  std::map<std::string, std::string> headers; // names as the server spells them
  std::string contentType;
  std::string body;
};

/// The reply read to its end from a connection that sent `request`, parsed by hand: the tests
/// need no HTTP parser, and a target goes out exactly as given ('..' included).
template <typename Stream>
HttpReply readHttpReply(Stream& stream) {
  std::string raw;
  beast::error_code ec;
  net::read(stream, net::dynamic_buffer(raw), ec); // ends with eof once the server has replied
  HttpReply reply;
  const auto headerEnd = raw.find("\r\n\r\n");
  if (raw.size() < 12 || headerEnd == std::string::npos) return reply;
  reply.status = std::stoi(raw.substr(9, 3)); // "HTTP/1.1 200 OK"
  std::istringstream headers(raw.substr(0, headerEnd));
  for (std::string line; std::getline(headers, line);) {
    if (!line.empty() && line.back() == '\r') line.pop_back();
    const auto colon = line.find(": ");
    if (colon != std::string::npos) reply.headers[line.substr(0, colon)] = line.substr(colon + 2);
  }
  reply.contentType = reply.headers.count("Content-Type") ? reply.headers["Content-Type"] : "";
  reply.body = raw.substr(headerEnd + 4);
  return reply;
}

/// A GET of `target` from the server on 127.0.0.1:port (the Host header a browser would send).
inline std::string httpRequest(unsigned short port, const std::string& target, const Headers& headers = {}) {
  std::string request =
      "GET " + target + " HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) + "\r\nConnection: close\r\n";
  for (const auto& [name, value] : headers) request += name + ": " + value + "\r\n";
  return request + "\r\n";
}

/// One GET over a plain socket (Connection: close), with extra header lines.
inline HttpReply httpGet(unsigned short port, const std::string& target, const Headers& headers = {}) {
  net::io_context ioc;
  tcp::socket socket(ioc);
  socket.connect(tcp::endpoint(net::ip::make_address("127.0.0.1"), port));
  net::write(socket, net::buffer(httpRequest(port, target, headers)));
  return readHttpReply(socket);
}

struct Message {
  bool binary = false;
  std::string data;
};

/// A WebSocket client whose reads are bounded by kReplyTimeout. `Stream` is the layers below the
/// WebSocket (beast::tcp_stream, or an ssl_stream over one); `ready`, when given, finishes them
/// once TCP is connected (the TLS handshake).
template <typename Stream>
class BasicWsClient {
public:
  template <typename... StreamArgs>
  BasicWsClient(unsigned short port, const std::string& target, const Headers& headers,
                const std::function<void(Stream&)>& ready, StreamArgs&&... args)
      : ws_(ioc_, std::forward<StreamArgs>(args)...) {
    beast::get_lowest_layer(ws_).connect(tcp::endpoint(net::ip::make_address("127.0.0.1"), port));
    if (ready) ready(ws_.next_layer());
    ws_.set_option(websocket::stream_base::decorator([headers](websocket::request_type& request) {
      for (const auto& [name, value] : headers) request.set(name, value);
    }));
    ws_.handshake("127.0.0.1:" + std::to_string(port), target);
  }

  void send(const std::string& text) {
    ws_.text(true);
    ws_.write(net::buffer(text));
  }

  /// A send that may meet a closed connection: a server that refuses a message from its frame
  /// header closes while the rest is still being written (EPIPE or a reset), which is no failure.
  beast::error_code trySend(const std::string& text) {
    beast::error_code ec;
    ws_.text(true);
    ws_.write(net::buffer(text), ec);
    return ec;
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
    lastError_ = ec;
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

  /// The error of the last read (websocket::error::closed once the server closed cleanly).
  beast::error_code lastError() const { return lastError_; }
  /// The close frame the server sent, after a read ended with websocket::error::closed.
  websocket::close_reason closeReason() const { return ws_.reason(); }

  void drop() { beast::get_lowest_layer(ws_).close(); }

  /// A WebSocket close handshake: the way a well-behaved client leaves.
  void close() {
    beast::error_code ec;
    ws_.close(websocket::close_code::normal, ec);
  }

  /// The TCP connection reset (SO_LINGER 0): no close frame, no FIN, unread data discarded, as
  /// when a browser tab is killed or the network drops.
  void vanish() {
    auto& socket = beast::get_lowest_layer(ws_).socket();
    beast::error_code ec;
    socket.set_option(net::socket_base::linger(true, 0), ec);
    socket.close(ec);
  }

private:
  net::io_context ioc_;
  websocket::stream<Stream> ws_;
  beast::error_code lastError_;
};

class WsClient : public BasicWsClient<beast::tcp_stream> {
public:
  explicit WsClient(unsigned short port, const std::string& target = "/ws", const Headers& headers = {})
      : BasicWsClient(port, target, headers, {}) {}
};

inline const std::string kHello = R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":48,"height":32}})";
inline const std::string kOpen = R"({"type":"open","id":2,"dataset":"tiny"})";

template <typename Client>
void startSession(Client& client) {
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  ASSERT_TRUE(client.readText("datasets"));
  client.send(kOpen);
  ASSERT_TRUE(client.readText("opened"));
}

/// A small synthetic store (a few bricks of 16^3): fast to write and to render on llvmpipe.
inline void writeTestStore(const std::filesystem::path& store, std::array<int, 3> dims, int steps) {
  renderer::SynthOptions options;
  options.dims = {dims[0], dims[1], dims[2]};
  options.steps = steps;
  options.brickSize = 16;
  options.threads = 2;
  renderer::StoreWriteOptions storeOptions;
  storeOptions.threads = 2;
  renderer::writeSyntheticScene(store, options, storeOptions);
}

/// The value of one Prometheus sample line ("name value", the name with its labels); -1 when
/// the body has no such line.
inline double metric(const std::string& body, const std::string& name) {
  const auto at = body.find("\n" + name + " ");
  if (at == std::string::npos) return -1.0;
  return std::stod(body.substr(at + name.size() + 2));
}

} // namespace apbr::test

