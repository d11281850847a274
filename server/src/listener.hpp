#pragma once
// The network side of the server: the io_context and its threads, the TLS context, and the
// listener that accepts connections (Beast's listener). Declared without Beast; listener.cpp
// is the only file that sees the types.
#include "apbr/server/config.hpp"
#include "shared_state.hpp"

#include <memory>
#include <string>

namespace apbr::server {

class Network {
public:
  /// Binds (ConfigError for a bad address or TLS file, std::system_error when it cannot bind).
  Network(const ServerConfig& config, std::shared_ptr<SharedState> state);
  ~Network(); // the io_context and every connection with it
  Network(const Network&) = delete;
  Network& operator=(const Network&) = delete;

  /// Starts accepting and `threads` network threads.
  void start(int threads);
  /// Stops accepting; the connections go on.
  void closeListener();
  /// Stops the io_context and joins the threads.
  void stop();

  std::string address() const;
  unsigned short port() const;

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::server
