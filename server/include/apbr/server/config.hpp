#pragma once
// The server's configuration (config/server.json): every key also a command-line flag of
// apbr-server. Unknown keys and values out of range are errors at start, never ignored.
#include <nlohmann/json_fwd.hpp>

#include <cstdint>
#include <filesystem>
#include <stdexcept>
#include <string>
#include <vector>

namespace apbr::server {

/// A configuration that cannot be used: the server refuses to start and says why.
class ConfigError : public std::runtime_error {
public:
  using std::runtime_error::runtime_error;
};

struct ServerConfig {
  std::string bind = "127.0.0.1";
  int port = 8080;                             // 0: the system picks a free port
  std::vector<std::filesystem::path> dataRoots; // empty: serve the generated sample
  std::int64_t gpuBudgetMb = 2048;              // all sessions together
  std::int64_t sessionBudgetMb = 512;           // each session, never more than the total has left
  int maxSessions = 16;
  double idleTimeoutSeconds = 600.0;            // no message from the client for this long: closed
  int jpegQualityMoving = 75;
  int jpegQualityStill = 95;
  double resolutionScaleMoving = 0.5;           // of the width and height while the view moves
  std::int64_t particleCacheMb = 128;           // each session's particle-set cache (host RAM)
  std::int64_t maxMessageBytes = std::int64_t{1} << 20;
  int maxUnackedFrames = 2;
  std::filesystem::path staticRoot;             // empty: the built-in default (the web client)
  std::string logLevel = "info";                // spdlog level names

  /// Throws ConfigError naming the first value outside its range.
  void validate() const;
};

/// Reads the keys of `j` over `config`. Relative paths are taken relative to `baseDir` (the
/// config file's folder). Throws ConfigError for unknown keys and wrong types.
void applyConfigJson(const nlohmann::json& j, const std::filesystem::path& baseDir, ServerConfig& config);
/// Reads a config file over `config` (ConfigError if it cannot be read or parsed).
void applyConfigFile(const std::filesystem::path& file, ServerConfig& config);

} // namespace apbr::server
