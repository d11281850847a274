#pragma once
// The cost side of the APBR choice (issue 14): per method and image size, a running model of
// what the session measured (seconds per ensemble, and the constant c of the 1/sqrt(N) law,
// RMSE(N) = c / sqrt(N)), and from it the time each method is predicted to take to reach the
// session's target quality. Clock-free: the caller passes the measured seconds.
#include "apbr/renderer/renderer.hpp"

#include <cstddef>
#include <cstdint>
#include <optional>
#include <vector>

namespace apbr::renderer {

/// Each method's predicted seconds to the target quality from a fresh accumulation; none where
/// the model cannot tell (too few measurements at this image size) or where the method stops
/// before the target (O-PBR's Lr sets short of an ensemble or RMSE target).
struct PredictedTimes {
  std::optional<double> opbr;
  std::optional<double> ipbr;
  std::optional<double> of(Method method) const { return method == Method::Opbr ? opbr : ipbr; }
  bool operator==(const PredictedTimes&) const = default;
};

/// The session's quality target as the refinement states it (RefinementSettings).
struct QualityTarget {
  int ensembles = 0;      // done at this many; 0: no count target
  double rmse = 0.0;      // done once the estimated RMSE is at most this; 0: none
  int maxEnsembles = 4096; // done here whatever the targets
};

struct CostModelSettings {
  /// Measured frames of a method at an image size before its seconds per ensemble count.
  int minFrames = 3;
  /// Frames skipped, not averaged, after each start of a method at an image size (its first
  /// frames ever, a switch to it, a scene change: markChange): they pay for warm-up (particle
  /// sets made, bricks and caches filled) that later frames do not. >= 0.
  int warmupFrames = 1;
  /// An estimate of one method (or I-PBR estimator) at an image size expires after this many
  /// frames of the others at that size without a frame of its own: its seconds per ensemble go
  /// back to the prior, "unknown", so the paper's rule decides again (which measures I-PBR anew)
  /// instead of a measurement taken under an old view or TF deciding for ever. >= 1.
  int staleFrames = 64;
  /// Weight of the newest measurement in the running means (exponential averages over about the
  /// last 1 / weight frames), so that a cost that changes with the view or the TF is followed.
  double weight = 0.25;
  /// Image sizes remembered per method; the least recently measured one is forgotten past it (a
  /// session resizing its window must not grow the model).
  std::size_t sizeLimit = 8;
  void validate() const; // throws RequestError naming the bad setting
};

/// The running model of one session. Not thread-safe: the frame loop owns it.
class MethodCostModel {
public:
  explicit MethodCostModel(const CostModelSettings& settings = {});

  /// Every function takes the I-PBR estimator last: I-PBR's two estimators are measured apart
  /// (their costs and errors differ several times over); O-PBR ignores it.
  ///
  /// One frame of `method` at width x height added `ensembles` (>= 1) in `seconds` (>= 0). The
  /// first warmupFrames after a start are counted but not averaged.
  void recordFrame(Method method, int width, int height, int ensembles, double seconds,
                   IpbrEstimator estimator = IpbrEstimator::Stochastic);
  /// The refinement's RMSE estimate after `accumulated` (>= 1) ensembles of the same view: one
  /// measurement of c = RMSE sqrt(N). 0 for an estimator without variance.
  void recordRmse(Method method, int width, int height, double rmse, int accumulated,
                  IpbrEstimator estimator = IpbrEstimator::Stochastic);
  /// The method (estimator) starts again at every size (a switch to it, a scene change): its
  /// next warmupFrames frames at each size are not averaged.
  void markChange(Method method, IpbrEstimator estimator = IpbrEstimator::Stochastic);

  /// The running seconds per ensemble once minFrames frames were measured; none before, and
  /// none once the estimate expired (staleFrames).
  std::optional<double> secondsPerEnsemble(Method method, int width, int height,
                                           IpbrEstimator estimator = IpbrEstimator::Stochastic) const;
  /// The running c; none before the first estimate.
  std::optional<double> rmseConstant(Method method, int width, int height,
                                     IpbrEstimator estimator = IpbrEstimator::Stochastic) const;
  /// Ensembles the refinement renders before it is done: the count target, or with an RMSE
  /// target ceil((c / rmse)^2) (at least 1) if that comes first, never past maxEnsembles. None
  /// without c for an RMSE target, and where that is more than `methodEnsembles`, the most the
  /// method can accumulate (O-PBR's Lr): it stops short of the session's target.
  ///
  /// O-PBR with an ensemble target beyond its Lr sets (the server's defaults: Lr 2, target 256)
  /// has none, on purpose: its refinement stops at Lr sets, short of the quality the target
  /// asks for, so a time "to the target" would compare its coarser image with I-PBR's finished
  /// one. Its prediction exists where Lr reaches the target (a larger Lr, a lower target, an
  /// RMSE target its c meets within Lr sets); otherwise the paper's rule decides.
  std::optional<int> ensemblesToTarget(Method method, int width, int height, const QualityTarget& target,
                                       int methodEnsembles, IpbrEstimator estimator = IpbrEstimator::Stochastic) const;
  /// ensemblesToTarget times secondsPerEnsemble; none where either is.
  std::optional<double> predictSeconds(Method method, int width, int height, const QualityTarget& target,
                                       int methodEnsembles, IpbrEstimator estimator = IpbrEstimator::Stochastic) const;

private:
  /// What an entry measures: O-PBR, or I-PBR with one estimator.
  struct Key {
    Method method = Method::Opbr;
    IpbrEstimator estimator = IpbrEstimator::Stochastic; // Stochastic for O-PBR
    bool operator==(const Key&) const = default;
  };
  static Key keyOf(Method method, IpbrEstimator estimator) {
    return {method, method == Method::Opbr ? IpbrEstimator::Stochastic : estimator};
  }
  struct Entry {
    Key key;
    int width = 0;
    int height = 0;
    std::int64_t frames = 0;      // averaged into secondsPerEnsemble
    std::int64_t warmupLeft = 0;  // frames still to skip
    std::int64_t othersSince = 0; // frames of other keys at this size since this one's last
    double secondsPerEnsemble = 0.0;
    std::optional<double> rmseConstant;
    std::uint64_t lastUse = 0;
  };
  const Entry* find(Key key, int width, int height) const;
  Entry& entry(Key key, int width, int height); // made when missing, the oldest dropped
  double blend(double mean, double measured, std::int64_t count) const;

  CostModelSettings settings_;
  std::vector<Entry> entries_; // at most sizeLimit per method
  std::uint64_t uses_ = 0;
};

} // namespace apbr::renderer
