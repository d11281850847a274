#include "apbr/protocol/messages.hpp"

#include "wire_types.hpp"

#include <stdexcept>
#include <string>

namespace apbr::protocol {

std::string_view wireName(Projection value) { return detail::nameOf(detail::kProjections, value); }
std::string_view wireName(TransferFunctionDomain value) { return detail::nameOf(detail::kDomains, value); }
std::string_view wireName(RenderMode value) { return detail::nameOf(detail::kRenderModes, value); }
std::string_view wireName(RenderMethod value) { return detail::nameOf(detail::kRenderMethods, value); }
std::string_view wireName(RenderBackend value) { return detail::nameOf(detail::kRenderBackends, value); }
std::string_view wireName(Estimator value) { return detail::nameOf(detail::kEstimators, value); }
std::string_view wireName(Codec value) { return detail::nameOf(detail::kCodecs, value); }
std::string_view wireName(FieldType value) { return detail::nameOf(detail::kFieldTypes, value); }
std::string_view wireName(SwitchReason value) { return detail::nameOf(detail::kSwitchReasons, value); }
std::string_view wireName(ScriptStatus value) { return detail::nameOf(detail::kScriptStatuses, value); }

void apply(const Time& update, Playback& state) {
  if (update.step) state.step = *update.step;
  if (update.play) state.play = *update.play;
  if (update.rate) state.rate = *update.rate;
  if (update.loop) state.loop = *update.loop;
}

void apply(const Render& update, RenderSettings& settings) {
  if (update.mode) settings.mode = *update.mode;
  if (update.lr) settings.lr = *update.lr;
  if (update.ensembles) settings.ensembles = *update.ensembles;
  if (update.estimator) settings.estimator = *update.estimator;
  if (update.targetQuality) settings.targetQuality = *update.targetQuality;
  if (update.codec) settings.codec = *update.codec;
  if (update.jpegQualityMoving) settings.jpegQualityMoving = *update.jpegQualityMoving;
  if (update.jpegQualityStill) settings.jpegQualityStill = *update.jpegQualityStill;
  if (update.resolutionScaleMoving) settings.resolutionScaleMoving = *update.resolutionScaleMoving;
}

void Limits::validate() const {
  const auto check = [](const char* name, std::int64_t value, std::int64_t low, std::int64_t high) {
    if (value < low || value > high)
      throw std::invalid_argument(std::string("limits.") + name + ": " + std::to_string(value) + " is outside [" +
                                  std::to_string(low) + ", " + std::to_string(high) + "]");
  };
  // The ranges of README section 11, which the schema's $defs/limits repeats.
  check("max_message_bytes", maxMessageBytes, 1024, std::int64_t{64} << 20);
  check("max_string_length", maxStringLength, 1, 256);
  check("max_transfer_function_points", maxTransferFunctionPoints, 1, 4096);
  check("max_script_commands", maxScriptCommands, 1, 10000);
  check("max_json_depth", maxJsonDepth, 8, 64);
  check("max_unacked_frames", maxUnackedFrames, 1, 64);
  check("max_image_size", maxImageSize, 1, kMaxImageSide);
  check("max_messages_per_second", maxMessagesPerSecond, 1, 1'000'000);
}

} // namespace apbr::protocol
