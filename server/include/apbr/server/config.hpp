#pragma once
// The server's configuration (config/server.json): every key also a command-line flag of
// apbr-server. Unknown keys and values out of range are errors at start, never ignored.
#include <nlohmann/json_fwd.hpp>

#include <algorithm>
#include <cstdint>
#include <filesystem>
#include <map>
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
  /// No message (an ack counts) from an admitted client for this long: warned, then closed
  /// (protocol README 4: the warning idleWarningLeadSeconds() before the close).
  double idleTimeoutSeconds = 300.0;
  /// No hello this long after the WebSocket opened: closed, so that a silent connection does not
  /// hold its address's slot (Beast bounds the upgrade itself, 30 s).
  double helloTimeoutSeconds = 10.0;
  int jpegQualityMoving = 75;
  int jpegQualityStill = 95;
  double resolutionScaleMoving = 0.5;           // of the width and height while the view moves
  std::int64_t particleCacheMb = 128;           // each session's particle-set cache (host RAM)
  bool lod = true; // levels of detail: frames draw the coarsest level the view needs; false: level 0
  std::int64_t brickCacheMb = 256;              // each open dataset's brick cache (host RAM), shared by its sessions
  double datasetRescanSeconds = 10.0;           // data roots scanned again when asked after this long; 0: never
  std::int64_t maxMessageBytes = std::int64_t{1} << 20;
  int maxUnackedFrames = 2;
  int maxMessagesPerSecond = 240;               // per session (protocol README 8)
  int maxImageSize = 4096;                      // largest frame width or height, pixels
  std::filesystem::path staticRoot;             // empty: the built-in default (the web client)
  std::string logLevel = "info";                // spdlog level names
  /// The render back end (server/README.md "Back ends"): "auto" (GL on a hardware GPU, else the
  /// CPU back end), "gpu" (GL on the device `gpu` names) or "cpu".
  std::string backend = "auto";
  /// The GL device: "any", "hardware" or "software" (Mesa's llvmpipe). With backend "auto" only
  /// "software" puts the GL back end on llvmpipe; without a hardware GPU "auto" takes the CPU.
  std::string gpu = "any";
  /// Sessions rendering at once on the CPU back end, each frame on the shared thread pool
  /// (server/src/render_worker.hpp); 0: one per session up to 8. The GL back end has one
  /// context, so one render thread, whatever this says.
  int renderWorkers = 0;
  /// The GL turn's slice deadline, ms (server/src/render_worker.hpp): a frame sharing the one
  /// context hands it over about this often; I-PBR strips are sized by their measured time to it.
  double sliceDeadlineMs = 50.0;
  /// CPU back end: frames take turns on the thread pool slice by slice, as GL frames do on the
  /// context (the CPU turn, server/src/render_worker.hpp), so render_shares apportion the pool's
  /// time; false: they share the pool at once, equally, unless render_shares are given
  /// (cpuTurnInEffect).
  bool cpuTurn = false;
  /// Shares of the render time by client address (the address max_sessions_per_address counts:
  /// the peer's, or X-Forwarded-For's first with trust_forwarded_for): sessions are served time
  /// in proportion to their shares; an address not listed has share 1. Set by the operator
  /// only: nothing a client sends changes its share.
  std::map<std::string, double> renderShares;
  /// The share of a session from this address.
  double renderShare(const std::string& address) const {
    const auto it = renderShares.find(address);
    return it == renderShares.end() ? 1.0 : it->second;
  }

  // Security (server/README.md "Security").
  /// A file holding the token that /ws, /api/* and /metrics require (whitespace around it
  /// trimmed); empty: no token. APBR_AUTH_TOKEN in the environment overrides it (loadAuthToken).
  std::filesystem::path authTokenFile;
  /// The token itself, read by loadAuthToken() at start, never from the JSON and never logged.
  std::string authToken;
  /// Exact origins ("https://viz.example.org") whose pages may open sessions and call the API;
  /// "*" allows any. A request without Origin (a tool) and a same-origin page are always allowed.
  std::vector<std::string> allowedOrigins;
  /// WebSocket connections at once per client address; 0: derived, half the sessions the
  /// budgets admit (sessionsAdmitted() / 2, at least 1), so that one address cannot take them all.
  int maxSessionsPerAddress = 0;
  /// false: the client address is the peer's; true: the first address of X-Forwarded-For (only
  /// behind a proxy that sets it, such as the ingress: anyone else could forge it).
  bool trustForwardedFor = false;
  /// PEM files; both or neither. Set: the port serves HTTPS and WSS only.
  std::filesystem::path tlsCertFile;
  std::filesystem::path tlsKeyFile;

  /// Throws ConfigError naming the first value outside its range.
  void validate() const;

  /// The sessions admitted at once: max_sessions, or fewer when the GPU budget runs out first
  /// (each takes session_budget_mb, the last one what is left).
  int sessionsAdmitted() const {
    const std::int64_t byBudget = (gpuBudgetMb + sessionBudgetMb - 1) / sessionBudgetMb;
    return static_cast<int>(std::min<std::int64_t>(maxSessions, byBudget));
  }
  /// max_sessions_per_address as configured, or derived from the budgets when it is 0.
  int sessionsPerAddress() const {
    return maxSessionsPerAddress > 0 ? maxSessionsPerAddress : std::max(1, sessionsAdmitted() / 2);
  }
  /// How long before the idle close the warning comes: 30 s, or half the timeout when shorter.
  double idleWarningLeadSeconds() const { return std::min(30.0, idleTimeoutSeconds / 2.0); }
  /// Whether the CPU back end takes turns: asked for, or shares given, which frames sharing the
  /// pool at once would not honour (an operator who sets shares means them to apply).
  bool cpuTurnInEffect() const { return cpuTurn || !renderShares.empty(); }
};

/// The shortest token accepted: shorter ones are guessable.
inline constexpr std::size_t kMinAuthTokenLength = 16;

/// Sets config.authToken from APBR_AUTH_TOKEN when that is set and non-empty, else from
/// authTokenFile (trimmed) when one is named. ConfigError when the file cannot be read or the
/// token is shorter than kMinAuthTokenLength; the message never contains the token.
void loadAuthToken(ServerConfig& config);

/// Reads the keys of `j` over `config`. Relative paths are taken relative to `baseDir` (the
/// config file's folder). Throws ConfigError for unknown keys and wrong types.
void applyConfigJson(const nlohmann::json& j, const std::filesystem::path& baseDir, ServerConfig& config);
/// Reads a config file over `config` (ConfigError if it cannot be read or parsed).
void applyConfigFile(const std::filesystem::path& file, ServerConfig& config);

} // namespace apbr::server
