#pragma once
// Progressive refinement (DESIGN.md 2): how many ensembles to add per frame, and when the image
// is done, with the error estimate that needs no second buffer.
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/renderer.hpp"

#include <cstdint>
#include <optional>

namespace apbr::renderer {

/// What the refined image depends on. Any difference restarts the accumulation; the caller
/// bumps sceneRevision for everything not listed (a TF, a field, a mesh, a render setting).
struct RefinementView {
  Camera camera;
  int width = 0;
  int height = 0;
  std::int64_t step = 0;
  Method method = Method::Ipbr;
  std::uint64_t sceneRevision = 0;
  bool operator==(const RefinementView& other) const; // exact: every camera field compared
};

struct RefinementSettings {
  int movingEnsembles = 2;          // per frame while the view changes: quick, noisy frames
  /// Once still, the ensembles added per frame double from 2 * movingEnsembles up to this, so
  /// the first refined frames come as quickly as the moving ones and later ones cost less
  /// overhead per ensemble. At most kMaxEnsemblesPerFrame (FrameSettings' bound).
  int stillEnsemblesPerFrame = 32;
  int targetEnsembles = 256;        // done once this many are accumulated; 0: no count target
  double targetRmse = 0.0;          // done once the estimated RMSE is at most this; 0: off
  int maxEnsembles = 4096;          // done at this many whatever the targets: the bound
  void validate() const;            // throws RequestError naming the bad setting

  static constexpr int kMaxEnsemblesPerFrame = kMaxEnsembles;
};

/// This frame's work.
struct RefinementStep {
  int ensembles = 0;      // to render and add; 0 when done
  bool restart = false;   // clear the accumulator first: the view changed
  int accumulated = 0;    // ensembles in the accumulator after this frame
  /// The target is reached with this frame: its image is the final one, and later plans render
  /// nothing (ensembles 0, done) until the view changes.
  bool done = false;
};

/// Decides, per frame, how many ensembles to add to the accumulator, and when to stop.
///
/// Error estimate: with per-pixel variance s^2 of one ensemble, the mean of N ensembles has
/// error variance s^2 / N, so RMSE = sqrt(mean_pixels(s^2) / N). After the caller adds k
/// ensembles to N - k, the refined images M_N and M_{N-k} differ by (k / N)(B_k - M_{N-k}),
/// B_k the mean of the k new ones, independent of M_{N-k}; so E[mean (M_N - M_{N-k})^2] =
/// mean(s^2) k / (N (N - k)), and D N (N - k) / k estimates mean(s^2) without a second buffer.
/// The estimates of one still period are averaged (each is unbiased) and reset on restart.
class ProgressiveRefinement {
public:
  explicit ProgressiveRefinement(const RefinementSettings& settings = {});

  /// Once per frame. The ensembles returned count as accumulated (the caller renders them).
  ///
  /// With an RMSE target and an error estimate of this view, a frame adds what the estimate says
  /// the target still needs (ceil(s^2 / rmse^2) - N, up to kMaxEnsemblesPerFrame), not the next
  /// step of the doubling ramp: each frame has a fixed cost (rays, surfaces, the read-back), so
  /// fewer, larger frames reach the target sooner. `stillHint` (> 0: the caller knows the view
  /// is still, e.g. the camera is that of the frame before) is the ensembles predicted from
  /// earlier views (the cost model's c): a restart then renders all of them but the ramp's first
  /// step, and the frame after it (that first step) measures this view's own error. `exact`:
  /// the caller knows the estimator has no variance in this view (reportExact): a restart then
  /// renders one ensemble, which is final.
  RefinementStep plan(const RefinementView& view, int stillHint = 0, bool exact = false);
  /// After rendering a frame that was not a restart: the mean, over pixels and channels, of the
  /// squared difference between this frame's refined image and the previous one.
  void reportDifference(double meanSquaredDifference);
  /// Or, where the accumulator keeps squares: the mean over pixels of one ensemble's variance.
  void reportVariance(double meanPixelVariance);
  /// The estimator has no variance in this view (I-PBR's expected estimator with no surface
  /// drawn stochastically): every ensemble is the same image, so the one rendered is final
  /// whatever the targets, until the view restarts.
  void reportExact();
  /// Forces a restart at the next plan() (a failed frame, a fallback the view does not show).
  void restart() { view_.reset(); }

  /// Whether an error estimate can end the refinement (an RMSE target is set): without one,
  /// reporting differences or variances is work nobody reads.
  bool usesErrorEstimate() const { return settings_.targetRmse > 0.0; }
  int accumulated() const { return accumulated_; }
  std::optional<double> estimatedRmse() const;
  bool done() const;

private:
  RefinementSettings settings_;
  std::optional<RefinementView> view_;
  int accumulated_ = 0;
  int ramp_ = 0;                // ensembles per still frame before the target clips them
  int lastEnsembles_ = 0;       // added by the last plan()
  bool lastWasRestart_ = false;
  bool exact_ = false;          // reportExact since the restart
  double varianceSum_ = 0.0;    // of the per-ensemble variance estimates since the restart
  std::int64_t varianceCount_ = 0;
};

} // namespace apbr::renderer
