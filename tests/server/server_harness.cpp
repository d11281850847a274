// The sockets of the server test suites (server_harness.hpp): the only file of tests/server that
// includes Asio and Beast.
#include "server_harness.hpp"

// GCC 12 with -fsanitize=address reports -Wmaybe-uninitialized falsely inside Beast's HTTP
// parser (boost::optional in basic_parser::content_length); the pragma covers Beast's code only.
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/read.hpp>
#include <boost/asio/ssl.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif

namespace apbr::test {

namespace beast = boost::beast;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;

namespace {

tcp::endpoint loopback(unsigned short port) { return {net::ip::make_address("127.0.0.1"), port}; }

template <typename Stream>
HttpReply readHttpReply(Stream& stream) {
  std::string raw;
  beast::error_code ec;
  net::read(stream, net::dynamic_buffer(raw), ec); // ends with eof once the server has replied
  return parseHttpReply(raw);
}

} // namespace

HttpReply parseHttpReply(const std::string& raw) {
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

struct TlsClientContext::Impl {
  net::ssl::context context{net::ssl::context::tls_client};
};

TlsClientContext::TlsClientContext(const std::filesystem::path& trustedCertificate) : impl_(std::make_unique<Impl>()) {
  impl_->context.load_verify_file(trustedCertificate.string());
  impl_->context.set_verify_mode(net::ssl::verify_peer);
}

TlsClientContext::~TlsClientContext() = default;

HttpReply httpGet(unsigned short port, const std::string& target, const Headers& headers) {
  net::io_context ioc;
  tcp::socket socket(ioc);
  socket.connect(loopback(port));
  net::write(socket, net::buffer(httpRequest(port, target, headers)));
  return readHttpReply(socket);
}

HttpReply httpsGet(unsigned short port, TlsClientContext& tls, const std::string& target, const Headers& headers) {
  net::io_context ioc;
  beast::ssl_stream<beast::tcp_stream> stream(ioc, tls.impl().context);
  beast::get_lowest_layer(stream).connect(loopback(port));
  beast::get_lowest_layer(stream).expires_after(kReplyTimeout);
  stream.handshake(net::ssl::stream_base::client);
  net::write(stream, net::buffer(httpRequest(port, target, headers)));
  return readHttpReply(stream);
}

/// What WsClient does, over either stream.
struct WsClient::Impl {
  virtual ~Impl() = default;
  virtual beast::error_code write(const std::string& text) = 0;
  virtual std::optional<Message> read() = 0;
  virtual CloseReason reason() const = 0;
  virtual void drop() = 0;
  virtual void close() = 0;
  virtual void vanish() = 0;
  beast::error_code lastError;
};

namespace {

/// `Stream` is the layers below the WebSocket: beast::tcp_stream, or an ssl_stream over one.
template <typename Stream>
class StreamClient final : public WsClient::Impl {
public:
  template <typename... StreamArgs>
  StreamClient(unsigned short port, const std::string& target, const Headers& headers,
               const std::function<void(Stream&)>& ready, StreamArgs&&... args)
      : ws_(ioc_, std::forward<StreamArgs>(args)...) {
    beast::get_lowest_layer(ws_).connect(loopback(port));
    if (ready) ready(ws_.next_layer());
    ws_.set_option(websocket::stream_base::decorator([headers](websocket::request_type& request) {
      for (const auto& [name, value] : headers) request.set(name, value);
    }));
    ws_.handshake("127.0.0.1:" + std::to_string(port), target);
  }

  beast::error_code write(const std::string& text) override {
    beast::error_code ec;
    ws_.text(true);
    ws_.write(net::buffer(text), ec);
    return ec;
  }

  std::optional<Message> read() override {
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
    lastError = ec;
    if (ec) return std::nullopt;
    return Message{ws_.got_binary(), beast::buffers_to_string(buffer.data())};
  }

  CloseReason reason() const override {
    const auto& reason = ws_.reason();
    return CloseReason{static_cast<int>(reason.code), std::string(reason.reason.c_str())};
  }

  void drop() override { beast::get_lowest_layer(ws_).close(); }

  void close() override {
    beast::error_code ec;
    ws_.close(websocket::close_code::normal, ec);
  }

  void vanish() override {
    auto& socket = beast::get_lowest_layer(ws_).socket();
    beast::error_code ec;
    socket.set_option(net::socket_base::linger(true, 0), ec);
    socket.close(ec);
  }

private:
  net::io_context ioc_;
  websocket::stream<Stream> ws_;
};

using TlsStream = beast::ssl_stream<beast::tcp_stream>;

} // namespace

WsClient::WsClient(unsigned short port, const std::string& target, const Headers& headers)
    : impl_(std::make_unique<StreamClient<beast::tcp_stream>>(port, target, headers, nullptr)) {}

WsClient::WsClient(unsigned short port, TlsClientContext& tls, const std::string& target)
    : impl_(std::make_unique<StreamClient<TlsStream>>(
          port, target, Headers{}, [](TlsStream& stream) { stream.handshake(net::ssl::stream_base::client); },
          tls.impl().context)) {}

WsClient::~WsClient() = default;

void WsClient::send(const std::string& text) {
  const auto ec = impl_->write(text);
  if (ec) throw boost::system::system_error(ec, "WebSocket write");
}

boost::system::error_code WsClient::trySend(const std::string& text) { return impl_->write(text); }

std::optional<Message> WsClient::read() { return impl_->read(); }

std::optional<nlohmann::json> WsClient::readText(const std::string& type) {
  for (int i = 0; i < 64; ++i) { // bound: far more than any exchange here sends in between
    auto message = read();
    if (!message) return std::nullopt;
    if (message->binary) continue;
    auto j = nlohmann::json::parse(message->data);
    if (j.at("type") == type) return j;
  }
  return std::nullopt;
}

std::optional<std::string> WsClient::readFrame() {
  for (int i = 0; i < 64; ++i) {
    auto message = read();
    if (!message) return std::nullopt;
    if (message->binary) return message->data;
  }
  return std::nullopt;
}

boost::system::error_code WsClient::lastError() const { return impl_->lastError; }
bool WsClient::closedByServer() const { return impl_->lastError == websocket::error::closed; }
CloseReason WsClient::closeReason() const { return impl_->reason(); }
void WsClient::drop() { impl_->drop(); }
void WsClient::close() { impl_->close(); }
void WsClient::vanish() { impl_->vanish(); }

} // namespace apbr::test
