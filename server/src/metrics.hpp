#pragma once
// The server's counters and the Prometheus text of /metrics (server/README.md).
#include "apbr/protocol/errors.hpp"

#include <array>
#include <atomic>
#include <chrono>
#include <cstdint>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <utility>
#include <vector>

namespace apbr::server {

/// Why a request or a message was refused, one label of apbr_refusals_total each.
enum class Refusal : std::uint8_t {
  Unauthorized,
  Origin,
  RateLimited,
  TooLarge,
  ServerFull,
  AddressLimit,
  TlsHandshake
};
inline constexpr std::array<std::string_view, 7> kRefusalNames{
    "unauthorized", "origin", "rate_limited", "too_large", "server_full", "address_limit", "tls_handshake"};
static_assert(kRefusalNames.size() == static_cast<std::size_t>(Refusal::TlsHandshake) + 1, "one name per reason");
inline std::string_view refusalName(Refusal reason) { return kRefusalNames[static_cast<std::size_t>(reason)]; }

/// The refusal an error reply stands for, if it is one.
std::optional<Refusal> refusalOf(protocol::ErrorCode code);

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
  /// One frame sent: its bytes, render and encode times, and the latency when it is the first
  /// frame showing a change.
  void addFrame(std::int64_t bytes, double renderSeconds, double encodeSeconds, std::optional<double> latencySeconds);

  mutable std::mutex timesMutex; // guards the sums below, read together
  double renderSecondsSum = 0.0;
  double encodeSecondsSum = 0.0;
  std::int64_t renderCount = 0; // also the encode count: every frame sent is encoded once
  double latencySecondsSum = 0.0;
  std::int64_t latencyCount = 0;
};

/// One admitted session, as /metrics lists it.
struct SessionRecord {
  std::uint64_t id = 0;
  std::string address; // the client address it is counted against; empty: not known
  std::int64_t budgetBytes = 0;
  std::chrono::steady_clock::time_point started;
  std::chrono::steady_clock::time_point lastMessage;
  double ageSeconds = 0.0;  // filled when /metrics is read
  double idleSeconds = 0.0; // filled when /metrics is read
  std::int64_t framesSent = 0;
  double latencySecondsSum = 0.0; // from a view-changing message to the first frame showing it
  std::int64_t latencyCount = 0;
  double latencySecondsMax = 0.0;
  double longestFrameWaitSeconds = 0.0; // the longest from submitting a frame's render to sending it
  /// The longest from the first render asked after a frame (or after nothing was owed) to the
  /// next frame sent: what a session that keeps asking waits, behind its own cancelled renders
  /// and other sessions' frames.
  double longestFrameGapSeconds = 0.0;
  double renderShare = 1.0;   // its share of the render time (render_shares)
  double renderSeconds = 0.0; // render time served (GL: time holding the GL turn)
};

/// The gauges /metrics shows next to the counters, read when it is asked.
struct MetricsGauges {
  int sessions = 0;
  std::int64_t gpuUsedBytes = 0;
  std::int64_t gpuBudgetBytes = 0;
  std::int64_t openDatasets = 0;
  std::int64_t brickCacheBytes = 0;
  int sessionsAdmitted = 0;   // at most, by max_sessions and the budgets
  int sessionsPerAddress = 0; // max_sessions_per_address in force
  std::int64_t sessionBudgetBytes = 0;
  std::int64_t reservedBytes = 0; // the admitted sessions' budgets together
  std::vector<SessionRecord> sessionList;
  /// The GL turn's slices (server/src/render_worker.hpp): its deadline (0: no turn, the CPU back
  /// end), how many were held, their seconds together and the longest.
  double sliceDeadlineSeconds = 0.0;
  std::int64_t slices = 0;
  double sliceSecondsSum = 0.0;
  double sliceSecondsLongest = 0.0;
  std::vector<std::pair<double, std::int64_t>> sliceBuckets; // (upper bound s, slices at most that)
  std::string backend; // "gl", "cpu"; empty while the render worker has not resolved it
};

/// The Prometheus text format (version 0.0.4) of every counter and gauge.
std::string metricsText(const Metrics& metrics, const MetricsGauges& gauges);

} // namespace apbr::server
