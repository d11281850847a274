// Everything that includes Boost.Beast, in one translation unit because Beast compiles slowly.
// The shape is the Beast examples' (advanced_server, chat-multi): listener -> http_session ->
// websocket_session, with shared_state; each connection on its own strand; do_read/on_read pairs;
// one write in flight with a bounded queue behind it.
#include "apbr/server/server.hpp"
#include "apbr/server/translate.hpp"

#include "render_worker.hpp"

#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/json_codec.hpp"
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/histogram.hpp"
#include "apbr/renderer/presets.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <boost/asio/dispatch.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/ssl.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <boost/asio/thread_pool.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/ssl.hpp>
#include <boost/beast/websocket.hpp>
#include <boost/beast/websocket/ssl.hpp>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <chrono>
#include <cmath>
#include <deque>
#include <fstream>
#include <map>
#include <mutex>
#include <sstream>
#include <thread>
#include <variant>

namespace apbr::server {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
namespace ssl = net::ssl;
using tcp = net::ip::tcp;
using TlsStream = beast::ssl_stream<beast::tcp_stream>;

namespace {

// Written bounds (STYLE.md habit 8).
constexpr auto kHttpTimeout = std::chrono::seconds(30);         // one request read or response write, a TLS handshake
constexpr std::uint64_t kMaxRequestBodyBytes = 64 * 1024;       // the API takes no bodies
constexpr std::uintmax_t kMaxStaticFileBytes = 64u << 20;       // the web client's largest bundle is far below
// A session stops reading while this many messages wait to be written (back-pressure on a client
// that sends faster than it reads); one message causes at most 2 replies.
constexpr std::size_t kReadPauseQueueLength = 16;
// The queue's bound: the read pause, plus the frames flow control allows (max_unacked_frames is
// at most 64) with a stats message each. A client this far behind is disconnected.
constexpr std::size_t kMaxQueuedMessages = kReadPauseQueueLength + 2 + 2 * 64;
constexpr auto kStatsInterval = std::chrono::milliseconds(250); // stats at most 4 a second
constexpr int kDefaultHistogramBins = 256;  // README 5.10, the histograms after open
// Histograms waiting per session: one per field after open, plus a few requests.
constexpr std::size_t kMaxPendingHistograms = protocol::kMaxFieldsPerDataset + 16;
// Steps named to the renderer as coming next while playing (its read-ahead hint); the renderer
// bounds what it prepares by its own prefetchSteps.
constexpr std::int64_t kPlaybackPrefetchSteps = 4;

/// Benign codes (the peer went away, the server is stopping) are not worth a log line above debug.
void fail(beast::error_code ec, const char* what) {
  if (ec == net::error::operation_aborted || ec == websocket::error::closed || ec == http::error::end_of_stream ||
      ec == net::error::eof || ec == net::error::connection_reset || ec == net::error::broken_pipe) {
    spdlog::debug("{}: {}", what, ec.message());
    return;
  }
  spdlog::warn("{}: {}", what, ec.message());
}

protocol::FieldType fieldType(renderer::ScalarType type) {
  switch (type) {
  case renderer::ScalarType::UInt8: return protocol::FieldType::UInt8;
  case renderer::ScalarType::UInt16: return protocol::FieldType::UInt16;
  case renderer::ScalarType::Int16: return protocol::FieldType::Int16;
  case renderer::ScalarType::Float32: return protocol::FieldType::Float32;
  }
  return protocol::FieldType::Float32;
}

protocol::DatasetDescription describe(const std::string& name, const renderer::DatasetInfo& info) {
  protocol::DatasetDescription d;
  d.name = name;
  d.description = info.description;
  d.dims = {info.grid.dims[0], info.grid.dims[1], info.grid.dims[2]};
  d.spacing = {info.grid.spacing.x, info.grid.spacing.y, info.grid.spacing.z};
  glm::dvec3 lo, hi;
  info.grid.worldBounds(lo, hi);
  d.boundsMin = {lo.x, lo.y, lo.z};
  d.boundsMax = {hi.x, hi.y, hi.z};
  for (const auto& field : info.fields)
    d.fields.push_back({field.name, fieldType(field.type), std::array<double, 2>{field.valueMin, field.valueMax}, field.units});
  d.steps = info.stepCount();
  d.timeValues = info.timeValues;
  for (const auto& mesh : info.meshes) d.meshes.push_back({mesh.name, {mesh.colour.r, mesh.colour.g, mesh.colour.b}, mesh.opacity});
  return d;
}

std::string mimeType(const std::filesystem::path& path) {
  static const std::map<std::string, std::string> types{
      {".html", "text/html; charset=utf-8"}, {".htm", "text/html; charset=utf-8"},
      {".css", "text/css; charset=utf-8"},   {".js", "text/javascript; charset=utf-8"},
      {".mjs", "text/javascript; charset=utf-8"}, {".json", "application/json"},
      {".map", "application/json"},          {".svg", "image/svg+xml"},
      {".png", "image/png"},                 {".jpg", "image/jpeg"},
      {".jpeg", "image/jpeg"},               {".ico", "image/vnd.microsoft.icon"},
      {".wasm", "application/wasm"},         {".txt", "text/plain; charset=utf-8"},
      {".woff2", "font/woff2"},              {".webmanifest", "application/manifest+json"}};
  auto ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  const auto it = types.find(ext);
  return it == types.end() ? "application/octet-stream" : it->second;
}

/// Percent-decodes a URL path; nothing when an escape is malformed or decodes to NUL.
std::optional<std::string> percentDecode(std::string_view in) {
  std::string out;
  for (std::size_t i = 0; i < in.size(); ++i) {
    if (in[i] != '%') {
      out += in[i];
      continue;
    }
    if (i + 2 >= in.size() || !std::isxdigit((unsigned char)in[i + 1]) || !std::isxdigit((unsigned char)in[i + 2]))
      return std::nullopt;
    const char c = char(std::stoi(std::string(in.substr(i + 1, 2)), nullptr, 16));
    if (c == '\0') return std::nullopt;
    out += c;
    i += 2;
  }
  return out;
}

bool isUnder(const std::filesystem::path& path, const std::filesystem::path& root) {
  auto p = path.begin();
  for (auto r = root.begin(); r != root.end(); ++r, ++p)
    if (p == path.end() || *p != *r) return false;
  return true;
}

/// Why a request or a message was refused, one label of apbr_refusals_total each.
enum class Refusal : std::uint8_t { Unauthorized, Origin, RateLimited, TooLarge, ServerFull, AddressLimit, TlsHandshake };
constexpr std::array<std::string_view, 7> kRefusalNames{"unauthorized", "origin",        "rate_limited", "too_large",
                                                        "server_full",  "address_limit", "tls_handshake"};
static_assert(kRefusalNames.size() == static_cast<std::size_t>(Refusal::TlsHandshake) + 1, "one name per reason");

/// The refusal an error reply stands for, if it is one.
std::optional<Refusal> refusalOf(protocol::ErrorCode code) {
  switch (code) {
  case protocol::ErrorCode::Unauthorized: return Refusal::Unauthorized;
  case protocol::ErrorCode::OriginNotAllowed: return Refusal::Origin;
  case protocol::ErrorCode::RateLimited: return Refusal::RateLimited;
  case protocol::ErrorCode::TooLarge: return Refusal::TooLarge;
  case protocol::ErrorCode::ServerFull: return Refusal::ServerFull;
  default: return std::nullopt;
  }
}

/// Equal strings, in a time that depends on the expected string's length only, so that a client
/// cannot find the token a character at a time by timing the replies.
bool constantTimeEqual(std::string_view presented, std::string_view expected) {
  unsigned char difference = presented.size() == expected.size() ? 0 : 1;
  for (std::size_t i = 0; i < expected.size(); ++i) {
    const unsigned char p = i < presented.size() ? static_cast<unsigned char>(presented[i]) : 0;
    difference |= static_cast<unsigned char>(p ^ static_cast<unsigned char>(expected[i]));
  }
  return difference == 0;
}

std::string_view view(beast::string_view text) { return {text.data(), text.size()}; }

std::string lowercase(std::string_view text) {
  std::string out(text);
  std::transform(out.begin(), out.end(), out.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  return out;
}

/// One query parameter of a request target, percent-decoded; nothing when absent or malformed.
std::optional<std::string> queryParameter(std::string_view target, std::string_view name) {
  const auto question = target.find('?');
  if (question == std::string_view::npos) return std::nullopt;
  std::string_view query = target.substr(question + 1);
  while (!query.empty()) {
    const auto amp = query.find('&');
    const auto pair = query.substr(0, amp);
    const auto eq = pair.find('=');
    if (pair.substr(0, eq) == name)
      return eq == std::string_view::npos ? std::optional<std::string>(std::string()) : percentDecode(pair.substr(eq + 1));
    if (amp == std::string_view::npos) break;
    query.remove_prefix(amp + 1);
  }
  return std::nullopt;
}

/// "host:port" in lower case, with `defaultPort` where the authority names none ("[::1]:80" kept
/// as is; IPv6 literals carry their brackets in both Host and Origin).
std::string authorityWithPort(std::string_view authority, std::string_view defaultPort) {
  std::string a = lowercase(authority);
  const auto bracket = a.rfind(']');
  const auto colon = a.rfind(':');
  const bool hasPort = colon != std::string::npos && (bracket == std::string::npos || colon > bracket);
  return hasPort ? a : a + ":" + std::string(defaultPort);
}

/// A page of this origin may use the server (README "Security"): no Origin (a tool, not a
/// browser), one in the allow-list, "*" in it, or the server's own origin (its host:port is the
/// request's Host), which is what stops another site's page from opening sessions in the name
/// of a user who can reach the server (cross-site WebSocket hijacking).
bool originAllowed(std::string_view origin, std::string_view host, const std::vector<std::string>& allowed) {
  if (origin.empty()) return true;
  const std::string given = lowercase(origin);
  for (const auto& entry : allowed)
    if (entry == "*" || lowercase(entry) == given) return true;
  const auto scheme = given.find("://");
  if (scheme == std::string::npos || host.empty()) return false; // "null" (a sandboxed or file page)
  const std::string_view name = std::string_view(given).substr(0, scheme);
  const std::string_view authority = std::string_view(given).substr(scheme + 3);
  if (authority.empty() || authority.find('/') != std::string_view::npos) return false;
  const std::string_view port = name == "https" ? "443" : "80";
  return authorityWithPort(authority, port) == authorityWithPort(host, port);
}

struct Metrics {
  std::atomic<std::int64_t> framesSent{0};
  std::atomic<std::int64_t> bytesSent{0};
  std::atomic<std::int64_t> errors{0};
  std::atomic<std::int64_t> framesDropped{0};
  std::atomic<std::int64_t> framesUnchanged{0}; // requests that needed no frame: nothing changed
  std::atomic<std::int64_t> histogramsComputed{0};
  std::atomic<std::int64_t> histogramsCached{0}; // served from an open dataset's histogram cache
  std::array<std::atomic<std::int64_t>, kRefusalNames.size()> refusals{};
  void refuse(Refusal reason) { refusals[static_cast<std::size_t>(reason)].fetch_add(1); }
  std::mutex renderMutex;
  double renderSecondsSum = 0.0;
  double encodeSecondsSum = 0.0;
  std::int64_t renderCount = 0;  // also the encode count: every frame sent is encoded once
  double latencySecondsSum = 0.0;
  std::int64_t latencyCount = 0;
};

class WebSocketSession;

/// What every connection shares: the configuration, the datasets, the render worker, the
/// counters and admission control.
class SharedState {
public:
  SharedState(const ServerConfig& config, RenderWorker& worker) : config_(config), worker_(worker) {
    limits_.maxMessageBytes = config.maxMessageBytes;
    limits_.maxUnackedFrames = config.maxUnackedFrames;
    limits_.maxMessagesPerSecond = config.maxMessagesPerSecond;
    limits_.maxImageSize = config.maxImageSize;
    limits_.validate();
    staticRoot_ = config.staticRoot.empty() ? std::filesystem::path(APBR_DEFAULT_STATIC_ROOT) : config.staticRoot;
    std::error_code ec;
    const auto canonical = std::filesystem::canonical(staticRoot_, ec);
    if (ec) spdlog::warn("static_root '{}' does not exist: only the API is served", staticRoot_.string());
    else staticRoot_ = canonical;
    std::lock_guard lock(catalogMutex_);
    catalog_ = scanDatasets({});
    lastScan_ = std::chrono::steady_clock::now();
  }

  const ServerConfig& config() const { return config_; }
  const protocol::Limits& limits() const { return limits_; }
  const std::filesystem::path& staticRoot() const { return staticRoot_; }
  RenderWorker& worker() { return worker_; }
  Metrics& metrics() { return metrics_; }
  /// The datasets served now: the data roots are scanned again when the last scan is older than
  /// dataset_rescan_s (0: never), so stores added or removed while the server runs are seen.
  protocol::DatasetList datasets() {
    std::lock_guard lock(catalogMutex_);
    rescanIfDue();
    return catalog_.list;
  }
  /// The store of the dataset named `name`, resolved under a root; nothing if none is served.
  /// A name not in the last scan triggers a rescan when one is due: a store just written can be
  /// opened at once.
  std::optional<std::filesystem::path> datasetPath(const std::string& name) {
    std::lock_guard lock(catalogMutex_);
    if (!catalog_.paths.count(name)) rescanIfDue();
    const auto it = catalog_.paths.find(name);
    if (it == catalog_.paths.end()) return std::nullopt;
    return it->second;
  }

  /// The open dataset at `path`, shared by every session that views the same store: one copy of
  /// its metadata and meshes and one host brick cache (brick_cache_mb), however many sessions
  /// view it. The store's metadata is read again each time, so a store that went away is a
  /// DataError and one replaced on disk (another identity) is opened afresh; sessions holding
  /// the old one keep it until they let go.
  std::shared_ptr<OpenDataset> openDataset(const std::filesystem::path& path) {
    const auto identity = renderer::particleDatasetIdentity(renderer::ZarrStore(path), path.string());
    if (auto live = findOpen(path, identity)) return live;
    // Read outside the lock: the meshes may take a while, and other opens need not wait.
    auto dataset = std::make_shared<OpenDataset>(path, config_.brickCacheMb << 20);
    if (auto live = findOpen(path, identity)) return live; // another session opened it meanwhile
    std::lock_guard lock(openMutex_);
    open_.push_back({path, identity, dataset});
    return dataset;
  }
  /// The open datasets and the bytes their host brick caches hold, for /metrics.
  std::pair<std::int64_t, std::int64_t> openDatasetUse() {
    std::lock_guard lock(openMutex_);
    std::int64_t count = 0, bytes = 0;
    for (const auto& entry : open_)
      if (const auto live = entry.dataset.lock()) {
        ++count;
        bytes += live->cache.stats().bytes;
      }
    return {count, bytes};
  }

  std::uint64_t nextSessionId() { return ++lastSessionId_; }

  /// Why a request to a guarded endpoint (/ws, /api/*, /metrics) is refused, if it is.
  struct AccessRefusal {
    Refusal reason;
    protocol::ErrorCode code;
    http::status status;
    std::string message; // names the problem, never the token presented
  };
  template <typename Request>
  std::optional<AccessRefusal> checkAccess(const Request& request) const {
    const auto origin = view(request[http::field::origin]);
    if (!originAllowed(origin, view(request[http::field::host]), config_.allowedOrigins))
      return AccessRefusal{Refusal::Origin, protocol::ErrorCode::OriginNotAllowed, http::status::forbidden,
                           "origin '" + std::string(origin.substr(0, 256)) +
                               "' is not allowed: not this server's own origin and not in allowed_origins"};
    if (config_.authToken.empty()) return std::nullopt;
    std::optional<std::string> presented;
    const auto authorization = view(request[http::field::authorization]);
    const std::string_view bearer = "bearer ";
    if (authorization.size() > bearer.size() && lowercase(authorization.substr(0, bearer.size())) == bearer)
      presented = std::string(authorization.substr(bearer.size()));
    else presented = queryParameter(view(request.target()), "token");
    if (!presented)
      return AccessRefusal{Refusal::Unauthorized, protocol::ErrorCode::Unauthorized, http::status::unauthorized,
                           "a token is required: send 'Authorization: Bearer TOKEN' or add ?token=TOKEN to the URL"};
    if (!constantTimeEqual(*presented, config_.authToken))
      return AccessRefusal{Refusal::Unauthorized, protocol::ErrorCode::Unauthorized, http::status::unauthorized,
                           "the token is not the server's"};
    return std::nullopt;
  }

  /// Counts a WebSocket connection against its client address; false (nothing counted) when the
  /// address already has max_sessions_per_address. The map holds only addresses with a live
  /// connection, so it is bounded by the connections.
  bool claimAddress(const std::string& address) {
    std::lock_guard lock(mutex_);
    auto& count = connectionsPerAddress_[address];
    if (count >= config_.maxSessionsPerAddress) {
      if (count == 0) connectionsPerAddress_.erase(address);
      return false;
    }
    ++count;
    return true;
  }
  void releaseAddress(const std::string& address) {
    std::lock_guard lock(mutex_);
    const auto it = connectionsPerAddress_.find(address);
    if (it != connectionsPerAddress_.end() && --it->second <= 0) connectionsPerAddress_.erase(it);
  }
  /// One background thread for histograms: they read every brick of a step, seconds for a large
  /// dataset that the network threads must not spend. Each session has at most one job in it.
  net::thread_pool& histogramPool() { return histogramPool_; }
  /// Abandons queued histograms and joins the thread: no result is posted to a stopped server.
  void stopBackground() {
    histogramPool_.stop();
    histogramPool_.join();
  }

  /// The session's GPU budget, or nothing when it cannot be admitted (README 4, server_full).
  std::optional<std::int64_t> admit(std::uint64_t session) {
    std::lock_guard lock(mutex_);
    const std::int64_t total = config_.gpuBudgetMb << 20;
    const std::int64_t budget = std::min(config_.sessionBudgetMb << 20, total - reserved_);
    if (sessions_ >= config_.maxSessions || budget <= 0 || !worker_.addSession(session, budget)) return std::nullopt;
    reserved_ += budget;
    ++sessions_;
    return budget;
  }
  void release(std::uint64_t session, std::int64_t budget) {
    worker_.removeSession(session);
    std::lock_guard lock(mutex_);
    reserved_ -= budget;
    --sessions_;
  }
  int sessions() const {
    std::lock_guard lock(mutex_);
    return sessions_;
  }

  std::string metricsText() {
    std::ostringstream out;
    out << "# HELP apbr_sessions Admitted WebSocket sessions.\n# TYPE apbr_sessions gauge\napbr_sessions " << sessions()
        << "\n# HELP apbr_frames_sent_total Frames sent to clients.\n# TYPE apbr_frames_sent_total counter\n"
        << "apbr_frames_sent_total " << metrics_.framesSent.load()
        << "\n# HELP apbr_bytes_sent_total Bytes of frame messages sent.\n# TYPE apbr_bytes_sent_total counter\n"
        << "apbr_bytes_sent_total " << metrics_.bytesSent.load()
        << "\n# HELP apbr_errors_total Error replies sent.\n# TYPE apbr_errors_total counter\n"
        << "apbr_errors_total " << metrics_.errors.load()
        << "\n# HELP apbr_frames_dropped_total View states replaced by newer ones before being sent.\n"
        << "# TYPE apbr_frames_dropped_total counter\napbr_frames_dropped_total " << metrics_.framesDropped.load()
        << "\n# HELP apbr_frames_unchanged_total Requests answered with nothing: the view was refined and unchanged.\n"
        << "# TYPE apbr_frames_unchanged_total counter\napbr_frames_unchanged_total " << metrics_.framesUnchanged.load()
        << "\n# HELP apbr_histograms_total Histograms answered, computed from the bricks or from the cache.\n"
        << "# TYPE apbr_histograms_total counter\napbr_histograms_total{source=\"computed\"} "
        << metrics_.histogramsComputed.load() << "\napbr_histograms_total{source=\"cached\"} "
        << metrics_.histogramsCached.load()
        << "\n# HELP apbr_refusals_total Requests, connections and messages refused, by reason.\n"
        << "# TYPE apbr_refusals_total counter\n";
    for (std::size_t i = 0; i < kRefusalNames.size(); ++i)
      out << "apbr_refusals_total{reason=\"" << kRefusalNames[i] << "\"} " << metrics_.refusals[i].load() << "\n";
    {
      std::lock_guard lock(metrics_.renderMutex);
      out << "# HELP apbr_render_seconds Render time per frame.\n# TYPE apbr_render_seconds summary\n"
          << "apbr_render_seconds_sum " << metrics_.renderSecondsSum << "\napbr_render_seconds_count "
          << metrics_.renderCount << "\n"
          << "# HELP apbr_encode_seconds Image encoding time per frame.\n# TYPE apbr_encode_seconds summary\n"
          << "apbr_encode_seconds_sum " << metrics_.encodeSecondsSum << "\napbr_encode_seconds_count "
          << metrics_.renderCount << "\n"
          << "# HELP apbr_frame_latency_seconds From a view-changing message to the first frame showing it.\n"
          << "# TYPE apbr_frame_latency_seconds summary\napbr_frame_latency_seconds_sum " << metrics_.latencySecondsSum
          << "\napbr_frame_latency_seconds_count " << metrics_.latencyCount << "\n";
    }
    out << "# HELP apbr_gpu_budget_used_bytes GPU memory charged over all sessions.\n"
        << "# TYPE apbr_gpu_budget_used_bytes gauge\napbr_gpu_budget_used_bytes " << worker_.usedBytes() << "\n"
        << "# HELP apbr_gpu_budget_bytes The server's total GPU budget.\n# TYPE apbr_gpu_budget_bytes gauge\n"
        << "apbr_gpu_budget_bytes " << worker_.limitBytes() << "\n";
    const auto [openCount, cacheBytes] = openDatasetUse();
    out << "# HELP apbr_open_datasets Datasets open, each shared by the sessions viewing it.\n"
        << "# TYPE apbr_open_datasets gauge\napbr_open_datasets " << openCount << "\n"
        << "# HELP apbr_brick_cache_bytes Host RAM held by the open datasets' brick caches.\n"
        << "# TYPE apbr_brick_cache_bytes gauge\napbr_brick_cache_bytes " << cacheBytes << "\n";
    return out.str();
  }

private:
  /// The datasets and their resolved stores, from one scan of the data roots.
  struct Catalog {
    protocol::DatasetList list;
    std::map<std::string, std::filesystem::path> paths;
  };

  void rescanIfDue() {
    if (config_.datasetRescanSeconds <= 0.0) return;
    const auto now = std::chrono::steady_clock::now();
    if (now - lastScan_ < std::chrono::duration<double>(config_.datasetRescanSeconds)) return;
    catalog_ = scanDatasets(catalog_);
    lastScan_ = now;
  }

  /// Scans the data roots; `previous` is the last scan's result, so that only what changed is
  /// logged at info level. Reads each store's metadata (at most kMaxDatasets stores).
  Catalog scanDatasets(const Catalog& previous) const {
    // A store is served only where it really lies under a root: a symlink in a root that leads
    // elsewhere on disk is not followed (README "Security": nothing else readable through the
    // service). A link to a store in another root is fine.
    const bool first = lastScan_ == std::chrono::steady_clock::time_point{};
    const auto level = first ? spdlog::level::info : spdlog::level::debug; // problems: once, at start
    Catalog catalog;
    std::vector<std::filesystem::path> canonicalRoots;
    for (const auto& root : config_.dataRoots) {
      std::error_code ec;
      auto canonical = std::filesystem::canonical(root, ec);
      if (!ec) canonicalRoots.push_back(std::move(canonical));
    }
    for (const auto& root : config_.dataRoots) {
      std::error_code ec;
      std::filesystem::directory_iterator it(root, ec), end;
      if (ec) {
        if (first) spdlog::warn("data root '{}': {}", root.string(), ec.message());
        continue;
      }
      for (; it != end; it.increment(ec)) {
        if (ec) break;
        const auto& path = it->path();
        const auto folder = path.filename().string();
        // A store being written lives under NAME.partial-XXXX until it is committed.
        if (!it->is_directory(ec) || folder.find(".partial-") != std::string::npos) continue;
        std::string name = folder;
        if (name.size() > 5 && name.ends_with(".zarr")) name.resize(name.size() - 5);
        const auto real = std::filesystem::canonical(path, ec);
        if (ec || std::none_of(canonicalRoots.begin(), canonicalRoots.end(),
                               [&](const auto& r) { return isUnder(real, r); })) {
          spdlog::log(first ? spdlog::level::warn : spdlog::level::debug, "{} leads outside the data roots{}: not served",
                      path.string(), ec ? "" : " (" + real.string() + ")");
          ec.clear();
          continue;
        }
        if (catalog.paths.count(name)) {
          spdlog::log(level, "dataset '{}' at {} hides nothing: an earlier root has it", name, path.string());
          continue;
        }
        if (catalog.list.list.size() >= static_cast<std::size_t>(protocol::kMaxDatasets)) {
          spdlog::log(first ? spdlog::level::warn : spdlog::level::debug, "more than {} datasets: the rest are not served",
                      protocol::kMaxDatasets);
          return catalog;
        }
        try {
          // The resolved path: a link changed after the scan cannot lead a session elsewhere.
          const renderer::ZarrStore store(real);
          catalog.list.list.push_back(describe(name, store.info()));
          catalog.paths[name] = real;
          if (first || !previous.paths.count(name)) spdlog::info("dataset '{}': {}", name, path.string());
        } catch (const std::exception& e) {
          spdlog::debug("{} is not a dataset store: {}", path.string(), e.what());
        }
      }
    }
    for (const auto& [name, path] : previous.paths)
      if (!catalog.paths.count(name)) spdlog::info("dataset '{}' is no longer in the data roots ({})", name, path.string());
    return catalog;
  }

  const ServerConfig config_;
  RenderWorker& worker_;
  protocol::Limits limits_;
  std::filesystem::path staticRoot_;
  std::mutex catalogMutex_; // guards catalog_ and lastScan_; held during a rescan
  Catalog catalog_;
  std::chrono::steady_clock::time_point lastScan_{};
  /// A live open dataset of `path` with this identity, if any; prunes the ones no session holds.
  std::shared_ptr<OpenDataset> findOpen(const std::filesystem::path& path, std::uint64_t identity) {
    std::lock_guard lock(openMutex_);
    std::erase_if(open_, [](const OpenEntry& entry) { return entry.dataset.expired(); });
    for (const auto& entry : open_)
      if (entry.path == path && entry.identity == identity)
        if (auto live = entry.dataset.lock()) return live;
    return nullptr;
  }
  struct OpenEntry {
    std::filesystem::path path;
    std::uint64_t identity = 0;
    std::weak_ptr<OpenDataset> dataset;
  };
  std::mutex openMutex_;
  // Bound: one per (store, identity) some session holds (at most max_sessions); pruned at each open.
  std::vector<OpenEntry> open_;
  Metrics metrics_;
  std::atomic<std::uint64_t> lastSessionId_{0};
  net::thread_pool histogramPool_{1};
  mutable std::mutex mutex_;
  int sessions_ = 0;
  std::int64_t reserved_ = 0; // sum of the admitted sessions' budgets
  std::map<std::string, int> connectionsPerAddress_;
};

// ---------------------------------------------------------------------------------------------

/// The WebSocket over plain TCP or over TLS. The session is written once against this: the few
/// calls that touch the stream visit the one it holds, where templating the whole session over
/// the stream type would compile its thousand lines twice for no difference in behaviour.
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
  template <typename F>
  decltype(auto) visit(F&& f) {
    return std::visit(std::forward<F>(f), stream_);
  }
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

class WebSocketSession : public std::enable_shared_from_this<WebSocketSession> {
public:
  /// A refusal decided at the upgrade: the session sends it as its only message and closes.
  struct Refused {
    Refusal reason;
    protocol::ErrorCode code;
    std::string message;
  };

  /// `address` is the client address the connection is counted against (claimAddress); empty:
  /// not counted (a refused connection).
  WebSocketSession(WebSocketStream&& ws, std::shared_ptr<SharedState> state, std::string address)
      : ws_(std::move(ws)), state_(std::move(state)), idle_(ws_.get_executor()), playTimer_(ws_.get_executor()),
        scriptTimer_(ws_.get_executor()), id_(state_->nextSessionId()), address_(std::move(address)) {
    // The configured defaults; a render message may change them for the session.
    render_.jpegQualityMoving = state_->config().jpegQualityMoving;
    render_.jpegQualityStill = state_->config().jpegQualityStill;
    render_.resolutionScaleMoving = state_->config().resolutionScaleMoving;
  }

  ~WebSocketSession() {
    if (budget_) {
      state_->release(id_, *budget_);
      spdlog::info("session {} ended: {} frames sent, {} dropped", id_, framesSent_, framesDropped_);
    }
    if (!address_.empty()) state_->releaseAddress(address_);
  }

  void run(http::request<http::string_body> request, std::optional<Refused> refused = std::nullopt) {
    refused_ = std::move(refused);
    // Beast's suggested server timeouts (30 s handshake, pings on an idle connection so that a
    // dead peer is found); the session's own idle timeout is the timer below.
    ws_.visit([&](auto& ws) {
      ws.set_option(websocket::stream_base::timeout::suggested(beast::role_type::server));
      ws.set_option(websocket::stream_base::decorator(
          [](websocket::response_type& res) { res.set(http::field::server, "apbr-server " APBR_VERSION); }));
      // Twice the protocol limit, so that an oversized message still reaches the parser and gets
      // its too_large reply; beyond this Beast closes the connection.
      ws.read_message_max(static_cast<std::uint64_t>(state_->limits().maxMessageBytes) * 2);
      ws.async_accept(request, beast::bind_front_handler(&WebSocketSession::onAccept, shared_from_this()));
    });
  }

private:
  struct Outgoing {
    bool binary = false;
    std::string bytes;
  };

  /// Moving: the view changed (reduced size, moving quality, few ensembles). Still: the view is
  /// unchanged and refining towards the target (full size, still quality). Playing: the next
  /// step of a playback (reduced size, moving quality).
  enum class FrameKind : std::uint8_t { Moving, Still, Playing };

  /// What the job in flight was asked to show, for its result.
  struct InFlight {
    FrameKind kind = FrameKind::Moving;
    protocol::RequestId requestId;
    std::uint64_t viewSerial = 0;
    std::int64_t step = 0;
    bool reduced = false;
    renderer::ModeRequest mode = renderer::ModeRequest::Auto;
    std::chrono::steady_clock::time_point changedAt;
    std::optional<std::int64_t> scriptCommand;
  };

  /// A script being run (README 9). At most one per session; its commands are bounded by the
  /// parser (max_script_commands).
  struct RunningScript {
    protocol::RequestId id;
    std::vector<protocol::ScriptCommand> commands;
    std::size_t next = 0;                   // the next command to run
    std::int64_t current = -1;              // the command frames belong to
    std::int64_t frames = 0;
    std::optional<std::uint64_t> waitFrame; // a camera or time command waits for a frame of this view
    bool waitStill = false;
    bool waitTimer = false;
  };

  void onAccept(beast::error_code ec) {
    if (ec) return fail(ec, "websocket accept");
    if (refused_) {
      // The error, then close code 1008 with the reason, so that a browser (which sees neither
      // an HTTP status nor headers of a refused upgrade) can tell the user why.
      const auto reason = protocol::wireName(refused_->code);
      closeReason_ = websocket::close_reason(websocket::close_code::policy_error, beast::string_view(reason.data(), reason.size()));
      state_->metrics().refuse(refused_->reason);
      sendError(refused_->code, "connection: " + refused_->message, {});
      return;
    }
    armIdleTimer();
    doRead();
  }

  void doRead() {
    ws_.visit([&](auto& ws) {
      ws.async_read(buffer_, beast::bind_front_handler(&WebSocketSession::onRead, shared_from_this()));
    });
  }

  void stopTimers() {
    idle_.cancel();
    playTimer_.cancel();
    scriptTimer_.cancel();
  }

  void onRead(beast::error_code ec, std::size_t) {
    if (ec) {
      // Beyond twice max_message_bytes Beast closes the connection itself (see run()).
      if (ec == websocket::error::message_too_big) state_->metrics().refuse(Refusal::TooLarge);
      stopTimers();
      return fail(ec, "websocket read");
    }
    if (!ws_.gotText()) {
      // README 1: a client never sends binary frames.
      buffer_.consume(buffer_.size());
      closing_ = true;
      stopTimers();
      closeWith(websocket::close_code::unknown_data);
      return;
    }
    std::string text = beast::buffers_to_string(buffer_.data());
    buffer_.consume(buffer_.size());
    if (!closing_ && admitMessage()) {
      armIdleTimer();
      try {
        handle(text);
      } catch (const std::exception& e) {
        // handle() turns every error into a reply; this is the last guard of the handler.
        spdlog::error("session {}: {}", id_, e.what());
      }
    }
    if (queue_.size() >= kReadPauseQueueLength) {
      readPaused_ = true; // onWrite resumes once the queue has drained below the mark
      return;
    }
    doRead();
  }

  /// README 8: at most max_messages_per_second in any one-second window; the excess is dropped
  /// with a rate_limited error, at most one such error a second.
  bool admitMessage() {
    const auto now = std::chrono::steady_clock::now();
    while (!recentMessages_.empty() && now - recentMessages_.front() >= std::chrono::seconds(1))
      recentMessages_.pop_front();
    if (recentMessages_.size() < static_cast<std::size_t>(state_->limits().maxMessagesPerSecond)) {
      recentMessages_.push_back(now);
      return true;
    }
    state_->metrics().refuse(Refusal::RateLimited); // every message dropped, not only those reported
    if (!lastRateLimitError_ || now - *lastRateLimitError_ >= std::chrono::seconds(1)) {
      lastRateLimitError_ = now;
      sendError(protocol::ErrorCode::RateLimited,
                 "message: over " + std::to_string(state_->limits().maxMessagesPerSecond) + " messages a second, dropped", {});
    }
    return false;
  }

  void armIdleTimer() {
    idle_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(state_->config().idleTimeoutSeconds)));
    idle_.async_wait([weak = weak_from_this()](beast::error_code ec) {
      auto self = weak.lock();
      if (ec || !self || self->closing_) return;
      self->replyError(protocol::ErrorCode::IdleTimeout, "no message for " +
                                                             std::to_string(self->state_->config().idleTimeoutSeconds) + " s", {});
    });
  }

