#pragma once
// A session's render settings (protocol README 5.7) as the adaptive renderer's, and what the
// renderer reports as the protocol's stats and frame methods.
#include "apbr/protocol/messages.hpp"
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/renderer.hpp"

#include <cstdint>

namespace apbr::bridge {

renderer::ModeRequest toRenderer(protocol::RenderMode mode);
renderer::IpbrEstimator toRenderer(protocol::Estimator estimator);
protocol::RenderMethod toProtocol(renderer::Method method);
protocol::SwitchReason toProtocol(renderer::SwitchReason reason);

/// The renderer's side of a session's render settings; the codec and JPEG qualities stay the
/// server's (frame encoding is no renderer's business).
struct RendererSettings {
  renderer::ModeRequest mode = renderer::ModeRequest::Auto;
  renderer::IpbrEstimator estimator = renderer::IpbrEstimator::Stochastic;
  int lr = 2;                // O-PBR particle sets
  int movingEnsembles = 2;   // I-PBR ensembles per frame while the view moves
  int targetEnsembles = 256; // 0: the RMSE target alone
  double targetRmse = 0.0;   // 0: the ensemble target alone
};
/// A PSNR target becomes the RMSE of README 5.7 (PSNR_est = 20 log10(1 / RMSE_est), colours in
/// [0, 1]) with no ensemble target; an ensemble target keeps targetRmse 0.
RendererSettings toRenderer(const protocol::RenderSettings& settings);

/// Fills the stats fields that come from the renderer's figures of the newest frame (method,
/// pending switch, memory, S_D, ensembles, caches, fallback, the policy's choice and its predicted
/// times, the newest completed switch with `switchFrame`, the frame at which the session saw it). The session's own figures (mode,
/// budget, fps, latency, frame counts, step, still) are left as they are.
void fillStats(const renderer::AdaptiveFrameStats& frame, std::int64_t switchFrame, protocol::Stats& stats);

} // namespace apbr::bridge
