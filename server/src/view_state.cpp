#include "view_state.hpp"

namespace apbr::server {

ViewPhase nextPhase(ViewPhase phase, ViewEvent event) {
  switch (event) {
  case ViewEvent::Change:
    return ViewPhase::Changed;
  case ViewEvent::Submit:
    return phase == ViewPhase::Changed ? ViewPhase::Moving : phase;
  case ViewEvent::Fail:
    return phase == ViewPhase::Refining ? ViewPhase::Moving : phase;
  case ViewEvent::BelowTarget:
    return phase == ViewPhase::Changed ? phase : ViewPhase::Refining;
  case ViewEvent::TargetReached:
    return phase == ViewPhase::Changed ? phase : ViewPhase::Still;
  }
  return phase;
}

bool ViewState::change(const protocol::RequestId& id, std::chrono::steady_clock::time_point now) {
  const bool replaced = phase == ViewPhase::Changed;
  requestId = id;
  on(ViewEvent::Change);
  ++serial;
  changedAt = now;
  return replaced;
}

std::optional<FrameKind> ViewState::nextFrame(bool playing) const {
  if (playing) return FrameKind::Playing;
  if (phase == ViewPhase::Changed) return FrameKind::Moving;
  if (phase == ViewPhase::Refining) return FrameKind::Still;
  return std::nullopt;
}

} // namespace apbr::server