  void send(Outgoing message) {
    if (closing_ && !closeAfterWrite_) return;
    if (queue_.size() >= kMaxQueuedMessages) {
      spdlog::warn("session {}: {} messages queued, the client does not read: closing", id_, queue_.size());
      closing_ = true;
      ws_.closeSocket();
      return;
    }
    queue_.push_back(std::move(message));
    if (queue_.size() == 1) doWrite();
  }

  void doWrite() {
    ws_.visit([&](auto& ws) {
      ws.binary(queue_.front().binary);
      ws.async_write(net::buffer(queue_.front().bytes),
                     beast::bind_front_handler(&WebSocketSession::onWrite, shared_from_this()));
    });
  }

  void onWrite(beast::error_code ec, std::size_t) {
    if (ec) return fail(ec, "websocket write");
    queue_.pop_front();
    if (readPaused_ && queue_.size() < kReadPauseQueueLength) {
      readPaused_ = false;
      doRead();
    }
    if (!queue_.empty()) return doWrite();
    if (closeAfterWrite_) {
      closeAfterWrite_ = false;
      closeWith(closeReason_);
    }
  }

  void closeWith(const websocket::close_reason& reason) {
    ws_.visit([&](auto& ws) {
      ws.async_close(reason, [self = shared_from_this()](beast::error_code e) { if (e) fail(e, "websocket close"); });
    });
  }

