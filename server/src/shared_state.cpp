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
      addresses_(config.maxSessionsPerAddress) {}

std::optional<std::int64_t> SharedState::admit(std::uint64_t session) {
  std::lock_guard lock(mutex_);
  const std::int64_t total = config_.gpuBudgetMb << 20;
  const std::int64_t budget = std::min(config_.sessionBudgetMb << 20, total - reserved_);
  if (sessions_ >= config_.maxSessions || budget <= 0 || !render_.addSession(session, budget)) return std::nullopt;
  reserved_ += budget;
  ++sessions_;
  return budget;
}

void SharedState::release(std::uint64_t session, std::int64_t budget) {
  render_.removeSession(session);
  std::lock_guard lock(mutex_);
  reserved_ -= budget;
  --sessions_;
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
  return server::metricsText(metrics_, gauges);
}

} // namespace apbr::server
