// The client library's HTTP side: the URL of a server, one GET, the Prometheus text, and the
// sampler that reads /metrics over one keep-alive connection during a run.
#include "client_internal.hpp"

#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>

#include <charconv>
#include <cstdlib>
#include <optional>
#include <sstream>

namespace apbr::client {

namespace beast = boost::beast;
namespace http = beast::http;
using detail::Clock;
namespace net = detail::net;
using detail::tcp;

Endpoint parseUrl(const std::string& url) {
  std::string_view rest(url);
  std::size_t scheme = rest.find("://");
  if (scheme == std::string_view::npos) throw std::invalid_argument("'" + url + "': expected ws://HOST:PORT/PATH");
  const auto name = rest.substr(0, scheme);
  if (name != "ws" && name != "http")
    throw std::invalid_argument("'" + url + "': only ws:// and http:// are supported (no TLS)");
  rest.remove_prefix(scheme + 3);
  const auto slash = rest.find('/');
  const auto authority = rest.substr(0, slash);
  Endpoint endpoint;
  endpoint.target = slash == std::string_view::npos ? "/" : std::string(rest.substr(slash));
  const auto colon = authority.rfind(':');
  if (colon == std::string_view::npos || colon == 0 || colon + 1 == authority.size())
    throw std::invalid_argument("'" + url + "': expected HOST:PORT");
  endpoint.host = std::string(authority.substr(0, colon));
  endpoint.port = std::string(authority.substr(colon + 1));
  int port = 0;
  const auto [end, ec] = std::from_chars(endpoint.port.data(), endpoint.port.data() + endpoint.port.size(), port);
  if (ec != std::errc() || end != endpoint.port.data() + endpoint.port.size() || port < 1 || port > 65535)
    throw std::invalid_argument("'" + url + "': the port must be 1..65535");
  return endpoint;
}

std::map<std::string, double> parsePrometheus(std::string_view text) {
  std::map<std::string, double> values;
  std::istringstream in{std::string(text)};
  std::string line;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    const auto space = line.find(' ');
    if (space == std::string::npos) continue;
    const auto name = line.substr(0, space);
    if (name.find('{') != std::string::npos) continue; // labelled series: the tools read none
    try {
      std::size_t used = 0;
      const double v = std::stod(line.substr(space + 1), &used);
      values[name] = v;
    } catch (const std::exception&) {
      // A line that is not "name number" is not ours to judge; the gauges we need are checked.
    }
  }
  return values;
}

std::string authToken(const std::string& option) {
  if (!option.empty()) return option;
  const char* environment = std::getenv("APBR_AUTH_TOKEN");
  return environment ? std::string(environment) : std::string();
}

std::string httpGet(const Endpoint& endpoint, double timeoutSeconds) {
  const std::string where = "http://" + endpoint.host + ":" + endpoint.port + endpoint.target;
  try {
    net::io_context ioc;
    tcp::resolver resolver(ioc);
    beast::tcp_stream stream(ioc);
    stream.expires_after(std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(timeoutSeconds)));
    stream.connect(resolver.resolve(endpoint.host, endpoint.port));
    http::request<http::empty_body> request{http::verb::get, endpoint.target, 11};
    request.set(http::field::host, endpoint.host);
    if (!endpoint.token.empty()) request.set(http::field::authorization, "Bearer " + endpoint.token);
    http::write(stream, request);
    beast::flat_buffer buffer;
    http::response_parser<http::string_body> parser;
    parser.body_limit(protocol::kMaxServerMessageBytes);
    http::read(stream, buffer, parser);
    beast::error_code ignored;
    stream.socket().shutdown(tcp::socket::shutdown_both, ignored);
    if (parser.get().result() != http::status::ok)
      throw std::runtime_error("HTTP " + std::to_string(parser.get().result_int()));
    return parser.get().body();
  } catch (const std::exception& e) {
    throw std::runtime_error("GET " + where + ": " + e.what());
  }
}

namespace detail {

namespace {

constexpr auto kMetricsRequestTimeout = std::chrono::seconds(2);
constexpr std::uint64_t kMaxMetricsBodyBytes = 1 << 20;

/// GET /metrics over one keep-alive connection, every interval, until no session is left.
class MetricsSampler : public std::enable_shared_from_this<MetricsSampler> {
public:
  MetricsSampler(net::io_context& ioc, Endpoint endpoint, double interval, MetricsResult& result,
                 std::shared_ptr<RunState> run)
      : resolver_(net::make_strand(ioc)), stream_(resolver_.get_executor()), timer_(resolver_.get_executor()),
        endpoint_(std::move(endpoint)), interval_(seconds(interval)), result_(result), run_(std::move(run)) {}

