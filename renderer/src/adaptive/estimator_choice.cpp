// The adaptive renderer's use of its cost model: each method's predicted time to the target, the
// I-PBR estimator of a frame, and what a frame's time and error teach the model
// (AdaptiveRenderer::Impl, adaptive_renderer_impl.hpp).
#include "adaptive/adaptive_renderer_impl.hpp"

#include <algorithm>

namespace apbr::renderer {

const char* estimatorReasonName(EstimatorReason reason) {
  switch (reason) {
  case EstimatorReason::Requested:
    return "requested";
  case EstimatorReason::Moving:
    return "moving";
  case EstimatorReason::SurfacesNotExact:
    return "surfaces_not_exact";
  case EstimatorReason::ExpectedNotMeasured:
    return "expected_not_measured";
  case EstimatorReason::ExpectedSooner:
    return "expected_sooner";
  case EstimatorReason::StochasticSooner:
    return "stochastic_sooner";
  }
  return "unknown";
}

PredictedTimes AdaptiveRenderer::Impl::predictTimes(const AdaptiveFrameRequest& r) const {
  const RefinementSettings& refinement = settings.refinement;
  const QualityTarget target = qualityTarget();
  const int width = r.render.base.width, height = r.render.base.height;
  PredictedTimes predicted;
  const bool autoEstimator =
      r.mode == ModeRequest::Auto && r.render.estimator == IpbrEstimator::Stochastic && surfacesExact(r.meshes);
  predicted.ipbr =
      costModel.predictSeconds(Method::Ipbr, width, height, target, refinement.maxEnsembles, r.render.estimator);
  if (autoEstimator) {
    const std::optional<double> expected = exactFrameSeconds(width, height);
    if (expected && (!predicted.ipbr || *expected < *predicted.ipbr)) predicted.ipbr = expected;
  }
  predicted.opbr = costModel.predictSeconds(Method::Opbr, width, height, target,
                                            std::min(r.render.ensembles, refinement.maxEnsembles));
  return predicted;
}

EstimatorChoice AdaptiveRenderer::Impl::chooseEstimator(const AdaptiveFrameRequest& r, Method method,
                                                        bool still) const {
  const IpbrEstimator asked = r.render.estimator;
  if (method != Method::Ipbr) return {asked, EstimatorReason::Requested};
  if (r.mode != ModeRequest::Auto || asked == IpbrEstimator::Expected) return {asked, EstimatorReason::Requested};
  if (!still) return {asked, EstimatorReason::Moving};
  if (!surfacesExact(r.meshes)) return {asked, EstimatorReason::SurfacesNotExact};
  const int width = r.render.base.width, height = r.render.base.height;
  const std::optional<double> expected = exactFrameSeconds(width, height);
  if (!expected) return {IpbrEstimator::Expected, EstimatorReason::ExpectedNotMeasured};
  const std::optional<double> stochastic = costModel.predictSeconds(
      Method::Ipbr, width, height, qualityTarget(), settings.refinement.maxEnsembles, IpbrEstimator::Stochastic);
  if (!stochastic || *expected < *stochastic) return {IpbrEstimator::Expected, EstimatorReason::ExpectedSooner};
  return {IpbrEstimator::Stochastic, EstimatorReason::StochasticSooner};
}

int AdaptiveRenderer::Impl::stillHint(const AdaptiveFrameRequest& r, Method method, IpbrEstimator estimator) const {
  if (settings.refinement.targetRmse <= 0.0) return 0;
  const std::optional<int> n = costModel.ensemblesToTarget(
      method, r.render.base.width, r.render.base.height, qualityTarget(), settings.refinement.maxEnsembles, estimator);
  return n && *n > 1 ? *n : 0;
}

void AdaptiveRenderer::Impl::recordCost(const AdaptiveFrameRequest& r, Method method, IpbrEstimator estimator,
                                        int ensembles, double seconds, const ProgressiveRefinement& refinement) {
  const int width = r.render.base.width, height = r.render.base.height;
  costModel.recordFrame(method, width, height, ensembles, std::max(0.0, seconds), estimator);
  if (const std::optional<double> rmse = refinement.estimatedRmse())
    costModel.recordRmse(method, width, height, *rmse, refinement.accumulated(), estimator);
}

void AdaptiveRenderer::Impl::reportQuality(const AdaptiveFrameRequest& r, Method method, const RefinementStep& plan,
                                           const std::optional<Image>& previous, const Image& current,
                                           ProgressiveRefinement& refinement) {
  if (method == Method::Ipbr && r.render.estimator == IpbrEstimator::Expected && surfacesExact(r.meshes)) {
    refinement.reportExact();
    if (refinement.usesErrorEstimate()) refinement.reportVariance(0.0);
    return;
  }
  if (!refinement.usesErrorEstimate()) return; // a full-image pass per frame, only for an RMSE target
  if (plan.restart || !previous || previous->rgba.size() != current.rgba.size() || current.rgba.empty()) return;
  double sum = 0.0;
  for (std::size_t i = 0; i < current.rgba.size(); ++i) {
    const double d = static_cast<double>(current.rgba[i]) - previous->rgba[i];
    sum += d * d;
  }
  refinement.reportDifference(sum / static_cast<double>(current.rgba.size()));
}

} // namespace apbr::renderer
