#include "http_session.hpp"

#include "http_routes.hpp"
#include "websocket_session.hpp"

#include <chrono>
#include <optional>
#include <string>

namespace apbr::server {

namespace {

// Written bounds (STYLE.md habit 8).
constexpr auto kHttpTimeout = std::chrono::seconds(30);   // one request read or response write, a TLS handshake
constexpr std::uint64_t kMaxRequestBodyBytes = 64 * 1024; // the API takes no bodies

using Request = http::request<http::string_body>;
using Response = http::response<http::string_body>;

RequestHeaders headersOf(const Request& request) {
  return {view(request.target()), view(request[http::field::origin]), view(request[http::field::host]),
          view(request[http::field::authorization])};
}

std::unique_ptr<Response> responseOf(HttpReply reply) {
  auto res = std::make_unique<Response>(static_cast<http::status>(reply.status), 11);
  res->set(http::field::server, "apbr-server " APBR_VERSION);
  res->set(http::field::content_type, reply.contentType);
  if (reply.status == 401) res->set(http::field::www_authenticate, "Bearer realm=\"apbr\"");
  res->body() = std::move(reply.body);
  return res;
}

/// One HTTP connection over `Stream`: beast::tcp_stream, or TlsStream when the server has a
/// certificate (then the same port speaks HTTPS and WSS only). A template because the two
/// differ in construction, handshake, shutdown and the hand-over to the WebSocket, all small.
template <typename Stream> class HttpSession : public std::enable_shared_from_this<HttpSession<Stream>> {
  static constexpr bool kTls = std::is_same_v<Stream, TlsStream>;

public:
  HttpSession(tcp::socket&& socket, std::shared_ptr<SharedState> state) requires(!kTls)
      : stream_(std::move(socket)), state_(std::move(state)) {}
  HttpSession(tcp::socket&& socket, ssl::context& context, std::shared_ptr<SharedState> state) requires kTls
      : stream_(std::move(socket), context),
        state_(std::move(state)) {}

  void run() {
    net::dispatch(stream_.get_executor(), [self = this->shared_from_this()] {
      if constexpr (kTls) {
        beast::get_lowest_layer(self->stream_).expires_after(kHttpTimeout);
        self->stream_.async_handshake(ssl::stream_base::server,
                                      beast::bind_front_handler(&HttpSession::onHandshake, self));
      } else {
        self->doRead();
      }
    });
  }

private:
  void onHandshake(beast::error_code ec) {
    if (ec) {
      // A plain-HTTP client on the TLS port, or a bad client: this connection ends, nothing else.
      state_->metrics().refuse(Refusal::TlsHandshake);
      return fail(ec, "tls handshake");
    }
    doRead();
  }

  void doRead() {
    parser_.emplace();
    parser_->body_limit(kMaxRequestBodyBytes);
    beast::get_lowest_layer(stream_).expires_after(kHttpTimeout);
    http::async_read(stream_, buffer_, *parser_,
                     beast::bind_front_handler(&HttpSession::onRead, this->shared_from_this()));
  }

  /// Ends the connection after the last response: TLS says close_notify first.
  void shutdown() {
    if constexpr (kTls) {
      beast::get_lowest_layer(stream_).expires_after(kHttpTimeout);
      stream_.async_shutdown([self = this->shared_from_this()](beast::error_code e) {
        if (e && e != net::ssl::error::stream_truncated) fail(e, "tls shutdown");
      });
    } else {
      beast::error_code ec;
      stream_.socket().shutdown(tcp::socket::shutdown_send, ec);
    }
  }

  void onRead(beast::error_code ec, std::size_t) {
    if (ec == http::error::end_of_stream) return shutdown();
    if (ec) return fail(ec, "http read");
    const auto& request = parser_->get();
    if (websocket::is_upgrade(request)) {
      const auto target = request.target();
      if (target == "/ws" || target.starts_with("/ws?")) {
        beast::get_lowest_layer(stream_).expires_never(); // the websocket stream has its own timeouts
        return upgrade();
      }
    }
    const auto headers = headersOf(request);
    try {
      response_ = responseOf(route(*state_, request.method() == http::verb::get, headers));
    } catch (const std::exception& e) {
      // The path only: the query may hold the token.
      spdlog::error("http {}: {}", std::string(headers.target.substr(0, headers.target.find('?'))), e.what());
      response_ = responseOf(textReply(500, "internal error\n"));
    }
    response_->version(request.version());
    response_->keep_alive(request.keep_alive());
    response_->prepare_payload();
    http::async_write(stream_, *response_, beast::bind_front_handler(&HttpSession::onWrite, this->shared_from_this()));
  }

  /// The client address a connection counts against (max_sessions_per_address).
  std::string clientAddress(const Request& request) {
    if (state_->config().trustForwardedFor) {
      beast::error_code ec;
      const auto address =
          net::ip::make_address(std::string(firstForwardedAddress(view(request["X-Forwarded-For"]))), ec);
      if (!ec) return address.to_string();
    }
    beast::error_code ec;
    const auto peer = beast::get_lowest_layer(stream_).socket().remote_endpoint(ec);
    return ec ? std::string("unknown") : peer.address().to_string();
  }

  /// Hands the connection to a WebSocket session: admitted, or refused with the reason as its
  /// one message (protocol README 10: accepted, error, close 1008).
  void upgrade() {
    auto request = parser_->release();
    std::optional<AccessRefusal> refused;
    std::string counted;
    if (auto refusal = state_->checkAccess(headersOf(request))) {
      spdlog::warn("websocket refused ({}): {}", refusalName(refusal->reason), refusal->message);
      refused = std::move(refusal);
    } else {
      const auto address = clientAddress(request);
      if (state_->addresses().claim(address)) {
        counted = address;
      } else {
        const auto limit = std::to_string(state_->addresses().limit());
        spdlog::warn("websocket refused (address_limit): {} already has {} connections", address, limit);
        refused = AccessRefusal{Refusal::AddressLimit, protocol::ErrorCode::ServerFull, 503,
                                "the server is full for this client address: it already has " + limit +
                                    " sessions (max_sessions_per_address)"};
      }
    }
    auto ws = [&] {
      if constexpr (kTls)
        return WebSocketStream(std::move(stream_));
      else
        return WebSocketStream(stream_.release_socket());
    }();
    startWebSocketSession(std::move(ws), state_, std::move(counted), std::move(request), std::move(refused));
  }

  void onWrite(beast::error_code ec, std::size_t) {
    if (ec) return fail(ec, "http write");
    if (!response_->keep_alive()) return shutdown();
    response_.reset();
    doRead();
  }

  Stream stream_;
  beast::flat_buffer buffer_; // bounded by the parser's header and body limits
  std::shared_ptr<SharedState> state_;
  std::optional<http::request_parser<http::string_body>> parser_;
  std::unique_ptr<Response> response_; // the one write in flight
};

} // namespace

void startHttpSession(tcp::socket&& socket, std::shared_ptr<SharedState> state, ssl::context* tls) {
  if (tls)
    std::make_shared<HttpSession<TlsStream>>(std::move(socket), *tls, std::move(state))->run();
  else
    std::make_shared<HttpSession<beast::tcp_stream>>(std::move(socket), std::move(state))->run();
}

} // namespace apbr::server
