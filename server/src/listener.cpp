#include "listener.hpp"

#include "beast.hpp"
#include "http_session.hpp"

#include <boost/asio/io_context.hpp>
#include <thread>
#include <vector>

namespace apbr::server {

namespace {

class Listener : public std::enable_shared_from_this<Listener> {
public:
  /// `tls`: the server's certificate and key, or null for plain HTTP and WebSocket.
  Listener(net::io_context& ioc, const tcp::endpoint& endpoint, std::shared_ptr<SharedState> state, ssl::context* tls)
      : ioc_(ioc), acceptor_(net::make_strand(ioc)), state_(std::move(state)), tls_(tls) {
    acceptor_.open(endpoint.protocol());
    acceptor_.set_option(net::socket_base::reuse_address(true));
    acceptor_.bind(endpoint);
    acceptor_.listen(net::socket_base::max_listen_connections);
  }

  void run() { doAccept(); }
  void close() {
    net::post(acceptor_.get_executor(), [self = shared_from_this()] {
      beast::error_code ec;
      self->acceptor_.close(ec);
    });
  }
  tcp::endpoint endpoint() const { return acceptor_.local_endpoint(); }

private:
  void doAccept() {
    acceptor_.async_accept(net::make_strand(ioc_), beast::bind_front_handler(&Listener::onAccept, shared_from_this()));
  }

  void onAccept(beast::error_code ec, tcp::socket socket) {
    if (ec == net::error::operation_aborted) return;
    if (ec)
      fail(ec, "accept");
    else {
      // Frames go out as soon as written: with Nagle's rule a frame written while the previous
      // message's segment waits for the client's delayed ACK is held for it (about 40 ms on
      // Linux), which is most of a moving frame's time budget.
      beast::error_code ignored;
      socket.set_option(tcp::no_delay(true), ignored);
      startHttpSession(std::move(socket), state_, tls_);
    }
    doAccept();
  }

  net::io_context& ioc_;
  tcp::acceptor acceptor_;
  std::shared_ptr<SharedState> state_;
  ssl::context* tls_;
};

/// The TLS context of tls_cert_file and tls_key_file (ConfigError naming the file that fails).
std::unique_ptr<ssl::context> makeTlsContext(const ServerConfig& config) {
  auto context = std::make_unique<ssl::context>(ssl::context::tls_server);
  // TLS 1.2 and later only: the older versions have known attacks and no browser needs them.
  context->set_options(ssl::context::default_workarounds | ssl::context::no_sslv2 | ssl::context::no_sslv3 |
                       ssl::context::no_tlsv1 | ssl::context::no_tlsv1_1 | ssl::context::single_dh_use);
  beast::error_code ec;
  context->use_certificate_chain_file(config.tlsCertFile.string(), ec);
  if (ec) throw ConfigError("tls_cert_file '" + config.tlsCertFile.string() + "': " + ec.message());
  context->use_private_key_file(config.tlsKeyFile.string(), ssl::context::pem, ec);
  if (ec) throw ConfigError("tls_key_file '" + config.tlsKeyFile.string() + "': " + ec.message());
  return context;
}

} // namespace

struct Network::Impl {
  // Declaration order is destruction order reversed: the io_context (and with it every
  // session) goes before the TLS context its streams use.
  std::unique_ptr<ssl::context> tls;
  net::io_context ioc;
  std::shared_ptr<Listener> listener;
  std::vector<std::thread> threads;
};

Network::Network(const ServerConfig& config, std::shared_ptr<SharedState> state) : impl_(std::make_unique<Impl>()) {
  beast::error_code ec;
  const auto address = net::ip::make_address(config.bind, ec);
  if (ec) throw ConfigError("bind: '" + config.bind + "' is not an IP address");
  if (!config.tlsCertFile.empty()) impl_->tls = makeTlsContext(config);
  impl_->listener = std::make_shared<Listener>(
      impl_->ioc, tcp::endpoint(address, static_cast<unsigned short>(config.port)), std::move(state), impl_->tls.get());
}

Network::~Network() { stop(); }

void Network::start(int threads) {
  impl_->listener->run();
  for (int i = 0; i < threads; ++i)
    impl_->threads.emplace_back([this] {
      // Handlers catch their own exceptions; this is the last guard of the thread.
      for (;;) {
        try {
          impl_->ioc.run();
          return;
        } catch (const std::exception& e) {
          spdlog::error("network thread: {}", e.what());
        }
      }
    });
}

void Network::closeListener() { impl_->listener->close(); }

void Network::stop() {
  impl_->ioc.stop();
  for (auto& thread : impl_->threads) thread.join();
  impl_->threads.clear();
}

std::string Network::address() const { return impl_->listener->endpoint().address().to_string(); }
unsigned short Network::port() const { return impl_->listener->endpoint().port(); }

} // namespace apbr::server
