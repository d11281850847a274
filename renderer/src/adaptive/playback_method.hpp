#pragma once
// The method a playing frame draws with (AdaptiveFrameRequest::playing). The paper plays
// O-PBR from per-step particle sets because a step's volume did not fit its GPU; with levels of
// detail a zoomed-out step's bricks are a few MB (far inside the budget), and making a step's
// I-PBR data ready is reading those bricks (tens of ms; kept in the host cache after the first
// pass) where O-PBR's is generating its particle sets (seconds a step on the CPU). So playback
// takes the APBR choice too: the method that fits with the lower measured time of a playing
// frame whose data is ready, and I-PBR where it fits and that is not known (the paper's rule).
// Pure functions of the caller's figures, so the rule reads in one place.
#include "apbr/renderer/renderer.hpp"      // Method
#include "apbr/renderer/switch_policy.hpp" // ModeRequest, SwitchReason

#include <array>
#include <cstdint>
#include <optional>

namespace apbr::renderer {

/// What one method offers the requested step of a playing frame.
struct PlaybackCandidate {
  /// The step's data is ready for it without work the frame would wait for: I-PBR, every
  /// brick the view reads at its level held in the host cache (or the back end holds the step);
  /// O-PBR, the step's particle sets in the particle cache (or held).
  bool ready = false;
  /// The measured seconds of a playing frame of this method whose data was ready (making the
  /// step's data resident from the caches and drawing it: PlaybackFrameTimes); none before.
  std::optional<double> frameSeconds;
};

struct PlaybackChoiceInput {
  ModeRequest mode = ModeRequest::Auto;
  /// S_D of the step at I-PBR's level of detail, and S_GPU (SwitchPolicy::update's figures).
  std::int64_t dataBytes = 0;
  std::int64_t gpuBytes = 0;
  /// The method of the previous playing frame (none: the first of this playback).
  std::optional<Method> current;
  PlaybackCandidate ipbr;
  PlaybackCandidate opbr;
  /// SwitchPolicySettings::margin and costMargin: the same hysteresis as a paused view's.
  double margin = 0.1;
  double costMargin = 0.2;
};

struct PlaybackChoice {
  Method method = Method::Opbr;
  /// Forced (a forced mode), DoesNotFit (I-PBR's bricks do not fit: O-PBR), Fits (the paper's
  /// rule, or I-PBR's time at most O-PBR's), Faster (O-PBR's time clearly below I-PBR's).
  SwitchReason reason = SwitchReason::DoesNotFit;
};

/// The playing frame's method. Mode Opbr: O-PBR; else I-PBR when its bricks fit (S_D below
/// (1 - margin) S_GPU, or below S_GPU while I-PBR plays: the policy's hysteresis); mode Ipbr:
/// I-PBR there. In mode auto, where both methods' data is ready and both are measured, O-PBR only
/// when its time is below (1 - costMargin) times I-PBR's (while O-PBR plays: until I-PBR's is at
/// most O-PBR's); otherwise I-PBR, whose data is the cheaper to make ready.
PlaybackChoice choosePlaybackMethod(const PlaybackChoiceInput& input);

/// The running seconds of playing frames per method (an exponential mean over about the last
/// 1 / weight frames), so the choice follows a cost that changes with the view or the load.
class PlaybackFrameTimes {
public:
  explicit PlaybackFrameTimes(double weight = 0.25) : weight_(weight) {}
  void record(Method method, double seconds);
  std::optional<double> of(Method method) const { return seconds_[index(method)]; }

private:
  static std::size_t index(Method method) { return method == Method::Opbr ? 0 : 1; }
  double weight_;
  std::array<std::optional<double>, 2> seconds_;
};

} // namespace apbr::renderer
