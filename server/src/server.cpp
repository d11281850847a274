// The server's parts, in the order they are made and the reverse of the order they go: the
// render worker, the shared state, the network (server/README.md "Inside").
#include "apbr/server/server.hpp"

#include "listener.hpp"
#include "render_worker.hpp"
#include "shared_state.hpp"

namespace apbr::server {

struct Server::Impl {
  explicit Impl(const ServerConfig& config)
      : worker(config.gpuBudgetMb << 20, config.maxSessions, *renderer::parseBackendChoice(config.backend),
               *renderer::parseGpuPreference(config.gpu), config.renderWorkers, config.sliceDeadlineMs / 1000.0,
               config.cpuTurnInEffect()),
        state(std::make_shared<SharedState>(config, worker)),
        network(config, state) {}

  // Declaration order is destruction order reversed: the network (and with it every session,
  // which releases its worker slot) goes before the worker and its GPU accounts.
  RenderWorker worker;
  std::shared_ptr<SharedState> state;
  Network network;
  bool stopped = false;
};

Server::Server(const ServerConfig& config) {
  config.validate();
  impl_ = std::make_unique<Impl>(config);
}

Server::~Server() { stop(); }

void Server::start(int threads) {
  if (threads < 1 || threads > 64) throw ConfigError("network threads must be in 1..64");
  impl_->network.start(threads);
}

void Server::stop() {
  if (!impl_ || impl_->stopped) return;
  impl_->stopped = true;
  impl_->network.closeListener();
  impl_->worker.stop(); // no result callbacks after this
  impl_->state->stopBackground();
  impl_->network.stop();
}

std::string Server::address() const { return impl_->network.address(); }
unsigned short Server::port() const { return impl_->network.port(); }
std::int64_t Server::gpuBytesUsed() const { return impl_->worker.usedBytes(); }
int Server::sessionCount() const { return impl_->state->sessions(); }

} // namespace apbr::server