  void sendMessage(const protocol::RequestId& id, protocol::ServerPayload payload) {
    send({false, protocol::serialize(protocol::ServerMessage{id, std::move(payload)})});
  }

  /// An error reply, counted as a refusal when its code is one (refusalOf).
  void replyError(protocol::ErrorCode code, const std::string& message, const protocol::RequestId& id) {
    if (const auto refusal = refusalOf(code)) state_->metrics().refuse(*refusal);
    sendError(code, message, id);
  }

  /// An error reply, not counted as a refusal (the caller counted it, or it is none).
  void sendError(protocol::ErrorCode code, const std::string& message, const protocol::RequestId& id) {
    const auto reply = protocol::errorMessage(protocol::ProtocolError(code, message, id));
    const bool fatal = std::get<protocol::ErrorReply>(reply.payload).fatal;
    spdlog::warn("session {}: error {}: {}", id_, protocol::wireName(code), message);
    state_->metrics().errors.fetch_add(1);
    send({false, protocol::serialize(reply)});
    if (fatal) {
      closing_ = true;
      closeAfterWrite_ = true;
      stopTimers();
    }
  }

  /// README 9: a new open, camera, time, transfer_function, render, resize or script takes over
  /// from a running script.
  static bool takesOver(const protocol::ClientPayload& payload) {
    return std::holds_alternative<protocol::Open>(payload) || std::holds_alternative<protocol::Camera>(payload) ||
           std::holds_alternative<protocol::Time>(payload) || std::holds_alternative<protocol::TransferFunction>(payload) ||
           std::holds_alternative<protocol::Render>(payload) || std::holds_alternative<protocol::Resize>(payload) ||
           std::holds_alternative<protocol::Script>(payload);
  }

