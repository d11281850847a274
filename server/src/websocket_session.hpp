#pragma once
// The WebSocket transport of one session (Beast's websocket_session): reads, the one write in
// flight with its bounded queue, the message rate limit, the idle timeout, the close. What the
// messages mean is the SessionController's.
#include "access.hpp"
#include "beast.hpp"
#include "shared_state.hpp"

#include <memory>
#include <optional>
#include <string>
#include <utility>
#include <variant>

namespace apbr::server {

/// The WebSocket over plain TCP or over TLS. The session is written once against this: the few
/// calls that touch the stream visit the one it holds, where templating the session over the
/// stream type would compile it twice for no difference in behaviour.
class WebSocketStream {
public:
  using Plain = websocket::stream<beast::tcp_stream>;
  using Tls = websocket::stream<TlsStream>;

  explicit WebSocketStream(tcp::socket&& socket) : stream_(std::in_place_type<Plain>, std::move(socket)) {}
  explicit WebSocketStream(TlsStream&& stream) : stream_(std::in_place_type<Tls>, std::move(stream)) {}

  net::any_io_executor get_executor() {
    return std::visit([](auto& ws) { return net::any_io_executor(ws.get_executor()); }, stream_);
  }
  /// Calls f(ws) with the stream it holds.
  template <typename F> decltype(auto) visit(F&& f) { return std::visit(std::forward<F>(f), stream_); }
  bool gotText() const {
    return std::visit([](const auto& ws) { return ws.got_text(); }, stream_);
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
