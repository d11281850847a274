#pragma once
// Where a session's view stands (server/README.md "Frames"): one phase, changed by one
// transition function, and the job in flight. Replaces flags that had to agree.
#include "apbr/protocol/errors.hpp"
#include "apbr/renderer/adaptive.hpp"

#include <chrono>
#include <cstdint>
#include <optional>

namespace apbr::server {

enum class ViewPhase : std::uint8_t {
  Changed,  // a change waits for its moving frame: the next job renders it
  Moving,   // the moving frame is rendering, or none is owed (no view yet, or its frame failed)
  Refining, // unchanged and below the target: still frames follow, each adding ensembles
  Still,    // the target is reached: nothing is rendered until the next change
};

enum class ViewEvent : std::uint8_t {
  Change,        // a message changed the view (or playback stopped on the last step)
  Submit,        // a job went to the renderer
  Fail,          // that job failed
  BelowTarget,   // a result of the current view that owes more refinement
  TargetReached, // a result of the current view at its target
};

/// The one transition function. A change waiting (Changed) is left only by its submission:
/// results and failures of older jobs do not touch it.
ViewPhase nextPhase(ViewPhase phase, ViewEvent event);

/// Moving: the view changed (reduced size, moving quality, few ensembles). Still: the view is
/// unchanged and refining towards the target (full size, still quality). Playing: the next step
/// of a playback (reduced size, moving quality).
enum class FrameKind : std::uint8_t { Moving, Still, Playing };

/// What the job in flight was asked to show, for its result.
struct InFlight {
  FrameKind kind = FrameKind::Moving;
  protocol::RequestId requestId;
  std::uint64_t viewSerial = 0;
  std::int64_t step = 0;
  bool reduced = false;
  renderer::ModeRequest mode = renderer::ModeRequest::Auto;
  std::chrono::steady_clock::time_point changedAt;
  std::optional<std::int64_t> scriptCommand;
  int fullWidth = 0; // the session's size when it was submitted: a resize makes it stale
  int fullHeight = 0;
};

struct ViewState {
  ViewPhase phase = ViewPhase::Moving;
  /// At most one job per session: the renderer's queue stays bounded.
  std::optional<InFlight> inFlight;
  protocol::RequestId requestId; // the newest message that changed the view
  std::uint64_t serial = 0;      // +1 per view change
  std::uint64_t shownSerial = 0; // the newest view a sent frame shows
  std::chrono::steady_clock::time_point changedAt;

  void on(ViewEvent event) { phase = nextPhase(phase, event); }
  /// A view change by message `id`: true when it replaced a change not yet rendered (dropped).
  bool change(const protocol::RequestId& id, std::chrono::steady_clock::time_point now);
  /// The frame to render next: playing, else what the phase owes; nothing when none is owed.
  std::optional<FrameKind> nextFrame(bool playing) const;
  /// Nothing rendering and nothing owed: a message that changes nothing needs no frame.
  bool settled() const { return !inFlight && (phase == ViewPhase::Moving || phase == ViewPhase::Still); }
};

} // namespace apbr::server
