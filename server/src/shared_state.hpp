#pragma once
// What every connection shares (Beast's shared_state): the configuration, the dataset catalog
// and the open datasets, the render service, the histogram thread, the counters, admission
// (sessions and GPU budgets) and access control. No Beast.
#include "access.hpp"
#include "apbr/protocol/limits.hpp"
#include "apbr/server/config.hpp"
#include "background_thread.hpp"
#include "dataset_catalog.hpp"
#include "metrics.hpp"
#include "render_service.hpp"

#include <atomic>
#include <cstdint>
#include <filesystem>
#include <map>
#include <mutex>
#include <optional>
#include <string>

namespace apbr::server {

class SharedState {
public:
  /// Validates the limits (std::invalid_argument), resolves the static root and scans the data roots.
  SharedState(const ServerConfig& config, RenderService& render);

  const ServerConfig& config() const { return config_; }
  const protocol::Limits& limits() const { return limits_; }
  const std::filesystem::path& staticRoot() const { return staticRoot_; }
  RenderService& render() { return render_; }
  Metrics& metrics() { return metrics_; }
  DatasetCatalog& catalog() { return catalog_; }
  OpenDatasets& openDatasets() { return open_; }
  /// The server's one histogram thread; each session has at most one job in it.
  BackgroundThread& histogramThread() { return histograms_; }
  /// Abandons queued histograms and joins the thread: no result is posted to a stopped server.
  void stopBackground() { histograms_.stop(); }

  std::uint64_t nextSessionId() { return ++lastSessionId_; }

  /// Why a request to a guarded endpoint (/ws, /api/*, /metrics) is refused, if it is.
  std::optional<AccessRefusal> checkAccess(const RequestHeaders& request) const {
    return server::checkAccess(request, config_.allowedOrigins, config_.authToken);
  }
  /// max_sessions_per_address: counted from the upgrade until the connection ends.
  AddressCounter& addresses() { return addresses_; }

  /// The session's GPU budget, or nothing when it cannot be admitted (README 4, server_full).
  /// `address`: the client's, listed in /metrics.
  std::optional<std::int64_t> admit(std::uint64_t session, const std::string& address = {});
  void release(std::uint64_t session, std::int64_t budget);
  int sessions() const;
  /// An admitted session received a message (its idle time in /metrics starts again).
  void sessionActive(std::uint64_t session);
  /// An admitted session sent a frame: the latency when it is the first showing a change, and
  /// the wait from submitting its render to sending it.
  void sessionFrame(std::uint64_t session, std::optional<double> latencySeconds, double waitSeconds, double gapSeconds);

  std::string metricsText();

private:
  const ServerConfig config_;
  RenderService& render_;
  protocol::Limits limits_;
  std::filesystem::path staticRoot_;
  DatasetCatalog catalog_;
  OpenDatasets open_;
  Metrics metrics_;
  AddressCounter addresses_;
  std::atomic<std::uint64_t> lastSessionId_{0};
  mutable std::mutex mutex_; // guards sessions_ and reserved_
  int sessions_ = 0;
  std::int64_t reserved_ = 0;   // sum of the admitted sessions' budgets
  std::map<std::uint64_t, SessionRecord> sessionRecords_; // one per admitted session
  BackgroundThread histograms_; // last: its thread stops first
};

} // namespace apbr::server
