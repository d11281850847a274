#include "apbr/renderer/switch_policy.hpp"

#include "apbr/renderer/errors.hpp"

#include <cmath>
#include <string>

namespace apbr::renderer {

const char* switchReasonName(SwitchReason reason) {
  switch (reason) {
  case SwitchReason::Fits: return "fits";
  case SwitchReason::DoesNotFit: return "does_not_fit";
  case SwitchReason::Forced: return "forced";
  case SwitchReason::Faster: return "faster";
  }
  return "unknown";
}

const char* switchOutcomeName(SwitchOutcome outcome) {
  switch (outcome) {
  case SwitchOutcome::Pending: return "pending";
  case SwitchOutcome::Completed: return "completed";
  case SwitchOutcome::Cancelled: return "cancelled";
  case SwitchOutcome::Failed: return "failed";
  }
  return "unknown";
}

void SwitchPolicySettings::validate() const {
  if (!(margin >= 0.0 && margin < 1.0))
    throw RequestError("switch policy: margin must be in [0, 1), got " + std::to_string(margin));
  if (!(costMargin >= 0.0 && costMargin < 1.0))
    throw RequestError("switch policy: cost margin must be in [0, 1), got " + std::to_string(costMargin));
  if (!(minDwellSeconds >= 0.0 && std::isfinite(minDwellSeconds)))
    throw RequestError("switch policy: min dwell seconds must be finite and >= 0");
  if (minDwellFrames < 0) throw RequestError("switch policy: min dwell frames must be >= 0");
  if (historyLimit < 1) throw RequestError("switch policy: history limit must be at least 1 (the pending request)");
}

SwitchPolicy::SwitchPolicy(const SwitchPolicySettings& settings, Method initial) : settings_(settings), current_(initial) {
  settings_.validate();
  choice_.method = initial;
}

std::optional<Method> SwitchPolicy::pending() const {
  if (!pending_) return std::nullopt;
  return history_.back().to;
}

bool SwitchPolicy::waited(const std::optional<Since>& since, double now) const {
  return !since || (now - since->at >= settings_.minDwellSeconds && since->frames >= settings_.minDwellFrames);
}

void SwitchPolicy::advanceClock(double now) {
  APBR_CHECK(std::isfinite(now) && now >= lastNow_, "switch policy: time must not go back");
  lastNow_ = now;
}

void SwitchPolicy::request(Method to, SwitchReason reason, double now) {
  SwitchRecord record;
  record.from = current_;
  record.to = to;
  record.reason = reason;
  record.outcome = SwitchOutcome::Pending;
  record.requestedAt = now;
  record.endedAt = now;
  history_.push_back(record);
  // The pending record is the newest, and the limit is at least 1, so it is never the one dropped.
  while (history_.size() > settings_.historyLimit) history_.pop_front();
  pending_ = true;
}

void SwitchPolicy::endPending(SwitchOutcome outcome, double now) {
  SwitchRecord& record = history_.back();
  record.outcome = outcome;
  record.endedAt = now;
  pending_ = false;
}

SwitchChoice SwitchPolicy::choose(Method heading, std::int64_t dataBytes, std::int64_t gpuBytes,
                                  const PredictedTimes& predicted) const {
  SwitchChoice choice{heading, SwitchReason::Forced, predicted};
  if (mode_ == ModeRequest::Opbr) {
    choice.method = Method::Opbr;
    return choice;
  }
  if (mode_ == ModeRequest::Ipbr) {
    choice.method = Method::Ipbr;
    return choice;
  }
  // Integer comparison first, so that margin 0 is the paper's S_D < S_GPU exactly. From O-PBR,
  // I-PBR must fit with the margin to spare; once heading for it, it stays until S_D >= S_GPU.
  const bool fits = dataBytes < gpuBytes &&
                    (heading == Method::Ipbr ||
                     static_cast<double>(dataBytes) < (1.0 - settings_.margin) * static_cast<double>(gpuBytes));
  if (!fits) {
    choice.method = Method::Opbr;
    choice.reason = SwitchReason::DoesNotFit;
    return choice;
  }
  // Both fit (O-PBR always does: its sets coarsen to fit). The paper's choice is I-PBR; the
  // measured times overrule it only where both are predicted and O-PBR wins: clearly (by the
  // cost margin) to leave I-PBR, at all to stay on O-PBR.
  if (predicted.opbr && predicted.ipbr) {
    const double opbr = *predicted.opbr, ipbr = *predicted.ipbr;
    const bool opbrFaster = heading == Method::Ipbr ? opbr < (1.0 - settings_.costMargin) * ipbr : opbr < ipbr;
    if (opbrFaster) {
      choice.method = Method::Opbr;
      choice.reason = SwitchReason::Faster;
      return choice;
    }
  }
  choice.method = Method::Ipbr;
  choice.reason = SwitchReason::Fits;
  return choice;
}

SwitchDecision SwitchPolicy::update(std::int64_t dataBytes, std::int64_t gpuBytes, double now,
                                    const PredictedTimes& predicted) {
  APBR_CHECK(dataBytes >= 0 && gpuBytes >= 0, "switch policy: S_D and S_GPU must be >= 0");
  advanceClock(now);
  if (lastSwitch_) ++lastSwitch_->frames;
  if (lastFailure_) ++lastFailure_->frames;

  // The method the session is heading for: the pending one, else the one in use. Hysteresis is
  // relative to it, so a pending I-PBR request survives S_D inside the band.
  const Method heading = pending_ ? history_.back().to : current_;
  choice_ = choose(heading, dataBytes, gpuBytes, predicted);
  const Method want = choice_.method;
  const SwitchReason reason = choice_.reason;

  SwitchDecision decision;
  if (pending_ && want != history_.back().to) {
    // Two methods only: wanting something other than the pending one means staying put.
    endPending(SwitchOutcome::Cancelled, now);
    decision.cancelled = true;
  } else if (!pending_ && want != current_) {
    // A failed preparation is retried only after the dwell, forced or not, so that a refusal
    // (a budget too small for a forced I-PBR) does not cost an upload attempt every frame.
    const bool forced = mode_ != ModeRequest::Auto;
    if (waited(lastFailure_, now) && (forced || waited(lastSwitch_, now))) {
      request(want, reason, now);
      decision.requested = true;
    }
  }
  decision.render = current_;
  decision.prepare = pending();
  return decision;
}

bool SwitchPolicy::reportReady(Method method, double now) {
  if (!pending_ || history_.back().to != method) return false;
  advanceClock(now);
  endPending(SwitchOutcome::Completed, now);
  current_ = method;
  ++switchCount_;
  lastSwitch_ = Since{now, 0};
  return true;
}

bool SwitchPolicy::reportFailed(Method method, double now) {
  if (!pending_ || history_.back().to != method) return false;
  advanceClock(now);
  endPending(SwitchOutcome::Failed, now);
  lastFailure_ = Since{now, 0};
  return true;
}

} // namespace apbr::renderer
