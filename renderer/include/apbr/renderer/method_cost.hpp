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
  /// Frames of a method at an image size before its seconds per ensemble count: the first frames
  /// of a method pay for warm-up (particle sets made, caches filled), which later ones do not.
  int minFrames = 3;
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

  /// One frame of `method` at width x height added `ensembles` (>= 1) in `seconds` (>= 0).
  void recordFrame(Method method, int width, int height, int ensembles, double seconds);
  /// The refinement's RMSE estimate after `accumulated` (>= 1) ensembles of the same view: one
  /// measurement of c = RMSE sqrt(N). 0 for an estimator without variance.
  void recordRmse(Method method, int width, int height, double rmse, int accumulated);

  /// The running seconds per ensemble once minFrames frames were measured; none before.
  std::optional<double> secondsPerEnsemble(Method method, int width, int height) const;
  /// The running c; none before the first estimate.
  std::optional<double> rmseConstant(Method method, int width, int height) const;
  /// Ensembles the refinement renders before it is done: the count target, or with an RMSE
  /// target ceil((c / rmse)^2) (at least 1) if that comes first, never past maxEnsembles. None
  /// without c for an RMSE target, and where that is more than `methodEnsembles`, the most the
  /// method can accumulate (O-PBR's Lr): it stops short of the session's target.
  std::optional<int> ensemblesToTarget(Method method, int width, int height, const QualityTarget& target,
                                       int methodEnsembles) const;
  /// ensemblesToTarget times secondsPerEnsemble; none where either is.
  std::optional<double> predictSeconds(Method method, int width, int height, const QualityTarget& target,
                                       int methodEnsembles) const;

private:
  struct Entry {
    Method method = Method::Opbr;
    int width = 0;
    int height = 0;
    std::int64_t frames = 0;
    double secondsPerEnsemble = 0.0;
    std::optional<double> rmseConstant;
    std::uint64_t lastUse = 0;
  };
  const Entry* find(Method method, int width, int height) const;
  Entry& entry(Method method, int width, int height); // made when missing, the oldest dropped
  double blend(double mean, double measured, std::int64_t count) const;

  CostModelSettings settings_;
  std::vector<Entry> entries_; // at most sizeLimit per method
  std::uint64_t uses_ = 0;
};

} // namespace apbr::renderer
