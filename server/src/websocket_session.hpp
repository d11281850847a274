#pragma once
// The WebSocket transport of one session (Beast's websocket_session): reads, the one write in
// flight with its bounded queue, the message rate limit, the idle timeout, the close. What the
// messages mean is the SessionController's.
#include "access.hpp"
#include "beast.hpp"
#include "client_frame_scanner.hpp"
#include "shared_state.hpp"

#include <memory>
#include <optional>
#include <span>
#include <string>
#include <utility>
#include <variant>

namespace apbr::server {

/// A stream layer between Beast's WebSocket and the connection that runs the client's bytes
/// through a ClientFrameScanner as they are read (client_frame_scanner.hpp says why); writes
/// pass untouched.
template <typename Next>
class ClientFrameFilter {
public:
  using next_layer_type = Next;
  using executor_type = typename Next::executor_type;

  template <typename... Args>
  explicit ClientFrameFilter(Args&&... args) : next_(std::forward<Args>(args)...) {}

  next_layer_type& next_layer() noexcept { return next_; }
  const next_layer_type& next_layer() const noexcept { return next_; }
  executor_type get_executor() noexcept { return next_.get_executor(); }
  ClientFrameScanner& scanner() noexcept { return scanner_; }

  template <typename MutableBuffers, typename Handler>
  void async_read_some(const MutableBuffers& buffers, Handler&& handler) {
    auto executor = net::get_associated_executor(handler, get_executor());
    next_.async_read_some(buffers, net::bind_executor(executor, [this, buffers, handler = std::forward<Handler>(handler)](
                                                                    beast::error_code ec, std::size_t n) mutable {
      for (const auto buffer : beast::buffers_prefix(n, buffers))
        scanner_.scan(std::span(static_cast<unsigned char*>(buffer.data()), buffer.size()));
      std::move(handler)(ec, n);
    }));
  }

  template <typename ConstBuffers, typename Handler>
  void async_write_some(const ConstBuffers& buffers, Handler&& handler) {
    next_.async_write_some(buffers, std::forward<Handler>(handler));
  }

private:
  Next next_;
  ClientFrameScanner scanner_;
};

/// Beast's WebSocket closes the layer below through these (found by argument-dependent lookup).
template <typename Next>
void teardown(beast::role_type role, ClientFrameFilter<Next>& stream, beast::error_code& ec) {
  using beast::websocket::teardown;
  teardown(role, stream.next_layer(), ec);
}
template <typename Next, typename Handler>
void async_teardown(beast::role_type role, ClientFrameFilter<Next>& stream, Handler&& handler) {
  using beast::websocket::async_teardown;
  async_teardown(role, stream.next_layer(), std::forward<Handler>(handler));
}

/// The WebSocket over plain TCP or over TLS. The session is written once against this: the few
/// calls that touch the stream visit the one it holds, where templating the session over the
/// stream type would compile it twice for no difference in behaviour.
class WebSocketStream {
public:
  using Plain = websocket::stream<ClientFrameFilter<beast::tcp_stream>>;
  using Tls = websocket::stream<ClientFrameFilter<TlsStream>>;

  explicit WebSocketStream(tcp::socket&& socket) : stream_(std::in_place_type<Plain>, std::move(socket)) {}
  explicit WebSocketStream(TlsStream&& stream) : stream_(std::in_place_type<Tls>, std::move(stream)) {}

  net::any_io_executor get_executor() {
    return std::visit([](auto& ws) { return net::any_io_executor(ws.get_executor()); }, stream_);
  }
  /// Calls f(ws) with the stream it holds.
  template <typename F> decltype(auto) visit(F&& f) { return std::visit(std::forward<F>(f), stream_); }
  /// The oldest message whose first frame header has been read and that was not taken yet.
  std::optional<MessageStart> takeMessageStart() {
    return std::visit([](auto& ws) { return ws.next_layer().scanner().takeMessageStart(); }, stream_);
  }
  bool isMessageDone() const {
    return std::visit([](const auto& ws) { return ws.is_message_done(); }, stream_);
  }
  /// Drops the connection at once (no close handshake), as for a client that does not read.
  void closeSocket() {
    std::visit([](auto& ws) { beast::get_lowest_layer(ws).close(); }, stream_);
  }

private:
  std::variant<Plain, Tls> stream_;
};

/// Accepts the upgrade `request` and runs the session. `address`: the client address the
/// connection is counted against (AddressCounter), empty when not counted. `refused`: the
/// session sends this refusal as its only message and closes (protocol README 10: accepted,
/// error, close 1008).
void startWebSocketSession(WebSocketStream&& ws, std::shared_ptr<SharedState> state, std::string address,
                           http::request<http::string_body> request, std::optional<AccessRefusal> refused);

} // namespace apbr::server
