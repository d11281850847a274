#include "adaptive/playback_method.hpp"

#include <algorithm>

namespace apbr::renderer {

PlaybackChoice choosePlaybackMethod(const PlaybackChoiceInput& in) {
  if (in.mode == ModeRequest::Opbr) return {Method::Opbr, SwitchReason::Forced};
  const bool ipbrPlays = in.current == Method::Ipbr;
  const double limit = ipbrPlays ? double(in.gpuBytes) : (1.0 - in.margin) * double(in.gpuBytes);
  if (!(double(in.dataBytes) < limit)) return {Method::Opbr, SwitchReason::DoesNotFit};
  if (in.mode == ModeRequest::Ipbr) return {Method::Ipbr, SwitchReason::Forced};
  const auto seconds = [](const PlaybackCandidate& c) { return c.ready ? c.frameSeconds : std::nullopt; };
  const std::optional<double> ipbr = seconds(in.ipbr), opbr = seconds(in.opbr);
  if (!ipbr || !opbr) return {Method::Ipbr, SwitchReason::Fits};
  if (in.current == Method::Opbr) {
    if (*ipbr <= *opbr) return {Method::Ipbr, SwitchReason::Fits};
    return {Method::Opbr, SwitchReason::Faster};
  }
  if (*opbr < (1.0 - in.costMargin) * *ipbr) return {Method::Opbr, SwitchReason::Faster};
  return {Method::Ipbr, SwitchReason::Fits};
}

void PlaybackFrameTimes::record(Method method, double seconds) {
  std::optional<double>& mean = seconds_[index(method)];
  seconds = std::max(0.0, seconds);
  mean = mean ? (1.0 - weight_) * *mean + weight_ * seconds : seconds;
}

} // namespace apbr::renderer
