#pragma once
// The APBR switch between O-PBR and I-PBR (DESIGN.md 2, APBR) as an asynchronous state machine
// with hysteresis, dwell and back-off, and cost-aware: where both methods fit, the one predicted
// to reach the target quality sooner (method_cost.hpp). Clock-free: every time is passed in by
// the caller.
#include "apbr/renderer/method_cost.hpp"
#include "apbr/renderer/renderer.hpp"
#include "apbr/renderer/residency_estimate.hpp"

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <optional>

namespace apbr::renderer {

/// What the user asked for: the paper's automatic rule, or one method forced.
enum class ModeRequest : std::uint8_t { Auto, Opbr, Ipbr };
enum class SwitchReason : std::uint8_t {
  Fits,       // auto: S_D fits (from O-PBR: below the entry threshold), I-PBR wanted: the paper's rule
  DoesNotFit, // auto: S_D at or above S_GPU (from O-PBR: not below the entry threshold), O-PBR wanted
  Forced,     // the mode request names the other method
  /// auto: I-PBR fits, but the measured times predict O-PBR reaches the target quality sooner
  /// (by SwitchPolicySettings::costMargin to leave I-PBR; at all to stay on O-PBR).
  Faster,
};
enum class SwitchOutcome : std::uint8_t { Pending, Completed, Cancelled, Failed };
const char* switchReasonName(SwitchReason reason);
const char* switchOutcomeName(SwitchOutcome outcome);

struct SwitchPolicySettings {
  /// Hysteresis: I-PBR is wanted only when S_D < (1 - margin) * S_GPU, O-PBR again only when
  /// S_D >= S_GPU; in between nothing changes. Margin 0 is the paper's rule exactly. In [0, 1).
  double margin = 0.1;
  /// Hysteresis of the cost-aware choice. Where I-PBR fits and both methods' times to the target
  /// are predicted, O-PBR is wanted only when its time is below (1 - costMargin) times I-PBR's,
  /// and I-PBR again as soon as its time is at most O-PBR's; in between nothing changes. So a
  /// cost ratio that favours I-PBR always gives the paper's choice, and O-PBR must win clearly.
  /// In [0, 1).
  double costMargin = 0.2;
  /// Minimum dwell: after a completed switch, no automatic request until both have passed
  /// (frames = update() calls since). Forced requests do not wait for it: the user asked. After
  /// a failed preparation no request of any kind until both have passed again (the back-off).
  double minDwellSeconds = 0.5;
  std::int64_t minDwellFrames = 0;
  /// Most records kept in history(); older ones are dropped (switchCount() keeps counting).
  std::size_t historyLimit = 64;
  void validate() const; // throws RequestError naming the bad setting
};

/// One requested switch. latency() is the time from the request to the caller's report that
/// the new method's data was ready (bricks resident, particles restored).
struct SwitchRecord {
  Method from = Method::Opbr;
  Method to = Method::Ipbr;
  SwitchReason reason = SwitchReason::Fits;
  SwitchOutcome outcome = SwitchOutcome::Pending;
  double requestedAt = 0.0;
  double endedAt = 0.0; // completed, cancelled or failed; meaningless while pending
  double latency() const { return endedAt - requestedAt; }
};

/// What the policy wants after an update() and why: the method it heads for (pending or in
/// use, or the one a dwell still holds back), the rule that chose it, and the predicted times it
/// was given (empty: the paper's rule alone).
struct SwitchChoice {
  Method method = Method::Opbr;
  SwitchReason reason = SwitchReason::DoesNotFit;
  PredictedTimes predicted;
};

/// What to do this frame.
struct SwitchDecision {
  Method render = Method::Opbr;  // the method in use: render with it
  std::optional<Method> prepare;    // a pending switch: make this method's data ready
  bool requested = false;              // that request began this frame: start preparing
  bool cancelled = false;              // a pending request was dropped this frame: stop preparing
};

/// The APBR switch as a state machine, asynchronous: update() says which method to render and
/// which one to prepare; the frames keep using the current method until the caller reports
/// (reportReady) that the prepared one is ready, and only then does the switch happen. Not
/// thread-safe: one session's frame loop owns it.
class SwitchPolicy {
public:
  explicit SwitchPolicy(const SwitchPolicySettings& settings = {}, Method initial = Method::Opbr);

  /// Takes effect at the next update(); a forced mode cancels a pending request for the other
  /// method there.
  void setMode(ModeRequest mode) { mode_ = mode; }
  ModeRequest mode() const { return mode_; }

  /// Once per frame, with that frame's S_D and S_GPU (both >= 0) and time; `now` never decreases.
  /// `predicted`: each method's time to the target quality (MethodCostModel); where either is
  /// missing, the paper's rule alone decides between methods that fit.
  SwitchDecision update(std::int64_t dataBytes, std::int64_t gpuBytes, double now, const PredictedTimes& predicted = {});
  SwitchDecision update(const ResidencyEstimate& estimate, double now, const PredictedTimes& predicted = {}) {
    return update(estimate.dataBytes, estimate.gpuBytes, now, predicted);
  }
  /// The data of `method` is ready. Completes the pending switch to it and returns true; a
  /// report for anything else (a request cancelled meanwhile) is stale and ignored: false.
  bool reportReady(Method method, double now);
  /// Preparing `method` failed (GpuBudgetExceeded, a bad brick): the request ends as Failed, the
  /// current method stays, and the dwell restarts so that it is not retried every frame.
  /// Returns false, ignoring it, when no request for `method` is pending.
  bool reportFailed(Method method, double now);

  Method current() const { return current_; }
  /// The newest update()'s choice (before the first: the initial method, DoesNotFit).
  const SwitchChoice& choice() const { return choice_; }
  std::optional<Method> pending() const;
  /// The most recent records, oldest first, at most settings.historyLimit; the pending one last.
  const std::deque<SwitchRecord>& history() const { return history_; }
  std::int64_t switchCount() const { return switchCount_; } // completed switches, all time

private:
  /// When something happened, and the update() calls (frames) since.
  struct Since {
    double at = 0.0;
    std::int64_t frames = 0;
  };
  bool waited(const std::optional<Since>& since, double now) const; // the dwell has passed
  void advanceClock(double now);
  SwitchChoice choose(Method heading, std::int64_t dataBytes, std::int64_t gpuBytes,
                      const PredictedTimes& predicted) const;
  void request(Method to, SwitchReason reason, double now);
  void endPending(SwitchOutcome outcome, double now);

  SwitchPolicySettings settings_;
  ModeRequest mode_ = ModeRequest::Auto;
  Method current_;
  bool pending_ = false;              // the newest record of history_ is the pending request
  std::optional<Since> lastSwitch_;   // none: no dwell to wait for
  std::optional<Since> lastFailure_;  // none: no back-off
  double lastNow_ = -INFINITY;
  std::deque<SwitchRecord> history_;
  std::int64_t switchCount_ = 0;
  SwitchChoice choice_;
};

} // namespace apbr::renderer
