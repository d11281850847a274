#include "apbr/bridge/render.hpp"

#include "apbr/protocol/limits.hpp"
#include "apbr/renderer/histogram.hpp"
#include "apbr/renderer/render_limits.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <algorithm>
#include <cmath>
#include <variant>

namespace apbr::bridge {

// Where the protocol and the renderer state the same bound, they agree: a request the protocol
// lets through is never refused by the renderer for it, nor the other way round.
static_assert(protocol::kMaxImageSide == renderer::kMaxImageSide, "one largest image side");
static_assert(protocol::kMaxEnsembles == renderer::kMaxEnsembles, "one largest ensemble count per render");
static_assert(protocol::kMaxHistogramBins == renderer::kMaxHistogramBins, "one largest histogram");
static_assert(protocol::Limits{}.maxTransferFunctionPoints == std::int64_t(renderer::TransferFunction::kMaxPoints),
              "one largest TF");

renderer::ModeRequest toRenderer(protocol::RenderMode mode) {
  switch (mode) {
  case protocol::RenderMode::Ipbr:
    return renderer::ModeRequest::Ipbr;
  case protocol::RenderMode::Opbr:
    return renderer::ModeRequest::Opbr;
  case protocol::RenderMode::Auto:
    break;
  }
  return renderer::ModeRequest::Auto;
}

renderer::IpbrEstimator toRenderer(protocol::Estimator estimator) {
  return estimator == protocol::Estimator::Expected ? renderer::IpbrEstimator::Expected
                                                    : renderer::IpbrEstimator::Stochastic;
}

protocol::RenderMethod toProtocol(renderer::Method method) {
  return method == renderer::Method::Ipbr ? protocol::RenderMethod::Ipbr : protocol::RenderMethod::Opbr;
}

protocol::SwitchReason toProtocol(renderer::SwitchReason reason) {
  switch (reason) {
  case renderer::SwitchReason::Fits:
    return protocol::SwitchReason::Fits;
  case renderer::SwitchReason::DoesNotFit:
    return protocol::SwitchReason::DoesNotFit;
  case renderer::SwitchReason::Faster:
    return protocol::SwitchReason::Faster;
  case renderer::SwitchReason::Forced:
    break;
  }
  return protocol::SwitchReason::Forced;
}

RendererSettings toRenderer(const protocol::RenderSettings& settings) {
  RendererSettings out;
  out.mode = toRenderer(settings.mode);
  out.estimator = toRenderer(settings.estimator);
  out.lr = static_cast<int>(settings.lr);
  out.movingEnsembles = static_cast<int>(settings.ensembles);
  if (const auto* target = std::get_if<protocol::EnsembleTarget>(&settings.targetQuality)) {
    out.targetEnsembles = static_cast<int>(target->ensembles);
  } else {
    // README 5.7: PSNR_est = 20 log10(1 / RMSE_est), colours in [0, 1].
    out.targetEnsembles = 0;
    out.targetRmse = std::pow(10.0, -std::get<protocol::PsnrTarget>(settings.targetQuality).decibels / 20.0);
  }
  return out;
}

void fillStats(const renderer::AdaptiveFrameStats& s, std::int64_t switchFrame, protocol::Stats& stats) {
  stats.renderer = toProtocol(s.method);
  stats.backend = s.backend == renderer::Backend::Gl ? protocol::RenderBackend::Gl : protocol::RenderBackend::Cpu;
  if (s.preparing) stats.pendingSwitch = toProtocol(*s.preparing);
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
  stats.lod = protocol::LevelOfDetail{s.level, s.ipbrLevel, s.levelCount};
  stats.choice = protocol::MethodChoice{toProtocol(s.choice.method), toProtocol(s.choice.reason),
                                        s.choice.predicted.opbr, s.choice.predicted.ipbr};
  // The newest completed switch; a pending one shows in pending_switch.
  if (s.lastSwitch && s.lastSwitch->outcome == renderer::SwitchOutcome::Completed) {
    const auto& record = *s.lastSwitch;
    stats.lastSwitch =
        protocol::RendererSwitch{toProtocol(record.from), toProtocol(record.to), toProtocol(record.reason),
                                 std::max(0.0, record.latency()), switchFrame};
  }
}

} // namespace apbr::bridge
