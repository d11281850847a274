#pragma once
// What the server test suites share: a blocking HTTP(S) GET over a raw socket, a WebSocket client
// (plain or TLS) whose reads are bounded, the first messages of a session, small test stores, and
// the Prometheus sample reader. The sockets live in server_harness.cpp, the one file of the suite
// that includes Asio and Beast: they compile slowly, and every test file includes this header.
#include "test_support.hpp"
#include "require_gpu.hpp"

#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/synthetic_scene.hpp"

#include <boost/system/error_code.hpp>
#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <array>
#include <chrono>
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

namespace apbr::test {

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

/// A GET of `target` from the server on 127.0.0.1:port (the Host header a browser would send).
inline std::string httpRequest(unsigned short port, const std::string& target, const Headers& headers = {}) {
  std::string request =
      "GET " + target + " HTTP/1.1\r\nHost: 127.0.0.1:" + std::to_string(port) + "\r\nConnection: close\r\n";
  for (const auto& [name, value] : headers) request += name + ": " + value + "\r\n";
  return request + "\r\n";
}

/// The reply to a request, parsed by hand from the raw bytes the server sent until it closed:
/// the tests need no HTTP parser, and a target goes out exactly as given ('..' included).
HttpReply parseHttpReply(const std::string& raw);

/// A TLS client context that trusts exactly one certificate (the test's self-signed one).
class TlsClientContext {
public:
  explicit TlsClientContext(const std::filesystem::path& trustedCertificate);
  ~TlsClientContext();
  TlsClientContext(const TlsClientContext&) = delete;
  TlsClientContext& operator=(const TlsClientContext&) = delete;
  struct Impl;
  Impl& impl() { return *impl_; }

private:
  std::unique_ptr<Impl> impl_;
};

/// One GET over a plain socket (Connection: close), with extra header lines.
HttpReply httpGet(unsigned short port, const std::string& target, const Headers& headers = {});
/// The same over TLS.
HttpReply httpsGet(unsigned short port, TlsClientContext& tls, const std::string& target, const Headers& headers = {});

struct Message {
  bool binary = false;
  std::string data;
};

/// The close frame the server sent: its code (RFC 6455 section 7.4) and reason text.
struct CloseReason {
  int code = 0;
  std::string reason;
};

/// A WebSocket client whose reads are bounded by kReplyTimeout, over TCP or over TLS (when given
/// a context: the TLS handshake follows the TCP connect).
class WsClient {
public:
  explicit WsClient(unsigned short port, const std::string& target = "/ws", const Headers& headers = {});
  WsClient(unsigned short port, TlsClientContext& tls, const std::string& target = "/ws");
  ~WsClient();
  WsClient(const WsClient&) = delete;
  WsClient& operator=(const WsClient&) = delete;

  void send(const std::string& text);
  /// A send that may meet a closed connection: a server that refuses a message from its frame
  /// header closes while the rest is still being written (EPIPE or a reset), which is no failure.
  boost::system::error_code trySend(const std::string& text);

  /// The next message; nothing when the connection ended or no message came within kReplyTimeout.
  std::optional<Message> read();
  /// The next text message of the given type, skipping frames and stats.
  std::optional<nlohmann::json> readText(const std::string& type);
  /// The next binary frame, skipping text messages (stats).
  std::optional<std::string> readFrame();

  /// The error of the last read (Beast's websocket::error::closed once the server closed cleanly:
  /// closedByServer() says so without naming Beast).
  boost::system::error_code lastError() const;
  bool closedByServer() const;
  /// The close frame the server sent, after a read ended with the close.
  CloseReason closeReason() const;

  /// The socket closed without a WebSocket close.
  void drop();
  /// A WebSocket close handshake: the way a well-behaved client leaves.
  void close();
  /// The TCP connection reset (SO_LINGER 0): no close frame, no FIN, unread data discarded, as
  /// when a browser tab is killed or the network drops.
  void vanish();

  struct Impl;

private:
  std::unique_ptr<Impl> impl_;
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
/// `levels`: StoreWriteOptions::levels (0: the whole pyramid).
inline void writeTestStore(const std::filesystem::path& store, std::array<int, 3> dims, int steps, int levels = 0) {
  renderer::SynthOptions options;
  options.dims = {dims[0], dims[1], dims[2]};
  options.steps = steps;
  options.brickSize = 16;
  options.threads = 2;
  renderer::StoreWriteOptions storeOptions;
  storeOptions.threads = 2;
  storeOptions.levels = levels;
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