  void start() {
    net::dispatch(resolver_.get_executor(), [self = shared_from_this()] {
      self->started_ = Clock::now();
      self->next_ = self->started_;
      self->sample();
    });
  }

private:
  void sample() {
    if (run_->activeSessions.load() <= 0) return;
    if (!connected_) {
      resolver_.async_resolve(endpoint_.host, endpoint_.port, [self = shared_from_this()](beast::error_code ec, auto results) {
        if (ec) return self->failed("resolve: " + ec.message());
        self->stream_.expires_after(kMetricsRequestTimeout);
        self->stream_.async_connect(results, [self](beast::error_code e, auto) {
          if (e) return self->failed("connect: " + e.message());
          self->connected_ = true;
          self->request();
        });
      });
      return;
    }
    request();
  }

  void request() {
    request_ = {http::verb::get, endpoint_.target, 11};
    request_.set(http::field::host, endpoint_.host);
    if (!endpoint_.token.empty()) request_.set(http::field::authorization, "Bearer " + endpoint_.token);
    request_.keep_alive(true);
    stream_.expires_after(kMetricsRequestTimeout);
    http::async_write(stream_, request_, [self = shared_from_this()](beast::error_code ec, std::size_t) {
      if (ec) return self->failed("write: " + ec.message());
      self->parser_.emplace();
      self->parser_->body_limit(kMaxMetricsBodyBytes);
      http::async_read(self->stream_, self->buffer_, *self->parser_, [self](beast::error_code e, std::size_t) {
        if (e) return self->failed("read: " + e.message());
        self->onResponse();
      });
    });
  }

  void onResponse() {
    const auto& response = parser_->get();
    if (response.result() != http::status::ok) {
      failed("HTTP " + std::to_string(response.result_int()));
    } else {
      const auto values = parsePrometheus(response.body());
      const auto used = values.find("apbr_gpu_budget_used_bytes");
      const auto total = values.find("apbr_gpu_budget_bytes");
      const auto sessions = values.find("apbr_sessions");
      if (used == values.end() || total == values.end() || sessions == values.end()) {
        failed("the answer lacks apbr_gpu_budget_used_bytes, apbr_gpu_budget_bytes or apbr_sessions");
      } else if (result_.samples.size() < kMaxMetricsSamples) {
        result_.samples.push_back({since(started_), sessions->second, used->second, total->second});
      }
      if (!response.keep_alive()) reconnect();
    }
    wait();
  }

  void failed(const std::string& why) {
    ++result_.failures;
    result_.lastFailure = why;
    reconnect();
    wait();
  }

  void reconnect() {
    beast::error_code ignored;
    stream_.socket().close(ignored);
    buffer_.clear();
    connected_ = false;
  }

  /// The next sample at the next tick of the interval, not interval after this one: a slow answer
  /// does not stretch the period.
  void wait() {
    const auto now = Clock::now();
    do next_ += interval_;
    while (next_ <= now);
    timer_.expires_at(next_);
    timer_.async_wait([self = shared_from_this()](beast::error_code ec) {
      if (!ec) self->sample();
    });
  }

  tcp::resolver resolver_;
  beast::tcp_stream stream_;
  net::steady_timer timer_;
  Endpoint endpoint_;
  Clock::duration interval_;
  MetricsResult& result_;
  std::shared_ptr<RunState> run_;
  beast::flat_buffer buffer_;
  http::request<http::empty_body> request_;
  std::optional<http::response_parser<http::string_body>> parser_;
  Clock::time_point started_{}, next_{};
  bool connected_ = false;
};

} // namespace

std::function<void()> makeMetricsSampler(net::io_context& ioc, Endpoint endpoint, double interval,
                                         MetricsResult& result, std::shared_ptr<RunState> run) {
  auto sampler = std::make_shared<MetricsSampler>(ioc, std::move(endpoint), interval, result, std::move(run));
  return [sampler] { sampler->start(); };
}

} // namespace detail

} // namespace apbr::client