  void handle(const std::string& text) {
    protocol::RequestId id;
    try {
      auto message = protocol::parseClientMessage(text, state_->limits());
      id = message.id;
      if (script_ && takesOver(message.payload)) finishScript(protocol::ScriptStatus::Cancelled);
      std::visit([&](auto& payload) { dispatch(id, payload); }, message.payload);
    } catch (const protocol::ProtocolError& e) {
      replyError(e.code(), e.what(), e.requestId() ? e.requestId() : id);
    } catch (const renderer::DataError& e) {
      replyError(protocol::ErrorCode::DataError, e.what(), id);
    } catch (const renderer::RequestError& e) {
      replyError(protocol::ErrorCode::BadValue, e.what(), id);
    } catch (const std::exception& e) {
      replyError(protocol::ErrorCode::Internal, e.what(), id);
    }
  }

  static protocol::ProtocolError error(protocol::ErrorCode code, const std::string& message, const protocol::RequestId& id) {
    return protocol::ProtocolError(code, message, id);
  }

  void requireHello(const protocol::RequestId& id, std::string_view type) {
    if (!budget_) throw error(protocol::ErrorCode::HelloRequired, std::string(type) + ": send hello first", id);
  }
  void requireOpen(const protocol::RequestId& id, std::string_view type) {
    requireHello(id, type);
    if (!dataset_) throw error(protocol::ErrorCode::NotOpen, std::string(type) + ": open a dataset first", id);
  }

  /// True when the size changed.
  bool setViewport(const protocol::Viewport& viewport, double devicePixelRatio) {
    double w = std::round(double(viewport.width) * devicePixelRatio);
    double h = std::round(double(viewport.height) * devicePixelRatio);
    const double largest = double(state_->limits().maxImageSize);
    const double scale = std::min(1.0, largest / std::max(w, h)); // aspect kept (README 5.1)
    const int width = std::max(1, int(std::lround(w * scale)));
    const int height = std::max(1, int(std::lround(h * scale)));
    const bool changed = width != width_ || height != height_;
    if (changed) frameRefusalSent_ = false; // a new size is a new question for the budget
    width_ = width;
    height_ = height;
    return changed;
  }

  void dispatch(const protocol::RequestId& id, const protocol::Hello& hello) {
    if (budget_) throw error(protocol::ErrorCode::DuplicateHello, "hello: the session has already started", id);
    const auto budget = state_->admit(id_);
    if (!budget) throw error(protocol::ErrorCode::ServerFull, "hello: the server is full, try again later", id);
    budget_ = *budget;
    setViewport(hello.viewport, hello.devicePixelRatio);
    spdlog::info("session {} started: client '{}', {}x{} pixels, budget {} MiB", id_, hello.client, width_, height_,
                 *budget_ >> 20);
    protocol::Welcome welcome;
    welcome.server = "apbr-server " APBR_VERSION;
    welcome.session = std::to_string(id_);
    welcome.budgetBytes = *budget_;
    welcome.limits = state_->limits();
    sendMessage(id, welcome);
    sendMessage(id, state_->datasets());
  }

