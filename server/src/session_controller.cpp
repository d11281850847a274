#include "session_controller.hpp"

#include "apbr/bridge/errors.hpp"
#include "apbr/bridge/translate.hpp"
#include "apbr/protocol/client_text.hpp"
#include "apbr/protocol/json_codec.hpp"
#include "apbr/renderer/presets.hpp"
#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <cmath>
#include <spdlog/spdlog.h>
#include <variant>

namespace apbr::server {

namespace {

protocol::ProtocolError error(protocol::ErrorCode code, const std::string& message, const protocol::RequestId& id) {
  return protocol::ProtocolError(code, message, id);
}

} // namespace

SessionController::SessionController(SharedState& state, SessionTransport& transport, std::uint64_t id,
                                     std::string address)
    : state_(state), transport_(transport), id_(id), address_(std::move(address)) {
  // The configured defaults; a render message may change them for the session.
  render_.jpegQualityMoving = state_.config().jpegQualityMoving;
  render_.jpegQualityStill = state_.config().jpegQualityStill;
  render_.resolutionScaleMoving = state_.config().resolutionScaleMoving;
}

SessionController::~SessionController() {
  if (!budget_) return;
  state_.release(id_, *budget_);
  spdlog::info("session {} ended: {} frames sent, {} dropped", id_, framesSent_, framesDropped_);
}

void SessionController::handle(const std::string& text) {
  protocol::RequestId id;
  if (budget_) state_.sessionActive(id_);
  try {
    auto message = protocol::parseClientMessage(text, state_.limits());
    id = message.id;
    if (script_ && takesOver(message.payload)) finishScript(protocol::ScriptStatus::Cancelled);
    std::visit([&](auto& payload) { dispatch(id, payload); }, message.payload);
  } catch (...) {
    const auto reply = bridge::toProtocolError(std::current_exception(), id);
    replyError(reply.code(), reply.what(), reply.requestId());
  }
}

void SessionController::replyError(protocol::ErrorCode code, const std::string& message,
                                   const protocol::RequestId& id) {
  if (const auto refusal = refusalOf(code)) state_.metrics().refuse(*refusal);
  sendError(code, message, id);
}

void SessionController::sendError(protocol::ErrorCode code, const std::string& message, const protocol::RequestId& id,
                                  std::optional<bool> fatal) {
  auto reply = protocol::errorMessage(protocol::ProtocolError(code, message, id));
  auto& error = std::get<protocol::ErrorReply>(reply.payload);
  if (fatal) error.fatal = *fatal;
  // Messages quote client text escaped already; this is the last guard of the log line.
  spdlog::warn("session {}: error {}{}: {}", id_, protocol::wireName(code), error.fatal ? " (fatal)" : "",
               protocol::printable(message, static_cast<std::size_t>(protocol::kMaxTextLength)));
  state_.metrics().errors.fetch_add(1);
  transport_.send(false, protocol::serialize(reply));
  if (error.fatal) transport_.closeAfterWrites(code);
}

void SessionController::sendMessage(const protocol::RequestId& id, protocol::ServerPayload payload) {
  transport_.send(false, protocol::serialize(protocol::ServerMessage{id, std::move(payload)}));
}

void SessionController::requireHello(const protocol::RequestId& id, std::string_view type) const {
  if (!budget_) throw error(protocol::ErrorCode::HelloRequired, std::string(type) + ": send hello first", id);
}

void SessionController::requireOpen(const protocol::RequestId& id, std::string_view type) const {
  requireHello(id, type);
  if (!dataset_) throw error(protocol::ErrorCode::NotOpen, std::string(type) + ": open a dataset first", id);
}

std::size_t SessionController::fieldIndex(const protocol::RequestId& id, std::string_view type,
                                          const std::string& field) const {
  const auto& fields = dataset_->store.info().fields;
  std::string known;
  for (std::size_t i = 0; i < fields.size(); ++i) {
    if (fields[i].name == field) return i;
    known += (i ? ", " : "") + fields[i].name;
  }
  // The dataset as the client named it in open, not the store's own name.
  throw error(protocol::ErrorCode::BadValue,
              std::string(type) + ".field: no field " + protocol::quoted(field) + " in dataset " +
                  protocol::quoted(datasetName_) + " (fields: " + known + ")",
              id);
}

bool SessionController::setViewport(const protocol::Viewport& viewport, double devicePixelRatio,
                                    const protocol::RequestId& id, std::string_view type) {
  double w = std::round(double(viewport.width) * devicePixelRatio);
  double h = std::round(double(viewport.height) * devicePixelRatio);
  if (w < 1.0 || h < 1.0)
    throw error(protocol::ErrorCode::OutOfRange,
                std::string(type) + ".device_pixel_ratio: the viewport " + std::to_string(viewport.width) + "x" +
                    std::to_string(viewport.height) + " at this ratio rounds to 0 pixels",
                id);
  const double largest = double(state_.limits().maxImageSize);
  const double scale = std::min(1.0, largest / std::max(w, h)); // aspect kept (README 5.1)
  const int width = std::max(1, int(std::lround(w * scale)));
  const int height = std::max(1, int(std::lround(h * scale)));
  const bool changed = width != width_ || height != height_;
  if (changed) frameRefusalSent_ = false; // a new size is a new question for the budget
  width_ = width;
  height_ = height;
  return changed;
}

std::int64_t SessionController::largestImagePixels() const {
  // The budget's figure (the render worker refuses a larger frame with it), and never more
  // than the server's own bound on a side allows.
  const std::int64_t side = state_.limits().maxImageSize;
  return std::min(bridge::largestImagePixels(budget_.value_or(0), state_.render().backEnd()), side * side);
}

void SessionController::dispatch(const protocol::RequestId& id, const protocol::Hello& hello) {
  if (budget_) throw error(protocol::ErrorCode::DuplicateHello, "hello: the session has already started", id);
  // README 4: the viewport is checked before admission, so a refused hello holds no budget.
  setViewport(hello.viewport, hello.devicePixelRatio, id, "hello");
  const auto budget = state_.admit(id_, address_);
  if (!budget) throw error(protocol::ErrorCode::ServerFull, "hello: the server is full, try again later", id);
  budget_ = *budget;
  spdlog::info("session {} started: client {}, {}x{} pixels, budget {} MiB", id_, protocol::quoted(hello.client),
               width_, height_, *budget_ >> 20);
  protocol::Welcome welcome;
  welcome.server = "apbr-server " APBR_VERSION;
  welcome.session = std::to_string(id_);
  welcome.budgetBytes = *budget_;
  welcome.limits = state_.limits();
  welcome.transferFunctionPresets = renderer::transferFunctionPresetNames();
  welcome.idleTimeoutSeconds = state_.config().idleTimeoutSeconds;
  if (state_.render().backEnd()) welcome.maxImagePixels = largestImagePixels(); // README 6.1
  sendMessage(id, welcome);
  sendMessage(id, state_.catalog().datasets());
}

void SessionController::dispatch(const protocol::RequestId& id, const protocol::Open& open) {
  requireHello(id, "open");
  const auto path = state_.catalog().datasetPath(open.dataset);
  if (!path)
    throw error(protocol::ErrorCode::UnknownDataset, "open.dataset: no dataset named " + protocol::quoted(open.dataset),
                id);
  // Opening reads only the store's metadata and meshes: small, so it stays on this thread.
  auto dataset = state_.openDatasets().open(*path);
  const auto& info = dataset->store.info();
  glm::dvec3 lo, hi;
  info.grid.worldBounds(lo, hi);
  camera_ = renderer::frameBox(lo, hi, double(width_) / double(height_));
  layers_.clear();
  const double dtRef = info.grid.smallestWorldSpacing();
  for (std::size_t f = 0; f < info.fields.size(); ++f)
    layers_.push_back({f, renderer::defaultTransferFunction(info.fields[f].valueMin, info.fields[f].valueMax, dtRef)});
  time_ = {};
  playback_.reset();
  transport_.cancelTimer(SessionTimer::Playback);
  lastStats_.reset();
  budgetErrorSent_ = false;
  dataset_ = std::move(dataset);
  datasetName_ = open.dataset;
  protocol::Opened opened;
  opened.dataset = open.dataset;
  opened.camera = bridge::toProtocol(camera_);
  opened.time = time_;
  for (const auto& layer : layers_)
    opened.transferFunctions.push_back(bridge::toProtocol(info.fields[layer.field].name, layer.tf));
  opened.render = render_;
  opened.maxImagePixels = largestImagePixels(); // README 6.3: the back end may be known now
  sendMessage(id, opened);
  // README 4 step 3: one histogram per field at the current step, for the TF editors.
  for (std::size_t f = 0; f < info.fields.size(); ++f) sendHistogram(id, f, time_.step, kDefaultHistogramBins);
  requestFrame(id);
}

void SessionController::dispatch(const protocol::RequestId& id, const protocol::Camera& camera) {
  requireOpen(id, "camera");
  auto converted = bridge::toRenderer(camera);
  const bool same = bridge::toProtocol(converted) == bridge::toProtocol(camera_);
  camera_ = converted;
  same && !script_ ? unchangedRequest() : requestFrame(id);
}

void SessionController::dispatch(const protocol::RequestId& id, const protocol::Time& time) {
  requireOpen(id, "time");
  const auto steps = dataset_->store.info().stepCount();
  if (time.step && *time.step >= steps)
    throw error(
        protocol::ErrorCode::OutOfRange,
        "time.step: " + std::to_string(*time.step) + " is past the last step (" + std::to_string(steps - 1) + ")", id);
  const protocol::Playback before = time_;
  protocol::apply(time, time_);
  if (time_.play && (!before.play || time.step || time_.rate != before.rate || time_.loop != before.loop)) startClock();
  if (!time_.play) {
    playback_.pause();
    transport_.cancelTimer(SessionTimer::Playback);
  }
  time_ == before && !script_ ? unchangedRequest() : requestFrame(id);
}

void SessionController::dispatch(const protocol::RequestId& id, const protocol::TransferFunction& tf) {
  requireOpen(id, "transfer_function");
  const auto& info = dataset_->store.info();
  const std::size_t field = fieldIndex(id, "transfer_function", tf.field);
  if (const auto* preset = std::get_if<protocol::TransferFunctionPreset>(&tf.definition)) {
    // Answered here, naming the presets, and with the name escaped (README 5.6).
    const auto names = renderer::transferFunctionPresetNames();
    if (std::find(names.begin(), names.end(), preset->name) == names.end()) {
      std::string known;
      for (const auto& name : names) known += (known.empty() ? "" : ", ") + name;
      throw error(protocol::ErrorCode::BadValue,
                  "transfer_function.preset: no preset named " + protocol::quoted(preset->name) + " (presets: " +
                      known + ")",
                  id);
    }
  }
  auto converted = bridge::toRenderer(tf, info.fields[field], info.grid.smallestWorldSpacing());
  for (auto& layer : layers_)
    if (layer.field == field) layer.tf = converted;
  requestFrame(id);
}

void SessionController::dispatch(const protocol::RequestId& id, const protocol::Render& render) {
  requireHello(id, "render");
  const protocol::RenderSettings before = render_;
  protocol::apply(render, render_);
  if (render_.mode != before.mode) budgetErrorSent_ = false;
  if (render_ == before && !script_) return unchangedRequest();
  ++sceneRevision_; // the estimator or the codec settings: the refinement starts again
  if (dataset_) requestFrame(id);
}

void SessionController::dispatch(const protocol::RequestId& id, const protocol::Resize& resize) {
  requireHello(id, "resize");
  const bool changed = setViewport(resize.viewport, resize.devicePixelRatio, id, "resize");
  if (!dataset_) return;
  !changed && !script_ ? unchangedRequest() : requestFrame(id);
}

void SessionController::dispatch(const protocol::RequestId& id, const protocol::Ack& ack) {
  requireHello(id, "ack");
  if (ack.frame > framesSent_)
    throw error(protocol::ErrorCode::OutOfRange,
                "ack.frame: frame " + std::to_string(ack.frame) + " was never sent (last " +
                    std::to_string(framesSent_) + ")",
                id);
  lastAcked_ = std::max(lastAcked_, ack.frame);
  submitIfReady();
}

void SessionController::dispatch(const protocol::RequestId& id, const protocol::Script& script) {
  requireHello(id, "script");
  script_.emplace();
  script_->id = id;
  script_->commands = script.commands;
  runScript();
}

void SessionController::dispatch(const protocol::RequestId& id, const protocol::StatsRequest&) {
  requireHello(id, "stats_request");
  sendStats(id);
}

void SessionController::dispatch(const protocol::RequestId& id, const protocol::HistogramRequest& request) {
  requireOpen(id, "histogram_request");
  const auto& info = dataset_->store.info();
  const std::size_t field = fieldIndex(id, "histogram_request", request.field);
  const std::int64_t step = request.step.value_or(time_.step);
  if (step >= info.stepCount())
    throw error(protocol::ErrorCode::OutOfRange,
                "histogram_request.step: " + std::to_string(step) + " is past the last step (" +
                    std::to_string(info.stepCount() - 1) + ")",
                id);
  sendHistogram(id, field, step, static_cast<int>(request.bins));
}

void SessionController::dispatch(const protocol::RequestId& id, const protocol::Ping&) {
  requireHello(id, "ping");
  sendMessage(id, protocol::Pong{});
}

} // namespace apbr::server
