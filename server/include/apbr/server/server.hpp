#pragma once
// The APBR server (DESIGN.md 3): HTTP (static client files, /api/datasets, /healthz, /metrics)
// and WebSocket sessions (/ws, protocol/README.md) on one port, with one render worker thread.
#include "apbr/server/config.hpp"

#include <cstdint>
#include <memory>
#include <string>

namespace apbr::server {

class Server {
public:
  /// Validates the config, scans the data roots and binds (ConfigError, or std::system_error
  /// when the address cannot be bound). Serving starts with start().
  explicit Server(const ServerConfig& config);
  ~Server(); // stop()
  Server(const Server&) = delete;
  Server& operator=(const Server&) = delete;

  /// Starts `threads` network threads (1..64) and returns.
  void start(int threads = 2);
  /// Closes every connection, stops the render worker and the network threads. Idempotent.
  void stop();

  std::string address() const;
  unsigned short port() const; // the bound port (config port 0: the one the system picked)
  /// GPU bytes charged to the server's account now, over all sessions.
  std::int64_t gpuBytesUsed() const;
  int sessionCount() const;

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::server
