#pragma once
// What the client library's translation units share inside (session.cpp: the WebSocket sessions;
// http_client.cpp: the HTTP requests and the /metrics sampler): the Asio names, time helpers and
// the run's shared state. Both files include Beast; nothing outside the library includes this.
#include "apbr/client/session.hpp"

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core/error.hpp>

#include <atomic>
#include <chrono>
#include <functional>
#include <memory>

namespace apbr::client::detail {

namespace net = boost::asio;
using tcp = net::ip::tcp;
using Clock = std::chrono::steady_clock;

inline Clock::duration seconds(double s) {
  return std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(s));
}

inline double since(Clock::time_point start, Clock::time_point now = Clock::now()) {
  return std::chrono::duration<double>(now - start).count();
}

/// Shared by the sessions of one run: how many are still going (the metrics sampler stops at 0).
struct RunState {
  std::atomic<int> activeSessions{0};
};

/// Makes a sampler of `endpoint`'s /metrics every `interval` seconds into `result` until no
/// session of `run` is left; the function returned starts it (SessionRunner::run).
std::function<void()> makeMetricsSampler(net::io_context& ioc, Endpoint endpoint, double interval,
                                         MetricsResult& result, std::shared_ptr<RunState> run);

} // namespace apbr::client::detail
