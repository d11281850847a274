#pragma once
// The Beast and Asio types the transport files share (listener, HTTP session, WebSocket
// session); nothing else in the server includes Beast, which compiles slowly.
#include <boost/asio/dispatch.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/ssl.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include <cstdint>
#include <exception>
#include <spdlog/spdlog.h>
#include <string_view>

namespace apbr::server {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
namespace ssl = net::ssl;
using tcp = net::ip::tcp;
using TlsStream = beast::ssl_stream<beast::tcp_stream>;

/// Benign codes (the peer went away, the server is stopping) are not worth a log line above debug.
inline void fail(beast::error_code ec, const char* what) {
  if (ec == net::error::operation_aborted || ec == websocket::error::closed || ec == http::error::end_of_stream ||
      ec == net::error::eof || ec == net::error::connection_reset || ec == net::error::broken_pipe) {
    spdlog::debug("{}: {}", what, ec.message());
    return;
  }
  spdlog::warn("{}: {}", what, ec.message());
}

inline std::string_view view(beast::string_view text) { return {text.data(), text.size()}; }

/// Runs `f` and logs what it throws: no exception leaves an Asio handler (STYLE.md habit 6).
template <typename F> void guarded(std::uint64_t session, F&& f) {
  try {
    f();
  } catch (const std::exception& e) {
    spdlog::error("session {}: {}", session, e.what());
  }
}

} // namespace apbr::server