  void dispatch(const protocol::RequestId& id, const protocol::Open& open) {
    requireHello(id, "open");
    const auto path = state_->datasetPath(open.dataset);
    if (!path) throw error(protocol::ErrorCode::UnknownDataset, "open.dataset: no dataset named '" + open.dataset + "'", id);
    // Opening reads only the store's metadata and meshes: small, so it stays on this thread.
    auto dataset = state_->openDataset(*path);
    const auto& info = dataset->store.info();
    glm::dvec3 lo, hi;
    info.grid.worldBounds(lo, hi);
    camera_ = renderer::frameBox(lo, hi, double(width_) / double(height_));
    layers_.clear();
    const double dtRef = info.grid.smallestWorldSpacing();
    for (std::size_t f = 0; f < info.fields.size(); ++f)
      layers_.push_back({f, renderer::defaultTransferFunction(info.fields[f].valueMin, info.fields[f].valueMax, dtRef)});
    time_ = {};
    clock_.reset();
    playTimer_.cancel();
    clockSkipped_ = 0;
    last_.reset();
    budgetErrorSent_ = false;
    dataset_ = std::move(dataset);
    datasetName_ = open.dataset;
    protocol::Opened opened;
    opened.dataset = open.dataset;
    opened.camera = toProtocol(camera_);
    opened.time = time_;
    for (const auto& layer : layers_) opened.transferFunctions.push_back(toProtocol(info.fields[layer.field].name, layer.tf));
    opened.render = render_;
    sendMessage(id, opened);
    // README 4 step 3: one histogram per field at the current step, for the TF editors.
    for (std::size_t f = 0; f < info.fields.size(); ++f) sendHistogram(id, f, time_.step, kDefaultHistogramBins);
    requestFrame(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::Camera& camera) {
    requireOpen(id, "camera");
    auto converted = toRenderer(camera);
    const bool same = toProtocol(converted) == toProtocol(camera_);
    camera_ = converted;
    same && !script_ ? unchangedRequest() : requestFrame(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::Time& time) {
    requireOpen(id, "time");
    const auto steps = dataset_->store.info().stepCount();
    if (time.step && *time.step >= steps)
      throw error(protocol::ErrorCode::OutOfRange,
                  "time.step: " + std::to_string(*time.step) + " is past the last step (" + std::to_string(steps - 1) + ")", id);
    const protocol::Playback before = time_;
    protocol::apply(time, time_);
    if (time_.play && (!before.play || time.step || time_.rate != before.rate || time_.loop != before.loop)) startClock();
    if (!time_.play) {
      clock_.reset();
      playTimer_.cancel();
    }
    time_ == before && !script_ ? unchangedRequest() : requestFrame(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::TransferFunction& tf) {
    requireOpen(id, "transfer_function");
    const auto& info = dataset_->store.info();
    std::size_t field = 0;
    try {
      field = info.fieldIndex(tf.field);
    } catch (const renderer::RequestError& e) {
      throw error(protocol::ErrorCode::BadValue, std::string("transfer_function.field: ") + e.what(), id);
    }
    auto converted = toRenderer(tf, info.fields[field], info.grid.smallestWorldSpacing());
    for (auto& layer : layers_)
      if (layer.field == field) layer.tf = converted;
    requestFrame(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::Render& render) {
    requireHello(id, "render");
    const protocol::RenderSettings before = render_;
    protocol::apply(render, render_);
    if (render_.mode != before.mode) budgetErrorSent_ = false;
    if (render_ == before && !script_) return unchangedRequest();
    ++sceneRevision_; // the estimator or the codec settings: the refinement starts again
    if (dataset_) requestFrame(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::Resize& resize) {
    requireHello(id, "resize");
    const bool changed = setViewport(resize.viewport, resize.devicePixelRatio);
    if (!dataset_) return;
    !changed && !script_ ? unchangedRequest() : requestFrame(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::Ack& ack) {
    requireHello(id, "ack");
    if (ack.frame > framesSent_)
      throw error(protocol::ErrorCode::OutOfRange,
                  "ack.frame: frame " + std::to_string(ack.frame) + " was never sent (last " + std::to_string(framesSent_) + ")", id);
    lastAcked_ = std::max(lastAcked_, ack.frame);
    submitIfReady();
  }

  void dispatch(const protocol::RequestId& id, const protocol::Script& script) {
    requireHello(id, "script");
    script_.emplace();
    script_->id = id;
    script_->commands = script.commands;
    runScript();
  }

  void dispatch(const protocol::RequestId& id, const protocol::StatsRequest&) {
    requireHello(id, "stats_request");
    sendStats(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::HistogramRequest& request) {
    requireOpen(id, "histogram_request");
    const auto& info = dataset_->store.info();
    std::size_t field = 0;
    try {
      field = info.fieldIndex(request.field);
    } catch (const renderer::RequestError& e) {
      throw error(protocol::ErrorCode::BadValue, std::string("histogram_request.field: ") + e.what(), id);
    }
    const std::int64_t step = request.step.value_or(time_.step);
    if (step >= info.stepCount())
      throw error(protocol::ErrorCode::OutOfRange,
                  "histogram_request.step: " + std::to_string(step) + " is past the last step (" +
                      std::to_string(info.stepCount() - 1) + ")", id);
    sendHistogram(id, field, step, static_cast<int>(request.bins));
  }

  void dispatch(const protocol::RequestId& id, const protocol::Ping&) {
    requireHello(id, "ping");
    sendMessage(id, protocol::Pong{});
  }

  struct HistogramJob {
    protocol::RequestId id;
    std::shared_ptr<OpenDataset> dataset; // the one open when asked, kept alive by the job
    std::size_t field = 0;
    std::int64_t step = 0;
    int bins = kDefaultHistogramBins;
  };
  struct HistogramResult {
    protocol::RequestId id;
    std::optional<protocol::Histogram> histogram;
    protocol::ErrorCode code = protocol::ErrorCode::Internal;
    std::string error;
    bool cached = false; // served from the dataset's histogram cache
  };

  /// Queued for the server's histogram thread, one job of this session at a time; the answers
  /// come back in request order.
  void sendHistogram(const protocol::RequestId& id, std::size_t field, std::int64_t step, int bins) {
    if (histograms_.size() >= kMaxPendingHistograms)
      throw error(protocol::ErrorCode::RateLimited,
                  "histogram_request: " + std::to_string(histograms_.size()) + " histograms already pending, dropped", id);
    histograms_.push_back({id, dataset_, field, step, bins});
    if (histograms_.size() == 1) startHistogram();
  }

  void startHistogram() {
    net::post(state_->histogramPool(), [weak = weak_from_this(), job = histograms_.front()] {
      HistogramResult result;
      result.id = job.id;
      try {
        // Computed once per open dataset: the renderer library reads the step through the
        // dataset's host brick cache, which keeps the bricks for the renders that follow.
        const auto computed = job.dataset->histograms.get(
            {job.field, job.step, job.bins},
            [&] { return renderer::computeHistogram(job.dataset->cache, job.field, job.step, job.bins); },
            result.cached);
        protocol::Histogram histogram;
        histogram.field = job.dataset->store.info().fields[job.field].name;
        histogram.step = job.step;
        histogram.bins = computed.bins;
        histogram.range = computed.range;
        result.histogram = std::move(histogram);
      } catch (const renderer::DataError& e) {
        result.code = protocol::ErrorCode::DataError;
        result.error = e.what();
      } catch (const renderer::RequestError& e) {
        result.code = protocol::ErrorCode::BadValue;
        result.error = e.what();
      } catch (const std::exception& e) {
        result.error = e.what();
      }
      auto self = weak.lock();
      if (!self) return;
      net::post(self->ws_.get_executor(), [self, result = std::move(result)]() mutable {
        try {
          self->onHistogram(std::move(result));
        } catch (const std::exception& e) {
          spdlog::error("session {}: {}", self->id_, e.what());
        }
      });
    });
  }

  void onHistogram(HistogramResult result) {
    histograms_.pop_front();
    if (result.histogram) (result.cached ? state_->metrics().histogramsCached : state_->metrics().histogramsComputed)++;
    if (closing_) return;
    if (result.histogram) sendMessage(result.id, std::move(*result.histogram));
    else replyError(result.code, "histogram: " + result.error, result.id);
    if (!histograms_.empty()) startHistogram();
  }

  // ----- playback (README 5.5): the renderer's PlaybackClock on the server's steady clock

  void startClock() {
    renderer::PlaybackSettings settings;
    settings.stepsPerSecond = time_.rate;
    settings.loop = time_.loop;
    settings.prefetchSteps = kPlaybackPrefetchSteps;
    if (clock_) clockSkipped_ += clock_->skippedSteps();
    clock_.emplace(dataset_->store.info().stepCount(), time_.step, settings);
    playStart_ = std::chrono::steady_clock::now();
  }

  double secondsSincePlay() const {
    return std::chrono::duration<double>(std::chrono::steady_clock::now() - playStart_).count();
  }

  /// Wakes the session when the clock reaches the next step (the steps are 1 / rate apart).
  void armPlayTimer(double seconds) {
    const double next = (std::floor(seconds * time_.rate) + 1.0) / time_.rate;
    playTimer_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(next - seconds + 1e-3)));
    playTimer_.async_wait([weak = weak_from_this()](beast::error_code ec) {
      auto self = weak.lock();
      if (ec || !self || self->closing_) return;
      try {
        self->submitIfReady();
      } catch (const std::exception& e) {
        spdlog::error("session {}: {}", self->id_, e.what()); // no exception leaves a handler
      }
    });
  }

  std::int64_t stepsSkipped() const { return clockSkipped_ + (clock_ ? clock_->skippedSteps() : 0) + rendererSkipped_; }

  // ----- frames

  /// The view changed: render once the frame in flight and the unacknowledged ones allow. The
  /// state is read when the job is submitted, so changes that arrive meanwhile coalesce into
  /// one frame (the newest camera wins; the replaced state counts as dropped).
  void requestFrame(const protocol::RequestId& id) {
    if (dirty_) {
      ++framesDropped_;
      state_->metrics().framesDropped.fetch_add(1);
    }
    viewRequestId_ = id;
    dirty_ = true;
    refining_ = false;
    still_ = false;
    ++viewSerial_;
    changedAt_ = std::chrono::steady_clock::now();
    submitIfReady();
  }

  /// A message that changes nothing: with the view refined, nothing is rendered or sent.
  void unchangedRequest() {
    if (!dirty_ && !renderInFlight_ && !refining_ && !time_.play) state_->metrics().framesUnchanged.fetch_add(1);
  }

  void submitIfReady() {
    if (renderInFlight_ || !dataset_ || closing_) return;
    if (framesSent_ - lastAcked_ >= state_->limits().maxUnackedFrames) return; // README 8: wait for an ack
    FrameKind kind;
    if (time_.play) kind = FrameKind::Playing;
    else if (dirty_) kind = FrameKind::Moving;
    else if (refining_) kind = FrameKind::Still;
    else return;

    RenderJob job;
    if (kind == FrameKind::Playing) {
      if (!clock_) startClock();
      const double t = secondsSincePlay();
      const auto frame = clock_->advance(t, [](std::int64_t) { return true; });
      if (frame.finished) {
        // Not looping and past the last step: stop there and refine it (README 5.5).
        time_.play = false;
        clockSkipped_ += clock_->skippedSteps();
        clock_.reset();
        time_.step = dataset_->store.info().stepCount() - 1;
        dirty_ = true;
        return submitIfReady();
      }
      if (!frame.fresh && !dirty_) return armPlayTimer(t);
      time_.step = frame.shownStep >= 0 ? frame.shownStep : frame.dueStep;
      const auto steps = dataset_->store.info().stepCount();
      for (std::int64_t k = 1; k <= kPlaybackPrefetchSteps; ++k) {
        const std::int64_t next = time_.step + k;
        if (next < steps) job.upcomingSteps.push_back(next);
        else if (time_.loop) job.upcomingSteps.push_back(next % steps);
      }
      job.playing = true;
    }
    const bool reduced = kind != FrameKind::Still && render_.resolutionScaleMoving < 1.0;
    const double scale = reduced ? render_.resolutionScaleMoving : 1.0;
    job.dataset = dataset_;
    job.step = time_.step;
    job.layers = layers_;
    job.camera = camera_;
    job.width = std::max(1, int(std::lround(width_ * scale)));
    job.height = std::max(1, int(std::lround(height_ * scale)));
    job.fullWidth = width_;
    job.fullHeight = height_;
    job.estimator = render_.estimator == protocol::Estimator::Expected ? renderer::IpbrEstimator::Expected
                                                                       : renderer::IpbrEstimator::Stochastic;
    job.lr = static_cast<int>(render_.lr);
    job.refinement.movingEnsembles = static_cast<int>(render_.ensembles);
    if (const auto* target = std::get_if<protocol::EnsembleTarget>(&render_.targetQuality)) {
      job.refinement.targetEnsembles = static_cast<int>(target->ensembles);
    } else {
      // README 5.7: PSNR_est = 20 log10(1 / RMSE_est), colours in [0, 1].
      job.refinement.targetEnsembles = 0;
      job.refinement.targetRmse = std::pow(10.0, -std::get<protocol::PsnrTarget>(render_.targetQuality).decibels / 20.0);
    }
    job.refinement.particleCacheBytes = state_->config().particleCacheMb << 20;
    job.mode = render_.mode == protocol::RenderMode::Ipbr   ? renderer::ModeRequest::Ipbr
               : render_.mode == protocol::RenderMode::Opbr ? renderer::ModeRequest::Opbr
                                                            : renderer::ModeRequest::Auto;
    job.sceneRevision = sceneRevision_;
    job.frameKey = static_cast<std::uint32_t>(framesSent_ + 1);
    job.codec = render_.codec;
    job.jpegQuality = static_cast<int>(kind == FrameKind::Still ? render_.jpegQualityStill : render_.jpegQualityMoving);

    InFlight flight;
    flight.kind = kind;
    flight.requestId = viewRequestId_;
    flight.viewSerial = viewSerial_;
    flight.step = time_.step;
    flight.reduced = reduced;
    flight.mode = job.mode;
    flight.changedAt = changedAt_;
    if (script_) flight.scriptCommand = script_->current;
    inFlight_ = flight;
    dirty_ = false;
    renderInFlight_ = true;
    state_->worker().submit(id_, std::move(job), [weak = weak_from_this()](RenderResult result) {
      auto self = weak.lock();
      if (!self) return;
      // Back onto the session's strand: the worker thread touches nothing of the session.
      net::post(self->ws_.get_executor(), [self, result = std::move(result)]() mutable {
        try {
          self->onRendered(std::move(result));
        } catch (const std::exception& e) {
          spdlog::error("session {}: {}", self->id_, e.what());
        }
      });
    });
  }

  void onRendered(RenderResult result) {
    renderInFlight_ = false;
    if (closing_ || !inFlight_) return;
    const InFlight job = *inFlight_;
    inFlight_.reset();
    if (!result.ok) {
      refining_ = false;
      // A frame nothing fits is refused again on every step while playing: said once, until a
      // frame renders again.
      const bool refusedAgain = result.errorCode == protocol::ErrorCode::BudgetExceeded && frameRefusalSent_;
      if (result.errorCode == protocol::ErrorCode::BudgetExceeded) frameRefusalSent_ = true;
      if (!refusedAgain) replyError(result.errorCode, result.errorMessage, job.requestId);
      if (script_ && script_->waitFrame && job.viewSerial >= *script_->waitFrame) {
        script_->waitFrame.reset();
        finishScript(protocol::ScriptStatus::Failed);
      }
      return submitIfReady();
    }
    frameRefusalSent_ = false;
    const auto& stats = result.stats;
    rendererSkipped_ = stats.stepsSkipped;
    // README 5.7: forced I-PBR beyond the budget is answered once with budget_exceeded, and
    // O-PBR renders until the bricks fit.
    if (job.mode == renderer::ModeRequest::Ipbr && result.method == protocol::RenderMethod::Opbr && !stats.fallback.empty() &&
        !budgetErrorSent_) {
      budgetErrorSent_ = true;
      replyError(protocol::ErrorCode::BudgetExceeded,
                 "render.mode: ipbr needs " + std::to_string(stats.dataBytes) + " bytes of bricks, the session has " +
                     std::to_string(stats.gpuBytes) + ": rendering O-PBR instead (" + stats.fallback + ")",
                 job.requestId);
    }
    last_ = result; // its figures, for stats
    last_->image.clear();
    if (result.unchanged) {
      // Refined and nothing changed: nothing is sent. While a switch is being prepared the
      // frames go on (each uploads its share of bricks) until the new method renders.
      // A reduced frame the renderer had already made (the last playing frame, shown again on
      // pause) still owes the full-size refinement.
      const bool owesFullSize = job.reduced && job.kind != FrameKind::Playing;
      if (job.viewSerial == viewSerial_) refining_ = stats.preparing.has_value() || owesFullSize;
      if (!stats.preparing && !owesFullSize) {
        state_->metrics().framesUnchanged.fetch_add(1);
        still_ = job.viewSerial == viewSerial_;
        continueScriptIfStill();
      }
      return submitIfReady();
    }
    if (job.kind == FrameKind::Still && job.viewSerial != viewSerial_) {
      // A refinement of a view that has changed since: stale, dropped on purpose.
      ++framesDropped_;
      state_->metrics().framesDropped.fetch_add(1);
      return submitIfReady();
    }
    // A frame is the last of its view when its target is reached at the full size.
    // A pending switch is not still: the other method's frames are yet to come.
    const bool still = job.kind != FrameKind::Playing && !job.reduced && stats.refined && !stats.preparing;
    if (job.kind != FrameKind::Playing && job.viewSerial == viewSerial_) {
      refining_ = !still;
      still_ = still;
    }

    protocol::FrameHeader header;
    header.frame = ++framesSent_;
    header.requestId = job.scriptCommand && script_ ? script_->id : job.requestId;
    header.step = job.kind == FrameKind::Playing ? stats.step : job.step;
    header.renderer = result.method;
    header.ensembles = std::clamp<std::int64_t>(stats.ensembles, 1, protocol::kMaxEnsembles);
    header.width = result.width;
    header.height = result.height;
    header.codec = result.codec;
    header.renderMs = result.renderMs;
    header.encodeMs = result.encodeMs;
    header.still = still;
    header.scriptCommand = script_ ? job.scriptCommand : std::nullopt;
    const auto bytes = protocol::encodeFrame(
        header, std::span(reinterpret_cast<const std::byte*>(result.image.data()), result.image.size()));
    Outgoing frame{true, std::string(reinterpret_cast<const char*>(bytes.data()), bytes.size())};
    lastStep_ = header.step;
    lastStill_ = still;
    if (stats.switchCount != switchCount_) {
      switchCount_ = stats.switchCount;
      switchFrame_ = header.frame;
    }
    const auto now = std::chrono::steady_clock::now();
    auto& metrics = state_->metrics();
    metrics.framesSent.fetch_add(1);
    metrics.bytesSent.fetch_add(static_cast<std::int64_t>(frame.bytes.size()));
    {
      std::lock_guard lock(metrics.renderMutex);
      metrics.renderSecondsSum += result.renderMs / 1000.0;
      ++metrics.renderCount;
      metrics.encodeSecondsSum += result.encodeMs / 1000.0;
      if (job.viewSerial > shownSerial_) {
        // The first frame showing the newest change (README 6.4 latency_ms).
        latencyMs_ = std::chrono::duration<double, std::milli>(now - job.changedAt).count();
        metrics.latencySecondsSum += *latencyMs_ / 1000.0;
        ++metrics.latencyCount;
      }
    }
    shownSerial_ = std::max(shownSerial_, job.viewSerial);
    if (lastFrameTime_) {
      const double interval = std::chrono::duration<double>(now - *lastFrameTime_).count();
      // An exponential average over about 8 frames: steady enough to read, quick to follow.
      if (interval > 0.0) fps_ = fps_ == 0.0 ? 1.0 / interval : 0.875 * fps_ + 0.125 / interval;
    }
    lastFrameTime_ = now;
    send(std::move(frame));
    if (!lastStatsTime_ || now - *lastStatsTime_ >= kStatsInterval) sendStats({});
    if (script_) {
      if (header.scriptCommand) ++script_->frames;
      if (script_->waitFrame && job.viewSerial >= *script_->waitFrame) {
        script_->waitFrame.reset();
        runScript();
      } else {
        continueScriptIfStill();
      }
    }
    submitIfReady();
  }

  void sendStats(const protocol::RequestId& id) {
    protocol::Stats stats;
    if (last_) {
      const auto& s = last_->stats;
      stats.renderer = last_->method;
      if (s.preparing) stats.pendingSwitch = *s.preparing == renderer::GpuMethod::Ipbr ? protocol::RenderMethod::Ipbr
                                                                                        : protocol::RenderMethod::Opbr;
      stats.usedBytes = s.used;
      stats.frustumDataBytes = s.dataBytes;
      stats.availableGpuBytes = s.gpuBytes;
      stats.particleBytes = s.particleBytes;
      stats.brickBytes = s.brickBytes;
      if (s.deviceFreeBytes >= 0) stats.deviceFreeBytes = s.deviceFreeBytes;
      stats.ensembles = std::clamp<std::int64_t>(s.ensembles, 0, protocol::kMaxEnsembles);
      stats.switches = s.switchCount;
      stats.cacheHits = s.cache.hits;
      stats.cacheMisses = s.cache.misses;
      stats.particleCacheHits = s.particleCacheHits;
      stats.particleCacheMisses = s.particleCacheMisses;
      if (!s.fallback.empty()) stats.fallback = s.fallback;
      // The newest completed switch; a pending one shows in pending_switch.
      if (s.lastSwitch && s.lastSwitch->outcome == renderer::SwitchOutcome::Completed) {
        const auto& record = *s.lastSwitch;
        const auto method = [](renderer::GpuMethod m) {
          return m == renderer::GpuMethod::Ipbr ? protocol::RenderMethod::Ipbr : protocol::RenderMethod::Opbr;
        };
        const auto reason = record.reason == renderer::SwitchReason::Fits         ? protocol::SwitchReason::Fits
                            : record.reason == renderer::SwitchReason::DoesNotFit ? protocol::SwitchReason::DoesNotFit
                                                                                  : protocol::SwitchReason::Forced;
        stats.lastSwitch = protocol::RendererSwitch{method(record.from), method(record.to), reason,
                                                    std::max(0.0, record.latency()), switchFrame_};
      }
    }
    stats.mode = render_.mode;
    stats.budgetBytes = budget_.value_or(0);
    if (!last_) stats.availableGpuBytes = stats.budgetBytes; // nothing rendered, nothing charged
    stats.fps = fps_;
    stats.latencyMs = latencyMs_;
    stats.step = lastStep_;
    stats.still = lastStill_ && still_;
    stats.framesSent = framesSent_;
    stats.framesDropped = framesDropped_;
    stats.stepsSkipped = stepsSkipped();
    lastStatsTime_ = std::chrono::steady_clock::now();
    sendMessage(id, stats);
  }

  // ----- scripts (README 9)

  void finishScript(protocol::ScriptStatus status) {
    if (!script_) return;
    protocol::ScriptDone done;
    done.status = status;
    done.commandsRun = static_cast<std::int64_t>(status == protocol::ScriptStatus::Completed ? script_->commands.size()
                                                                                            : script_->next);
    if (status == protocol::ScriptStatus::Failed) done.commandsRun = std::max<std::int64_t>(0, done.commandsRun - 1);
    done.frames = script_->frames;
    const auto id = script_->id;
    script_.reset();
    scriptTimer_.cancel();
    sendMessage(id, done);
  }

  void continueScriptIfStill() {
    if (script_ && script_->waitStill && still_ && !dirty_) {
      script_->waitStill = false;
      scriptTimer_.cancel();
      runScript();
    }
  }

  void armScriptTimer(double seconds) {
    scriptTimer_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(seconds)));
    scriptTimer_.async_wait([weak = weak_from_this()](beast::error_code ec) {
      auto self = weak.lock();
      if (ec || !self || self->closing_ || !self->script_) return;
      self->script_->waitTimer = false;
      self->script_->waitStill = false; // wait_until_still's timeout: go on
      try {
        self->runScript();
      } catch (const std::exception& e) {
        spdlog::error("session {}: {}", self->id_, e.what()); // no exception leaves a handler
      }
    });
  }

  /// Runs commands until one has to wait (for a frame, a time, a still frame) or the end.
  void runScript() {
    while (script_ && !script_->waitFrame && !script_->waitStill && !script_->waitTimer) {
      if (script_->next == script_->commands.size()) return finishScript(protocol::ScriptStatus::Completed);
      const std::size_t index = script_->next++;
      script_->current = static_cast<std::int64_t>(index);
      const protocol::RequestId id = script_->id;
      const std::string where = "script.commands[" + std::to_string(index) + "]";
      try {
        runCommand(id, script_->commands[index]);
      } catch (const protocol::ProtocolError& e) {
        scriptFailed(e.code(), where, e.what(), id);
      } catch (const renderer::DataError& e) {
        scriptFailed(protocol::ErrorCode::DataError, where, e.what(), id);
      } catch (const renderer::RequestError& e) {
        scriptFailed(protocol::ErrorCode::BadValue, where, e.what(), id);
      } catch (const std::exception& e) {
        scriptFailed(protocol::ErrorCode::Internal, where, e.what(), id);
      }
    }
  }

  void scriptFailed(protocol::ErrorCode code, const std::string& where, const std::string& what, const protocol::RequestId& id) {
    replyError(code, where + ": " + what, id);
    finishScript(protocol::ScriptStatus::Failed);
  }

  void runCommand(const protocol::RequestId& id, const protocol::ScriptCommand& command) {
    std::visit(
        [&](const auto& c) {
          using T = std::decay_t<decltype(c)>;
          if constexpr (std::is_same_v<T, protocol::Wait>) {
            script_->waitTimer = true;
            armScriptTimer(c.seconds);
          } else if constexpr (std::is_same_v<T, protocol::WaitUntilStill>) {
            if (still_ && !dirty_ && !renderInFlight_) return;
            script_->waitStill = true;
            armScriptTimer(c.timeoutSeconds);
          } else {
            dispatch(id, c);
            // README 9: camera and time go on once a frame showing them has been sent.
            if constexpr (std::is_same_v<T, protocol::Camera> || std::is_same_v<T, protocol::Time>)
              if (script_) script_->waitFrame = viewSerial_;
          }
        },
        command);
  }

  WebSocketStream ws_;
  beast::flat_buffer buffer_;
  std::shared_ptr<SharedState> state_;
  net::steady_timer idle_;
  net::steady_timer playTimer_;
  net::steady_timer scriptTimer_;
  const std::uint64_t id_;
  std::deque<Outgoing> queue_; // at most kMaxQueuedMessages; front() is the write in flight
  bool closing_ = false;
  bool closeAfterWrite_ = false;
  websocket::close_reason closeReason_{websocket::close_code::normal}; // sent after a fatal error
  const std::string address_;     // counted in claimAddress while the session lives; empty: not
  std::optional<Refused> refused_; // set: the session only sends this and closes
  bool readPaused_ = false;
  std::deque<std::chrono::steady_clock::time_point> recentMessages_; // at most max_messages_per_second
  std::optional<std::chrono::steady_clock::time_point> lastRateLimitError_;

  std::optional<std::int64_t> budget_; // set once admitted (hello)
  int width_ = 1;
  int height_ = 1;
  std::shared_ptr<OpenDataset> dataset_;
  std::string datasetName_;
  renderer::Camera camera_;
  std::vector<renderer::FieldLayer> layers_;
  protocol::Playback time_;
  protocol::RenderSettings render_;
  std::uint64_t sceneRevision_ = 0;

  std::optional<renderer::PlaybackClock> clock_; // while playing
  std::chrono::steady_clock::time_point playStart_;
  std::int64_t clockSkipped_ = 0;    // skipped by earlier clocks since open
  std::int64_t rendererSkipped_ = 0; // steps the renderer had not ready and replaced

  std::optional<RunningScript> script_;
  std::deque<HistogramJob> histograms_; // at most kMaxPendingHistograms; front() is being computed

  protocol::RequestId viewRequestId_; // the newest message that changed the view
  std::uint64_t viewSerial_ = 0;      // +1 per view change
  std::uint64_t shownSerial_ = 0;     // the newest view a sent frame shows
  std::chrono::steady_clock::time_point changedAt_;
  bool dirty_ = false;     // a change not yet submitted
  bool refining_ = false;  // the view is unchanged and below its target: keep refining
  bool still_ = false;     // the view's target is reached
  bool budgetErrorSent_ = false;   // forced I-PBR over the budget, said once per mode or dataset
  bool frameRefusalSent_ = false;  // a frame nothing fits, said once until a frame renders
  std::optional<InFlight> inFlight_;
  bool renderInFlight_ = false; // at most one job per session: the worker's queue stays bounded
  std::int64_t framesSent_ = 0;
  std::int64_t framesDropped_ = 0;
  std::int64_t lastAcked_ = 0;
  std::int64_t lastStep_ = 0;
  bool lastStill_ = false;
  std::int64_t switchCount_ = 0;
  std::int64_t switchFrame_ = 0;      // the frame at which the newest switch was seen
  std::optional<RenderResult> last_;  // the newest frame's figures, for stats (its image moved out)
  std::optional<double> latencyMs_;
  double fps_ = 0.0;
  std::optional<std::chrono::steady_clock::time_point> lastFrameTime_;
  std::optional<std::chrono::steady_clock::time_point> lastStatsTime_;
};

// ---------------------------------------------------------------------------------------------

/// One HTTP connection over `Stream`: beast::tcp_stream, or TlsStream when the server has a
/// certificate (then the same port speaks HTTPS and WSS only). A template because the two
/// differ in construction, handshake, shutdown and the hand-over to the WebSocket, all small.
template <typename Stream>
class HttpSession : public std::enable_shared_from_this<HttpSession<Stream>> {
  static constexpr bool kTls = std::is_same_v<Stream, TlsStream>;

public:
  HttpSession(tcp::socket&& socket, std::shared_ptr<SharedState> state)
    requires(!kTls)
      : stream_(std::move(socket)), state_(std::move(state)) {}
  HttpSession(tcp::socket&& socket, ssl::context& context, std::shared_ptr<SharedState> state)
    requires kTls
      : stream_(std::move(socket), context), state_(std::move(state)) {}

  void run() {
    net::dispatch(stream_.get_executor(), [self = this->shared_from_this()] {
      if constexpr (kTls) {
        beast::get_lowest_layer(self->stream_).expires_after(kHttpTimeout);
        self->stream_.async_handshake(ssl::stream_base::server,
                                      beast::bind_front_handler(&HttpSession::onHandshake, self));
      } else {
        self->doRead();
      }
    });
  }

private:
  void onHandshake(beast::error_code ec) {
    if (ec) {
      // A plain-HTTP client on the TLS port, or a bad client: this connection ends, nothing else.
      state_->metrics().refuse(Refusal::TlsHandshake);
      return fail(ec, "tls handshake");
    }
    doRead();
  }

  void doRead() {
    parser_.emplace();
    parser_->body_limit(kMaxRequestBodyBytes);
    beast::get_lowest_layer(stream_).expires_after(kHttpTimeout);
    http::async_read(stream_, buffer_, *parser_, beast::bind_front_handler(&HttpSession::onRead, this->shared_from_this()));
  }

  /// Ends the connection after the last response: TLS says close_notify first.
  void shutdown() {
    if constexpr (kTls) {
      beast::get_lowest_layer(stream_).expires_after(kHttpTimeout);
      stream_.async_shutdown([self = this->shared_from_this()](beast::error_code e) {
        if (e && e != net::ssl::error::stream_truncated) fail(e, "tls shutdown");
      });
    } else {
      beast::error_code ec;
      stream_.socket().shutdown(tcp::socket::shutdown_send, ec);
    }
  }

  void onRead(beast::error_code ec, std::size_t) {
    if (ec == http::error::end_of_stream) return shutdown();
    if (ec) return fail(ec, "http read");
    if (websocket::is_upgrade(parser_->get())) {
      const auto target = parser_->get().target();
      if (target == "/ws" || target.starts_with("/ws?")) {
        beast::get_lowest_layer(stream_).expires_never(); // the websocket stream has its own timeouts
        return upgrade();
      }
    }
    try {
      response_ = handle(parser_->get());
    } catch (const std::exception& e) {
      // The path only: the query may hold the token.
      spdlog::error("http {}: {}", std::string(path(parser_->get())), e.what());
      response_ = textResponse(http::status::internal_server_error, "internal error\n");
    }
    response_->version(parser_->get().version());
    response_->keep_alive(parser_->get().keep_alive());
    response_->prepare_payload();
    http::async_write(stream_, *response_, beast::bind_front_handler(&HttpSession::onWrite, this->shared_from_this()));
  }

  static std::string_view path(const http::request<http::string_body>& request) {
    const auto target = view(request.target());
    return target.substr(0, target.find('?'));
  }

  /// The client address a connection counts against (max_sessions_per_address).
  std::string clientAddress(const http::request<http::string_body>& request) {
    if (state_->config().trustForwardedFor) {
      // The first entry is the client as the first proxy saw it. That holds only when the proxy in
      // front sets the header itself rather than appending to the client's (ingress-nginx does,
      // unless use-forwarded-headers is on): otherwise a client could put any address first.
      auto forwarded = view(request["X-Forwarded-For"]);
      forwarded = forwarded.substr(0, forwarded.find(','));
      while (!forwarded.empty() && forwarded.front() == ' ') forwarded.remove_prefix(1);
      while (!forwarded.empty() && forwarded.back() == ' ') forwarded.remove_suffix(1);
      beast::error_code ec;
      const auto address = net::ip::make_address(std::string(forwarded), ec);
      if (!ec) return address.to_string();
    }
    beast::error_code ec;
    const auto peer = beast::get_lowest_layer(stream_).socket().remote_endpoint(ec);
    return ec ? std::string("unknown") : peer.address().to_string();
  }

  /// Hands the connection to a WebSocket session: admitted, or refused with the reason as its
  /// one message (protocol README 10: accepted, error, close 1008).
  void upgrade() {
    auto request = parser_->release();
    std::optional<WebSocketSession::Refused> refused;
    std::string counted;
    if (const auto refusal = state_->checkAccess(request)) {
      spdlog::warn("websocket refused ({}): {}", kRefusalNames[static_cast<std::size_t>(refusal->reason)], refusal->message);
      refused = WebSocketSession::Refused{refusal->reason, refusal->code, refusal->message};
    } else {
      const auto address = clientAddress(request);
      if (state_->claimAddress(address)) {
        counted = address;
      } else {
        const auto limit = std::to_string(state_->config().maxSessionsPerAddress);
        spdlog::warn("websocket refused (address_limit): {} already has {} connections", address, limit);
        refused = WebSocketSession::Refused{Refusal::AddressLimit, protocol::ErrorCode::ServerFull,
                                            "the server is full for this client address: it already has " + limit +
                                                " sessions (max_sessions_per_address)"};
      }
    }
    auto ws = [&] {
      if constexpr (kTls) return WebSocketStream(std::move(stream_));
      else return WebSocketStream(stream_.release_socket());
    }();
    std::make_shared<WebSocketSession>(std::move(ws), state_, std::move(counted))->run(std::move(request), std::move(refused));
  }

  void onWrite(beast::error_code ec, std::size_t) {
    if (ec) return fail(ec, "http write");
    if (!response_->keep_alive()) return shutdown();
    response_.reset();
    doRead();
  }

  using Response = http::response<http::string_body>;

  static std::unique_ptr<Response> textResponse(http::status status, std::string body,
                                                const std::string& type = "text/plain; charset=utf-8") {
    auto res = std::make_unique<Response>(status, 11);
    res->set(http::field::server, "apbr-server " APBR_VERSION);
    res->set(http::field::content_type, type);
    res->body() = std::move(body);
    return res;
  }

  std::unique_ptr<Response> handle(const http::request<http::string_body>& req) {
    if (req.method() != http::verb::get) return textResponse(http::status::method_not_allowed, "only GET\n");
    std::string_view target(req.target().data(), req.target().size());
    target = target.substr(0, target.find('?'));
    if (target == "/healthz") return textResponse(http::status::ok, "ok\n");
    if (target == "/metrics" || target.starts_with("/api/")) {
      if (const auto refusal = state_->checkAccess(req)) {
        state_->metrics().refuse(refusal->reason);
        spdlog::warn("http {} refused ({}): {}", target, kRefusalNames[static_cast<std::size_t>(refusal->reason)],
                     refusal->message);
        auto res = textResponse(refusal->status, std::string(kRefusalNames[static_cast<std::size_t>(refusal->reason)]) +
                                                     ": " + refusal->message + "\n");
        if (refusal->status == http::status::unauthorized) res->set(http::field::www_authenticate, "Bearer realm=\"apbr\"");
        return res;
      }
    }
    if (target == "/metrics") return textResponse(http::status::ok, state_->metricsText(), "text/plain; version=0.0.4");
    if (target == "/api/datasets")
      return textResponse(http::status::ok, protocol::serialize(protocol::ServerMessage{{}, state_->datasets()}),
                          "application/json");
    return staticFile(target);
  }

  /// A file under the static root, or an error: nothing outside the root is ever read (README:
  /// '..', absolute paths and symlinks out of the root are refused).
  std::unique_ptr<Response> staticFile(std::string_view target) {
    const auto decoded = percentDecode(target);
    if (!decoded || decoded->empty() || decoded->front() != '/' || decoded->find('\\') != std::string::npos)
      return textResponse(http::status::bad_request, "bad path\n");
    std::string relative = decoded->substr(1);
    if (!relative.empty() && relative.front() == '/') return textResponse(http::status::bad_request, "absolute path\n");
    std::filesystem::path path(relative);
    for (const auto& part : path)
      if (part == "..") return textResponse(http::status::bad_request, "'..' in path\n");
    if (relative.empty() || relative.back() == '/') path /= "index.html";
    const auto& root = state_->staticRoot();
    std::error_code ec;
    const auto full = std::filesystem::weakly_canonical(root / path, ec);
    if (ec || !isUnder(full, root)) return textResponse(http::status::forbidden, "outside the static root\n");
    if (!std::filesystem::is_regular_file(full, ec)) return textResponse(http::status::not_found, "not found\n");
    const auto size = std::filesystem::file_size(full, ec);
    if (ec || size > kMaxStaticFileBytes) return textResponse(http::status::internal_server_error, "file too large\n");
    std::ifstream in(full, std::ios::binary);
    std::string body(size, '\0');
    if (!in.read(body.data(), static_cast<std::streamsize>(size)))
      return textResponse(http::status::internal_server_error, "cannot read file\n");
    return textResponse(http::status::ok, std::move(body), mimeType(full));
  }

  Stream stream_;
  beast::flat_buffer buffer_; // bounded by the parser's header and body limits
  std::shared_ptr<SharedState> state_;
  std::optional<http::request_parser<http::string_body>> parser_;
  std::unique_ptr<Response> response_; // the one write in flight
};

// ---------------------------------------------------------------------------------------------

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
    if (ec) fail(ec, "accept");
    else if (tls_) std::make_shared<HttpSession<TlsStream>>(std::move(socket), *tls_, state_)->run();
    else std::make_shared<HttpSession<beast::tcp_stream>>(std::move(socket), state_)->run();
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

// ---------------------------------------------------------------------------------------------

struct Server::Impl {
  explicit Impl(const ServerConfig& config)
      : worker(config.gpuBudgetMb << 20, config.maxSessions), state(std::make_shared<SharedState>(config, worker)) {
    beast::error_code ec;
    const auto address = net::ip::make_address(config.bind, ec);
    if (ec) throw ConfigError("bind: '" + config.bind + "' is not an IP address");
    if (!config.tlsCertFile.empty()) tls = makeTlsContext(config);
    listener = std::make_shared<Listener>(ioc, tcp::endpoint(address, static_cast<unsigned short>(config.port)), state,
                                          tls.get());
  }

  // Declaration order is destruction order reversed: the io_context (and with it every session,
  // which releases its worker slot) goes before the worker and its GPU accounts.
  RenderWorker worker;
  std::shared_ptr<SharedState> state;
  std::unique_ptr<ssl::context> tls; // outlives the io_context: its sessions' streams use it
  net::io_context ioc;
  std::shared_ptr<Listener> listener;
  std::vector<std::thread> threads;
  bool stopped = false;
};

Server::Server(const ServerConfig& config) {
  config.validate();
  impl_ = std::make_unique<Impl>(config);
}

Server::~Server() { stop(); }

void Server::start(int threads) {
  if (threads < 1 || threads > 64) throw ConfigError("network threads must be in 1..64");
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

void Server::stop() {
  if (!impl_ || impl_->stopped) return;
  impl_->stopped = true;
  impl_->listener->close();
  impl_->worker.stop(); // no result callbacks after this
  impl_->state->stopBackground();
  impl_->ioc.stop();
  for (auto& thread : impl_->threads) thread.join();
  impl_->threads.clear();
}

std::string Server::address() const { return impl_->listener->endpoint().address().to_string(); }
unsigned short Server::port() const { return impl_->listener->endpoint().port(); }
std::int64_t Server::gpuBytesUsed() const { return impl_->worker.usedBytes(); }
int Server::sessionCount() const { return impl_->state->sessions(); }

} // namespace apbr::server
