#include "apbr/renderer/progressive_refinement.hpp"

#include "adaptive/same_camera.hpp"
#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <cmath>
#include <string>

namespace apbr::renderer {

bool RefinementView::operator==(const RefinementView& other) const {
  return sameCamera(camera, other.camera) && width == other.width && height == other.height && step == other.step &&
         method == other.method && sceneRevision == other.sceneRevision;
}

void RefinementSettings::validate() const {
  auto inRange = [](int v, int lo, int hi, const char* what) {
    if (v < lo || v > hi)
      throw RequestError(std::string("refinement: ") + what + " must be in [" + std::to_string(lo) + ", " + std::to_string(hi) +
                         "], got " + std::to_string(v));
  };
  inRange(movingEnsembles, 1, kMaxEnsemblesPerFrame, "moving ensembles");
  inRange(stillEnsemblesPerFrame, 1, kMaxEnsemblesPerFrame, "still ensembles per frame");
  inRange(maxEnsembles, 1, 1 << 30, "max ensembles");
  inRange(targetEnsembles, 0, maxEnsembles, "target ensembles");
  if (!(targetRmse >= 0.0 && std::isfinite(targetRmse))) throw RequestError("refinement: target RMSE must be finite and >= 0");
}

ProgressiveRefinement::ProgressiveRefinement(const RefinementSettings& settings) : settings_(settings) {
  settings_.validate();
}

std::optional<double> ProgressiveRefinement::estimatedRmse() const {
  if (varianceCount_ == 0 || accumulated_ == 0) return std::nullopt;
  return std::sqrt(std::max(0.0, varianceSum_ / static_cast<double>(varianceCount_)) / accumulated_);
}

bool ProgressiveRefinement::done() const {
  if (!view_) return false;
  if (exact_ && accumulated_ >= 1) return true;
  if (accumulated_ >= settings_.maxEnsembles) return true;
  if (settings_.targetEnsembles > 0 && accumulated_ >= settings_.targetEnsembles) return true;
  if (settings_.targetRmse > 0.0) {
    const std::optional<double> rmse = estimatedRmse();
    if (rmse && *rmse <= settings_.targetRmse) return true;
  }
  return false;
}

RefinementStep ProgressiveRefinement::plan(const RefinementView& view, int stillHint, bool exact) {
  APBR_CHECK(stillHint >= 0, "a still hint is a count of ensembles");
  RefinementStep step;
  int wanted = 0; // the ensembles a frame takes where an estimate or the hint says so
  if (!view_ || !(*view_ == view)) {
    view_ = view;
    accumulated_ = 0;
    varianceSum_ = 0.0;
    varianceCount_ = 0;
    exact_ = false;
    ramp_ = settings_.movingEnsembles;
    step.restart = true;
    // The frame after this one adds the ramp's first step, and measures the view's own error.
    if (stillHint > 0) wanted = std::max(settings_.movingEnsembles, stillHint - 2 * settings_.movingEnsembles);
    if (exact) {
      exact_ = true;
      wanted = 1;
    }
  } else if (done()) {
    lastEnsembles_ = 0;
    lastWasRestart_ = false;
    step.accumulated = accumulated_;
    step.done = true;
    return step;
  } else {
    ramp_ = std::min(settings_.stillEnsemblesPerFrame, 2 * ramp_);
    if (settings_.targetRmse > 0.0 && varianceCount_ > 0) {
      // N >= s^2 / rmse^2 meets the target; the estimate is a mean over every pixel, so it is
      // close, and one frame more than it says costs more than the few ensembles it may miss.
      const double variance = std::max(0.0, varianceSum_ / static_cast<double>(varianceCount_));
      const double need = std::ceil(variance / (settings_.targetRmse * settings_.targetRmse));
      if (need > accumulated_)
        wanted = static_cast<int>(std::min<double>(need - accumulated_, RefinementSettings::kMaxEnsemblesPerFrame));
    }
  }
  int k = wanted > 0 ? std::min(wanted, RefinementSettings::kMaxEnsemblesPerFrame) : ramp_;
  k = std::min(k, settings_.maxEnsembles - accumulated_);
  if (settings_.targetEnsembles > 0) k = std::min(k, settings_.targetEnsembles - accumulated_);
  APBR_CHECK(k >= 1, "a frame that is not done adds ensembles"); // targets and bounds are >= 1 past done()
  accumulated_ += k;
  lastEnsembles_ = k;
  lastWasRestart_ = step.restart;
  step.ensembles = k;
  step.accumulated = accumulated_;
  step.done = done();
  return step;
}

void ProgressiveRefinement::reportDifference(double meanSquaredDifference) {
  APBR_CHECK(std::isfinite(meanSquaredDifference) && meanSquaredDifference >= 0.0, "difference must be finite and >= 0");
  APBR_CHECK(!lastWasRestart_ && lastEnsembles_ > 0 && accumulated_ > lastEnsembles_,
             "a difference needs a frame that added ensembles to the same view's earlier ones");
  const double n = accumulated_, k = lastEnsembles_;
  varianceSum_ += meanSquaredDifference * n * (n - k) / k;
  ++varianceCount_;
}

void ProgressiveRefinement::reportExact() {
  APBR_CHECK(view_.has_value(), "an exact image needs a planned frame");
  exact_ = true;
}

void ProgressiveRefinement::reportVariance(double meanPixelVariance) {
  APBR_CHECK(std::isfinite(meanPixelVariance) && meanPixelVariance >= 0.0, "variance must be finite and >= 0");
  APBR_CHECK(view_.has_value(), "a variance needs a planned frame");
  varianceSum_ += meanPixelVariance;
  ++varianceCount_;
}

} // namespace apbr::renderer
