#include "shared_state.hpp"

#include <algorithm>
#include <spdlog/spdlog.h>

namespace apbr::server {

namespace {

protocol::Limits limitsOf(const ServerConfig& config) {
  protocol::Limits limits;
  limits.maxMessageBytes = config.maxMessageBytes;
  limits.maxUnackedFrames = config.maxUnackedFrames;
  limits.maxMessagesPerSecond = config.maxMessagesPerSecond;
  limits.maxImageSize = config.maxImageSize;
  limits.validate();
  return limits;
}

std::filesystem::path staticRootOf(const ServerConfig& config) {
  const auto root = config.staticRoot.empty() ? std::filesystem::path(APBR_DEFAULT_STATIC_ROOT) : config.staticRoot;
  std::error_code ec;
  const auto canonical = std::filesystem::canonical(root, ec);
  if (!ec) return canonical;
  spdlog::warn("static_root '{}' does not exist: only the API is served", root.string());
  return root;
}

} // namespace

SharedState::SharedState(const ServerConfig& config, RenderService& render)
    : config_(config), render_(render), limits_(limitsOf(config)), staticRoot_(staticRootOf(config)),
      catalog_(config.dataRoots, config.datasetRescanSeconds), open_(config.brickCacheMb << 20),
      addresses_(config.sessionsPerAddress()) {}

std::optional<std::int64_t> SharedState::admit(std::uint64_t session, const std::string& address) {
  std::lock_guard lock(mutex_);
  const std::int64_t total = config_.gpuBudgetMb << 20;
  const std::int64_t budget = std::min(config_.sessionBudgetMb << 20, total - reserved_);
  if (sessions_ >= config_.maxSessions || budget <= 0 || !render_.addSession(session, budget, config_.renderShare(address)))
    return std::nullopt;
  reserved_ += budget;
  ++sessions_;
  SessionRecord record;
  record.address = address;
  record.budgetBytes = budget;
  record.started = record.lastMessage = std::chrono::steady_clock::now();
  sessionRecords_[session] = std::move(record);
  return budget;
}

void SharedState::release(std::uint64_t session, std::int64_t budget) {
  render_.removeSession(session);
  std::lock_guard lock(mutex_);
  reserved_ -= budget;
  --sessions_;
  sessionRecords_.erase(session);
}

void SharedState::sessionActive(std::uint64_t session) {
  std::lock_guard lock(mutex_);
  if (const auto it = sessionRecords_.find(session); it != sessionRecords_.end())
    it->second.lastMessage = std::chrono::steady_clock::now();
}

void SharedState::sessionFrame(std::uint64_t session, std::optional<double> latencySeconds, double waitSeconds,
                               double gapSeconds) {
  std::lock_guard lock(mutex_);
  const auto it = sessionRecords_.find(session);
  if (it == sessionRecords_.end()) return;
  auto& record = it->second;
  ++record.framesSent;
  record.longestFrameWaitSeconds = std::max(record.longestFrameWaitSeconds, waitSeconds);
  record.longestFrameGapSeconds = std::max(record.longestFrameGapSeconds, gapSeconds);
  if (latencySeconds) {
    record.latencySecondsSum += *latencySeconds;
    ++record.latencyCount;
    record.latencySecondsMax = std::max(record.latencySecondsMax, *latencySeconds);
  }
}

int SharedState::sessions() const {
  std::lock_guard lock(mutex_);
  return sessions_;
}

std::string SharedState::metricsText() {
  MetricsGauges gauges;
  gauges.sessions = sessions();
  gauges.gpuUsedBytes = render_.usedBytes();
  gauges.gpuBudgetBytes = render_.limitBytes();
  gauges.backend = render_.backendName();
  const auto use = open_.use();
  gauges.openDatasets = use.datasets;
  gauges.brickCacheBytes = use.cacheBytes;
  gauges.sessionsAdmitted = config_.sessionsAdmitted();
  gauges.sessionsPerAddress = addresses_.limit();
  gauges.sessionBudgetBytes = config_.sessionBudgetMb << 20;
  {
    std::lock_guard lock(mutex_);
    gauges.reservedBytes = reserved_;
    const auto now = std::chrono::steady_clock::now();
    for (const auto& [id, record] : sessionRecords_) {
      gauges.sessionList.push_back(record);
      gauges.sessionList.back().id = id;
      gauges.sessionList.back().ageSeconds = std::chrono::duration<double>(now - record.started).count();
      gauges.sessionList.back().idleSeconds = std::chrono::duration<double>(now - record.lastMessage).count();
    }
  }
  // The render worker's own lock, after this one is released: it never takes ours.
  for (auto& record : gauges.sessionList)
    if (const auto service = render_.served(record.id)) {
      record.renderShare = service->share;
      record.renderSeconds = service->servedSeconds;
    }
  const auto slices = render_.sliceTimes();
  gauges.sliceDeadlineSeconds = slices.deadlineSeconds;
  gauges.slices = slices.count;
  gauges.sliceSecondsSum = slices.secondsSum;
  gauges.sliceSecondsLongest = slices.longestSeconds;
  for (std::size_t i = 0; i < SliceTimes::kBucketCount; ++i)
    gauges.sliceBuckets.emplace_back(SliceTimes::kBuckets[i], slices.atMost[i]);
  return server::metricsText(metrics_, gauges);
}

} // namespace apbr::server
