// Everything that includes Boost.Beast, in one translation unit because Beast compiles slowly.
// The shape is the Beast examples' (advanced_server, chat-multi): listener -> http_session ->
// websocket_session, with shared_state; each connection on its own strand; do_read/on_read pairs;
// one write in flight with a bounded queue behind it.
#include "apbr/server/server.hpp"

#include "render_worker.hpp"

#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/json_codec.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/presets.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <boost/asio/dispatch.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/strand.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket.hpp>
#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <deque>
#include <fstream>
#include <map>
#include <mutex>
#include <sstream>
#include <thread>

namespace apbr::server {

namespace beast = boost::beast;
namespace http = beast::http;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;

namespace {

// Written bounds (STYLE.md habit 8).
constexpr auto kHttpTimeout = std::chrono::seconds(30);         // one request read or response write
constexpr std::uint64_t kMaxRequestBodyBytes = 64 * 1024;       // the API takes no bodies
constexpr std::uintmax_t kMaxStaticFileBytes = 64u << 20;       // the web client's largest bundle is far below
// A session stops reading while this many messages wait to be written (back-pressure on a client
// that sends faster than it reads); one message causes at most 2 replies.
constexpr std::size_t kReadPauseQueueLength = 16;
// The queue's bound: the read pause, plus the frames flow control allows (max_unacked_frames is
// at most 64) with a stats message each. A client this far behind is disconnected.
constexpr std::size_t kMaxQueuedMessages = kReadPauseQueueLength + 2 + 2 * 64;
constexpr auto kStatsInterval = std::chrono::milliseconds(250); // stats at most 4 a second
constexpr std::int64_t kBrickCacheBytes = std::int64_t{256} << 20; // host RAM per opened dataset
// The frame background: the premultiplied image is composited over it before JPEG encoding.
constexpr double kBackground[3] = {0.08, 0.08, 0.1};

/// Benign codes (the peer went away, the server is stopping) are not worth a log line above debug.
void fail(beast::error_code ec, const char* what) {
  if (ec == net::error::operation_aborted || ec == websocket::error::closed || ec == http::error::end_of_stream ||
      ec == net::error::eof || ec == net::error::connection_reset || ec == net::error::broken_pipe) {
    spdlog::debug("{}: {}", what, ec.message());
    return;
  }
  spdlog::warn("{}: {}", what, ec.message());
}

protocol::FieldType fieldType(renderer::ScalarType type) {
  switch (type) {
  case renderer::ScalarType::UInt8: return protocol::FieldType::UInt8;
  case renderer::ScalarType::UInt16: return protocol::FieldType::UInt16;
  case renderer::ScalarType::Int16: return protocol::FieldType::Int16;
  case renderer::ScalarType::Float32: return protocol::FieldType::Float32;
  }
  return protocol::FieldType::Float32;
}

protocol::DatasetDescription describe(const std::string& name, const renderer::DatasetInfo& info) {
  protocol::DatasetDescription d;
  d.name = name;
  d.description = info.description;
  d.dims = {info.grid.dims[0], info.grid.dims[1], info.grid.dims[2]};
  d.spacing = {info.grid.spacing.x, info.grid.spacing.y, info.grid.spacing.z};
  glm::dvec3 lo, hi;
  info.grid.worldBounds(lo, hi);
  d.boundsMin = {lo.x, lo.y, lo.z};
  d.boundsMax = {hi.x, hi.y, hi.z};
  for (const auto& field : info.fields)
    d.fields.push_back({field.name, fieldType(field.type), std::array<double, 2>{field.valueMin, field.valueMax}, field.units});
  d.steps = info.stepCount();
  d.timeValues = info.timeValues;
  for (const auto& mesh : info.meshes) d.meshes.push_back({mesh.name, {mesh.colour.r, mesh.colour.g, mesh.colour.b}, mesh.opacity});
  return d;
}

protocol::TransferFunction toProtocol(const std::string& field, const renderer::TransferFunction& tf) {
  protocol::TransferFunctionPoints points;
  points.dtRef = tf.dtRef();
  points.domain = protocol::TransferFunctionDomain::Data;
  for (const auto& p : tf.colourPoints()) points.colour.push_back({p.value, {p.colour.r, p.colour.g, p.colour.b}});
  for (const auto& p : tf.opacityPoints()) points.opacity.push_back({p.value, p.alpha});
  return {field, points};
}

renderer::TransferFunction fromProtocol(const protocol::TransferFunction& message, const renderer::FieldInfo& field,
                                        double defaultDtRef) {
  nlohmann::json j;
  if (const auto* preset = std::get_if<protocol::TransferFunctionPreset>(&message.definition)) {
    const auto text = renderer::transferFunctionPresetJson(preset->name);
    if (!text) throw renderer::RequestError("transfer_function.preset: no preset named '" + preset->name + "'");
    j = nlohmann::json::parse(*text);
  } else {
    const auto& points = std::get<protocol::TransferFunctionPoints>(message.definition);
    if (points.dtRef) j["dt_ref"] = *points.dtRef;
    j["domain"] = std::string(protocol::wireName(points.domain));
    j["colour"] = nlohmann::json::array();
    for (const auto& p : points.colour) j["colour"].push_back({p.value, p.colour[0], p.colour[1], p.colour[2]});
    j["opacity"] = nlohmann::json::array();
    for (const auto& p : points.opacity) j["opacity"].push_back({p.value, p.alpha});
  }
  return renderer::transferFunctionFromJson(j, field.valueMin, field.valueMax, defaultDtRef);
}

renderer::Camera fromProtocol(const protocol::Camera& c) {
  renderer::Camera camera;
  camera.eye = {c.eye[0], c.eye[1], c.eye[2]};
  camera.target = {c.target[0], c.target[1], c.target[2]};
  camera.up = {c.up[0], c.up[1], c.up[2]};
  camera.projection = c.projection == protocol::Projection::Orthographic ? renderer::Projection::Orthographic
                                                                          : renderer::Projection::Perspective;
  camera.fovYDegrees = c.fovYDegrees;
  camera.orthoHeight = c.orthoHeight;
  camera.nearPlane = c.nearPlane;
  camera.farPlane = c.farPlane;
  camera.validate(); // RequestError -> bad_value (README 5.4)
  return camera;
}

protocol::Camera toProtocol(const renderer::Camera& c) {
  protocol::Camera camera;
  camera.eye = {c.eye.x, c.eye.y, c.eye.z};
  camera.target = {c.target.x, c.target.y, c.target.z};
  camera.up = {c.up.x, c.up.y, c.up.z};
  camera.projection = c.projection == renderer::Projection::Orthographic ? protocol::Projection::Orthographic
                                                                          : protocol::Projection::Perspective;
  camera.fovYDegrees = c.fovYDegrees;
  camera.orthoHeight = c.orthoHeight;
  camera.nearPlane = c.nearPlane;
  camera.farPlane = c.farPlane;
  return camera;
}

std::string mimeType(const std::filesystem::path& path) {
  static const std::map<std::string, std::string> types{
      {".html", "text/html; charset=utf-8"}, {".htm", "text/html; charset=utf-8"},
      {".css", "text/css; charset=utf-8"},   {".js", "text/javascript; charset=utf-8"},
      {".mjs", "text/javascript; charset=utf-8"}, {".json", "application/json"},
      {".map", "application/json"},          {".svg", "image/svg+xml"},
      {".png", "image/png"},                 {".jpg", "image/jpeg"},
      {".jpeg", "image/jpeg"},               {".ico", "image/vnd.microsoft.icon"},
      {".wasm", "application/wasm"},         {".txt", "text/plain; charset=utf-8"},
      {".woff2", "font/woff2"},              {".webmanifest", "application/manifest+json"}};
  auto ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return char(std::tolower(c)); });
  const auto it = types.find(ext);
  return it == types.end() ? "application/octet-stream" : it->second;
}

/// Percent-decodes a URL path; nothing when an escape is malformed or decodes to NUL.
std::optional<std::string> percentDecode(std::string_view in) {
  std::string out;
  for (std::size_t i = 0; i < in.size(); ++i) {
    if (in[i] != '%') {
      out += in[i];
      continue;
    }
    if (i + 2 >= in.size() || !std::isxdigit((unsigned char)in[i + 1]) || !std::isxdigit((unsigned char)in[i + 2]))
      return std::nullopt;
    const char c = char(std::stoi(std::string(in.substr(i + 1, 2)), nullptr, 16));
    if (c == '\0') return std::nullopt;
    out += c;
    i += 2;
  }
  return out;
}

bool isUnder(const std::filesystem::path& path, const std::filesystem::path& root) {
  auto p = path.begin();
  for (auto r = root.begin(); r != root.end(); ++r, ++p)
    if (p == path.end() || *p != *r) return false;
  return true;
}

struct Metrics {
  std::atomic<std::int64_t> framesSent{0};
  std::atomic<std::int64_t> bytesSent{0};
  std::atomic<std::int64_t> errors{0};
  std::mutex renderMutex;
  double renderSecondsSum = 0.0;
  std::int64_t renderCount = 0;
};

class WebSocketSession;

/// What every connection shares: the configuration, the datasets, the render worker, the
/// counters and admission control.
class SharedState {
public:
  SharedState(const ServerConfig& config, RenderWorker& worker) : config_(config), worker_(worker) {
    limits_.maxMessageBytes = config.maxMessageBytes;
    limits_.maxUnackedFrames = config.maxUnackedFrames;
    limits_.validate();
    staticRoot_ = config.staticRoot.empty() ? std::filesystem::path(APBR_DEFAULT_STATIC_ROOT) : config.staticRoot;
    std::error_code ec;
    const auto canonical = std::filesystem::canonical(staticRoot_, ec);
    if (ec) spdlog::warn("static_root '{}' does not exist: only the API is served", staticRoot_.string());
    else staticRoot_ = canonical;
    scanDatasets();
  }

  const ServerConfig& config() const { return config_; }
  const protocol::Limits& limits() const { return limits_; }
  const std::filesystem::path& staticRoot() const { return staticRoot_; }
  RenderWorker& worker() { return worker_; }
  Metrics& metrics() { return metrics_; }
  const protocol::DatasetList& datasets() const { return datasets_; }
  const std::filesystem::path* datasetPath(const std::string& name) const {
    const auto it = datasetPaths_.find(name);
    return it == datasetPaths_.end() ? nullptr : &it->second;
  }
  std::uint64_t nextSessionId() { return ++lastSessionId_; }

  /// The session's GPU budget, or nothing when it cannot be admitted (README 4, server_full).
  std::optional<std::int64_t> admit(std::uint64_t session) {
    std::lock_guard lock(mutex_);
    const std::int64_t total = config_.gpuBudgetMb << 20;
    const std::int64_t budget = std::min(config_.sessionBudgetMb << 20, total - reserved_);
    if (sessions_ >= config_.maxSessions || budget <= 0 || !worker_.addSession(session, budget)) return std::nullopt;
    reserved_ += budget;
    ++sessions_;
    return budget;
  }
  void release(std::uint64_t session, std::int64_t budget) {
    worker_.removeSession(session);
    std::lock_guard lock(mutex_);
    reserved_ -= budget;
    --sessions_;
  }
  int sessions() const {
    std::lock_guard lock(mutex_);
    return sessions_;
  }

  std::string metricsText() {
    std::ostringstream out;
    out << "# HELP apbr_sessions Admitted WebSocket sessions.\n# TYPE apbr_sessions gauge\napbr_sessions " << sessions()
        << "\n# HELP apbr_frames_sent_total Frames sent to clients.\n# TYPE apbr_frames_sent_total counter\n"
        << "apbr_frames_sent_total " << metrics_.framesSent.load()
        << "\n# HELP apbr_bytes_sent_total Bytes of frame messages sent.\n# TYPE apbr_bytes_sent_total counter\n"
        << "apbr_bytes_sent_total " << metrics_.bytesSent.load()
        << "\n# HELP apbr_errors_total Error replies sent.\n# TYPE apbr_errors_total counter\n"
        << "apbr_errors_total " << metrics_.errors.load() << "\n";
    {
      std::lock_guard lock(metrics_.renderMutex);
      out << "# HELP apbr_render_seconds Render time per frame.\n# TYPE apbr_render_seconds summary\n"
          << "apbr_render_seconds_sum " << metrics_.renderSecondsSum << "\napbr_render_seconds_count "
          << metrics_.renderCount << "\n";
    }
    out << "# HELP apbr_gpu_budget_used_bytes GPU memory charged over all sessions.\n"
        << "# TYPE apbr_gpu_budget_used_bytes gauge\napbr_gpu_budget_used_bytes " << worker_.usedBytes() << "\n"
        << "# HELP apbr_gpu_budget_bytes The server's total GPU budget.\n# TYPE apbr_gpu_budget_bytes gauge\n"
        << "apbr_gpu_budget_bytes " << worker_.limitBytes() << "\n";
    return out.str();
  }

private:
  void scanDatasets() {
    for (const auto& root : config_.dataRoots) {
      std::error_code ec;
      std::filesystem::directory_iterator it(root, ec), end;
      if (ec) {
        spdlog::warn("data root '{}': {}", root.string(), ec.message());
        continue;
      }
      for (; it != end; it.increment(ec)) {
        if (ec) break;
        const auto& path = it->path();
        const auto folder = path.filename().string();
        // A store being written lives under NAME.partial-XXXX until it is committed.
        if (!it->is_directory(ec) || folder.find(".partial-") != std::string::npos) continue;
        std::string name = folder;
        if (name.size() > 5 && name.ends_with(".zarr")) name.resize(name.size() - 5);
        if (datasetPaths_.count(name)) {
          spdlog::warn("dataset '{}' at {} hides nothing: an earlier root has it", name, path.string());
          continue;
        }
        if (datasets_.list.size() >= static_cast<std::size_t>(protocol::kMaxDatasets)) {
          spdlog::warn("more than {} datasets: the rest are not served", protocol::kMaxDatasets);
          return;
        }
        try {
          const renderer::ZarrStore store(path);
          datasets_.list.push_back(describe(name, store.info()));
          datasetPaths_[name] = path;
          spdlog::info("dataset '{}': {}", name, path.string());
        } catch (const std::exception& e) {
          spdlog::debug("{} is not a dataset store: {}", path.string(), e.what());
        }
      }
    }
  }

  const ServerConfig config_;
  RenderWorker& worker_;
  protocol::Limits limits_;
  std::filesystem::path staticRoot_;
  protocol::DatasetList datasets_;
  std::map<std::string, std::filesystem::path> datasetPaths_;
  Metrics metrics_;
  std::atomic<std::uint64_t> lastSessionId_{0};
  mutable std::mutex mutex_;
  int sessions_ = 0;
  std::int64_t reserved_ = 0; // sum of the admitted sessions' budgets
};

// ---------------------------------------------------------------------------------------------

class WebSocketSession : public std::enable_shared_from_this<WebSocketSession> {
public:
  WebSocketSession(tcp::socket&& socket, std::shared_ptr<SharedState> state)
      : ws_(std::move(socket)), state_(std::move(state)), idle_(ws_.get_executor()), id_(state_->nextSessionId()) {
    // The configured codec defaults; a render message may change them for the session.
    render_.jpegQualityMoving = state_->config().jpegQualityMoving;
    render_.jpegQualityStill = state_->config().jpegQualityStill;
  }

  ~WebSocketSession() {
    if (budget_) {
      state_->release(id_, *budget_);
      spdlog::info("session {} ended: {} frames sent", id_, framesSent_);
    }
  }

  void run(http::request<http::string_body> request) {
    // Beast's suggested server timeouts (30 s handshake, pings on an idle connection so that a
    // dead peer is found); the session's own idle timeout is the timer below.
    ws_.set_option(websocket::stream_base::timeout::suggested(beast::role_type::server));
    ws_.set_option(websocket::stream_base::decorator(
        [](websocket::response_type& res) { res.set(http::field::server, "apbr-server " APBR_VERSION); }));
    // Twice the protocol limit, so that an oversized message still reaches the parser and gets
    // its too_large reply; beyond this Beast closes the connection.
    ws_.read_message_max(static_cast<std::uint64_t>(state_->limits().maxMessageBytes) * 2);
    ws_.async_accept(request, beast::bind_front_handler(&WebSocketSession::onAccept, shared_from_this()));
  }

private:
  struct Outgoing {
    bool binary = false;
    std::string bytes;
  };

  void onAccept(beast::error_code ec) {
    if (ec) return fail(ec, "websocket accept");
    armIdleTimer();
    doRead();
  }

  void doRead() {
    ws_.async_read(buffer_, beast::bind_front_handler(&WebSocketSession::onRead, shared_from_this()));
  }

  void onRead(beast::error_code ec, std::size_t) {
    if (ec) {
      idle_.cancel();
      return fail(ec, "websocket read");
    }
    if (!ws_.got_text()) {
      // README 1: a client never sends binary frames.
      buffer_.consume(buffer_.size());
      closing_ = true;
      idle_.cancel();
      ws_.async_close(websocket::close_code::unknown_data,
                      [self = shared_from_this()](beast::error_code e) { if (e) fail(e, "websocket close"); });
      return;
    }
    std::string text = beast::buffers_to_string(buffer_.data());
    buffer_.consume(buffer_.size());
    if (!closing_ && admitMessage()) {
      armIdleTimer();
      try {
        handle(text);
      } catch (const std::exception& e) {
        // handle() turns every error into a reply; this is the last guard of the handler.
        spdlog::error("session {}: {}", id_, e.what());
      }
    }
    if (queue_.size() >= kReadPauseQueueLength) {
      readPaused_ = true; // onWrite resumes once the queue has drained below the mark
      return;
    }
    doRead();
  }

  /// README 8: at most max_messages_per_second in any one-second window; the excess is dropped
  /// with a rate_limited error, at most one such error a second.
  bool admitMessage() {
    const auto now = std::chrono::steady_clock::now();
    while (!recentMessages_.empty() && now - recentMessages_.front() >= std::chrono::seconds(1))
      recentMessages_.pop_front();
    if (recentMessages_.size() < static_cast<std::size_t>(state_->limits().maxMessagesPerSecond)) {
      recentMessages_.push_back(now);
      return true;
    }
    if (!lastRateLimitError_ || now - *lastRateLimitError_ >= std::chrono::seconds(1)) {
      lastRateLimitError_ = now;
      replyError(protocol::ErrorCode::RateLimited,
                 "message: over " + std::to_string(state_->limits().maxMessagesPerSecond) + " messages a second, dropped", {});
    }
    return false;
  }

  void armIdleTimer() {
    idle_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
        std::chrono::duration<double>(state_->config().idleTimeoutSeconds)));
    idle_.async_wait([weak = weak_from_this()](beast::error_code ec) {
      auto self = weak.lock();
      if (ec || !self || self->closing_) return;
      self->replyError(protocol::ErrorCode::IdleTimeout, "no message for " +
                                                             std::to_string(self->state_->config().idleTimeoutSeconds) + " s", {});
    });
  }

  void send(Outgoing message) {
    if (closing_ && !closeAfterWrite_) return;
    if (queue_.size() >= kMaxQueuedMessages) {
      spdlog::warn("session {}: {} messages queued, the client does not read: closing", id_, queue_.size());
      closing_ = true;
      beast::get_lowest_layer(ws_).close();
      return;
    }
    queue_.push_back(std::move(message));
    if (queue_.size() == 1) doWrite();
  }

  void doWrite() {
    ws_.binary(queue_.front().binary);
    ws_.async_write(net::buffer(queue_.front().bytes),
                    beast::bind_front_handler(&WebSocketSession::onWrite, shared_from_this()));
  }

  void onWrite(beast::error_code ec, std::size_t) {
    if (ec) return fail(ec, "websocket write");
    queue_.pop_front();
    if (readPaused_ && queue_.size() < kReadPauseQueueLength) {
      readPaused_ = false;
      doRead();
    }
    if (!queue_.empty()) return doWrite();
    if (closeAfterWrite_) {
      closeAfterWrite_ = false;
      ws_.async_close(websocket::close_code::normal,
                      [self = shared_from_this()](beast::error_code e) { if (e) fail(e, "websocket close"); });
    }
  }

  void sendMessage(const protocol::RequestId& id, protocol::ServerPayload payload) {
    send({false, protocol::serialize(protocol::ServerMessage{id, std::move(payload)})});
  }

  void replyError(protocol::ErrorCode code, const std::string& message, const protocol::RequestId& id) {
    const auto reply = protocol::errorMessage(protocol::ProtocolError(code, message, id));
    const bool fatal = std::get<protocol::ErrorReply>(reply.payload).fatal;
    spdlog::warn("session {}: error {}: {}", id_, protocol::wireName(code), message);
    state_->metrics().errors.fetch_add(1);
    send({false, protocol::serialize(reply)});
    if (fatal) {
      closing_ = true;
      closeAfterWrite_ = true;
      idle_.cancel();
    }
  }

  void handle(const std::string& text) {
    protocol::RequestId id;
    try {
      auto message = protocol::parseClientMessage(text, state_->limits());
      id = message.id;
      std::visit([&](auto& payload) { dispatch(id, payload); }, message.payload);
    } catch (const protocol::ProtocolError& e) {
      replyError(e.code(), e.what(), e.requestId() ? e.requestId() : id);
    } catch (const renderer::DataError& e) {
      replyError(protocol::ErrorCode::DataError, e.what(), id);
    } catch (const renderer::RequestError& e) {
      replyError(protocol::ErrorCode::BadValue, e.what(), id);
    } catch (const std::exception& e) {
      replyError(protocol::ErrorCode::Internal, e.what(), id);
    }
  }

  static protocol::ProtocolError error(protocol::ErrorCode code, const std::string& message, const protocol::RequestId& id) {
    return protocol::ProtocolError(code, message, id);
  }

  void requireHello(const protocol::RequestId& id, std::string_view type) {
    if (!budget_) throw error(protocol::ErrorCode::HelloRequired, std::string(type) + ": send hello first", id);
  }
  void requireOpen(const protocol::RequestId& id, std::string_view type) {
    requireHello(id, type);
    if (!dataset_) throw error(protocol::ErrorCode::NotOpen, std::string(type) + ": open a dataset first", id);
  }

  void setViewport(const protocol::Viewport& viewport, double devicePixelRatio) {
    double w = std::round(double(viewport.width) * devicePixelRatio);
    double h = std::round(double(viewport.height) * devicePixelRatio);
    const double largest = double(state_->limits().maxImageSize);
    const double scale = std::min(1.0, largest / std::max(w, h)); // aspect kept (README 5.1)
    width_ = std::max(1, int(std::lround(w * scale)));
    height_ = std::max(1, int(std::lround(h * scale)));
  }

  void dispatch(const protocol::RequestId& id, const protocol::Hello& hello) {
    if (budget_) throw error(protocol::ErrorCode::DuplicateHello, "hello: the session has already started", id);
    const auto budget = state_->admit(id_);
    if (!budget) throw error(protocol::ErrorCode::ServerFull, "hello: the server is full, try again later", id);
    budget_ = *budget;
    setViewport(hello.viewport, hello.devicePixelRatio);
    spdlog::info("session {} started: client '{}', {}x{} pixels, budget {} MiB", id_, hello.client, width_, height_,
                 *budget_ >> 20);
    protocol::Welcome welcome;
    welcome.server = "apbr-server " APBR_VERSION;
    welcome.session = std::to_string(id_);
    welcome.budgetBytes = *budget_;
    welcome.limits = state_->limits();
    sendMessage(id, welcome);
    sendMessage(id, state_->datasets());
  }

  void dispatch(const protocol::RequestId& id, const protocol::Open& open) {
    requireHello(id, "open");
    const auto* path = state_->datasetPath(open.dataset);
    if (!path) throw error(protocol::ErrorCode::UnknownDataset, "open.dataset: no dataset named '" + open.dataset + "'", id);
    // Opening reads only the store's metadata and meshes: small, so it stays on this thread.
    auto dataset = std::make_shared<OpenDataset>(*path, kBrickCacheBytes);
    const auto& info = dataset->store.info();
    glm::dvec3 lo, hi;
    info.grid.worldBounds(lo, hi);
    camera_ = renderer::frameBox(lo, hi, double(width_) / double(height_));
    layers_.clear();
    const double dtRef = info.grid.smallestWorldSpacing();
    for (std::size_t f = 0; f < info.fields.size(); ++f)
      layers_.push_back({f, renderer::defaultTransferFunction(info.fields[f].valueMin, info.fields[f].valueMax, dtRef)});
    time_ = {};
    dataset_ = std::move(dataset);
    datasetName_ = open.dataset;
    protocol::Opened opened;
    opened.dataset = open.dataset;
    opened.camera = toProtocol(camera_);
    opened.time = time_;
    for (const auto& layer : layers_) opened.transferFunctions.push_back(toProtocol(info.fields[layer.field].name, layer.tf));
    opened.render = render_;
    sendMessage(id, opened);
    // TODO(issue 5): one histogram per field after opened (README 4 step 3).
    requestFrame(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::Camera& camera) {
    requireOpen(id, "camera");
    camera_ = fromProtocol(camera);
    requestFrame(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::Time& time) {
    requireOpen(id, "time");
    const auto steps = dataset_->store.info().stepCount();
    if (time.step && *time.step >= steps)
      throw error(protocol::ErrorCode::OutOfRange,
                  "time.step: " + std::to_string(*time.step) + " is past the last step (" + std::to_string(steps - 1) + ")", id);
    // TODO(issue 5): play, rate and loop are stored but not played yet.
    protocol::apply(time, time_);
    requestFrame(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::TransferFunction& tf) {
    requireOpen(id, "transfer_function");
    const auto& info = dataset_->store.info();
    std::size_t field = 0;
    try {
      field = info.fieldIndex(tf.field);
    } catch (const renderer::RequestError& e) {
      throw error(protocol::ErrorCode::BadValue, std::string("transfer_function.field: ") + e.what(), id);
    }
    auto converted = fromProtocol(tf, info.fields[field], info.grid.smallestWorldSpacing());
    for (auto& layer : layers_)
      if (layer.field == field) layer.tf = std::move(converted);
    requestFrame(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::Render& render) {
    requireHello(id, "render");
    protocol::apply(render, render_);
    if (dataset_) requestFrame(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::Resize& resize) {
    requireHello(id, "resize");
    setViewport(resize.viewport, resize.devicePixelRatio);
    if (dataset_) requestFrame(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::Ack& ack) {
    requireHello(id, "ack");
    if (ack.frame > framesSent_)
      throw error(protocol::ErrorCode::OutOfRange,
                  "ack.frame: frame " + std::to_string(ack.frame) + " was never sent (last " + std::to_string(framesSent_) + ")", id);
    lastAcked_ = std::max(lastAcked_, ack.frame);
    submitIfReady();
  }

  void dispatch(const protocol::RequestId& id, const protocol::Script&) {
    requireHello(id, "script");
    // TODO(issue 5): scripts (README 9).
    throw error(protocol::ErrorCode::Internal, "script: not implemented by this server yet", id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::StatsRequest&) {
    requireHello(id, "stats_request");
    sendStats(id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::HistogramRequest&) {
    requireOpen(id, "histogram_request");
    // TODO(issue 5): histograms (README 6).
    throw error(protocol::ErrorCode::Internal, "histogram_request: not implemented by this server yet", id);
  }

  void dispatch(const protocol::RequestId& id, const protocol::Ping&) {
    requireHello(id, "ping");
    sendMessage(id, protocol::Pong{});
  }

  /// The view changed: render once the frame in flight and the unacknowledged ones allow. The
  /// state is read when the job is submitted, so changes that arrive meanwhile coalesce into
  /// one frame (the newest camera wins).
  void requestFrame(const protocol::RequestId& id) {
    viewRequestId_ = id;
    dirty_ = true;
    submitIfReady();
  }

  void submitIfReady() {
    if (!dirty_ || renderInFlight_ || !dataset_ || closing_) return;
    if (framesSent_ - lastAcked_ >= state_->limits().maxUnackedFrames) return; // README 8: wait for an ack
    RenderJob job;
    job.dataset = dataset_;
    job.step = time_.step;
    job.layers = layers_;
    job.camera = camera_;
    job.settings.base.width = width_;
    job.settings.base.height = height_;
    job.settings.estimator = render_.estimator == protocol::Estimator::Expected ? renderer::IpbrEstimator::Expected
                                                                               : renderer::IpbrEstimator::Stochastic;
    job.settings.frame = static_cast<std::uint32_t>(framesSent_ + 1);
    job.lr = static_cast<int>(render_.lr);
    job.ensembles = static_cast<int>(render_.ensembles);
    job.mode = render_.mode;
    job.background = {kBackground[0], kBackground[1], kBackground[2]};
    // TODO(issue 5): progressive refinement when still (jpeg_quality_still, full resolution);
    // every frame is a "moving" frame for now.
    job.jpegQuality = static_cast<int>(render_.jpegQualityMoving);
    inFlightRequestId_ = viewRequestId_;
    inFlightStep_ = time_.step;
    dirty_ = false;
    renderInFlight_ = true;
    state_->worker().submit(id_, std::move(job), [weak = weak_from_this()](RenderResult result) {
      auto self = weak.lock();
      if (!self) return;
      // Back onto the session's strand: the worker thread touches nothing of the session.
      net::post(self->ws_.get_executor(), [self, result = std::move(result)]() mutable {
        try {
          self->onRendered(std::move(result));
        } catch (const std::exception& e) {
          spdlog::error("session {}: {}", self->id_, e.what());
        }
      });
    });
  }

  void onRendered(RenderResult result) {
    renderInFlight_ = false;
    if (closing_) return;
    if (!result.ok) {
      replyError(result.errorCode, result.errorMessage, inFlightRequestId_);
      return submitIfReady();
    }
    protocol::FrameHeader header;
    header.frame = ++framesSent_;
    header.requestId = inFlightRequestId_;
    header.step = inFlightStep_;
    header.renderer = result.method;
    header.ensembles = result.ensembles;
    header.width = result.width;
    header.height = result.height;
    header.codec = protocol::Codec::Jpeg;
    header.renderMs = result.renderMs;
    header.encodeMs = result.encodeMs;
    header.still = false;
    const auto bytes = protocol::encodeFrame(
        header, std::span(reinterpret_cast<const std::byte*>(result.jpeg.data()), result.jpeg.size()));
    Outgoing frame{true, std::string(reinterpret_cast<const char*>(bytes.data()), bytes.size())};
    auto& metrics = state_->metrics();
    metrics.framesSent.fetch_add(1);
    metrics.bytesSent.fetch_add(static_cast<std::int64_t>(frame.bytes.size()));
    {
      std::lock_guard lock(metrics.renderMutex);
      metrics.renderSecondsSum += result.renderMs / 1000.0;
      ++metrics.renderCount;
    }
    const auto now = std::chrono::steady_clock::now();
    if (lastFrameTime_) {
      const double interval = std::chrono::duration<double>(now - *lastFrameTime_).count();
      // An exponential average over about 8 frames: steady enough to read, quick to follow.
      if (interval > 0.0) fps_ = fps_ == 0.0 ? 1.0 / interval : 0.875 * fps_ + 0.125 / interval;
    }
    lastFrameTime_ = now;
    last_ = std::move(result);
    send(std::move(frame));
    if (!lastStatsTime_ || now - *lastStatsTime_ >= kStatsInterval) sendStats({});
    submitIfReady();
  }

  void sendStats(const protocol::RequestId& id) {
    protocol::Stats stats;
    if (last_) stats.renderer = last_->method;
    stats.mode = render_.mode;
    stats.budgetBytes = budget_.value_or(0);
    stats.usedBytes = last_ ? last_->sessionUsedBytes : 0;
    if (dataset_ && last_) stats.frustumDataBytes = last_->frustumDataBytes;
    stats.availableGpuBytes = std::max<std::int64_t>(0, stats.budgetBytes - stats.usedBytes);
    stats.particleBytes = last_ ? last_->particleBytes : 0;
    stats.brickBytes = last_ ? last_->brickBytes : 0;
    stats.fps = fps_;
    stats.ensembles = last_ ? last_->ensembles : 0;
    stats.step = time_.step;
    stats.framesSent = framesSent_;
    lastStatsTime_ = std::chrono::steady_clock::now();
    sendMessage(id, stats);
  }

  websocket::stream<beast::tcp_stream> ws_;
  beast::flat_buffer buffer_;
  std::shared_ptr<SharedState> state_;
  net::steady_timer idle_;
  const std::uint64_t id_;
  std::deque<Outgoing> queue_; // at most kMaxQueuedMessages; front() is the write in flight
  bool closing_ = false;
  bool closeAfterWrite_ = false;
  bool readPaused_ = false;
  std::deque<std::chrono::steady_clock::time_point> recentMessages_; // at most max_messages_per_second
  std::optional<std::chrono::steady_clock::time_point> lastRateLimitError_;

  std::optional<std::int64_t> budget_; // set once admitted (hello)
  int width_ = 1;
  int height_ = 1;
  std::shared_ptr<OpenDataset> dataset_;
  std::string datasetName_;
  renderer::Camera camera_;
  std::vector<renderer::FieldLayer> layers_;
  protocol::Playback time_;
  protocol::RenderSettings render_;

  protocol::RequestId viewRequestId_;     // the newest message that changed the view
  protocol::RequestId inFlightRequestId_; // the one the frame being rendered shows
  std::int64_t inFlightStep_ = 0;
  bool dirty_ = false;
  bool renderInFlight_ = false; // at most one job per session: the worker's queue stays bounded
  std::int64_t framesSent_ = 0;
  std::int64_t lastAcked_ = 0;
  std::optional<RenderResult> last_; // the newest frame's figures, for stats (its JPEG moved out)
  double fps_ = 0.0;
  std::optional<std::chrono::steady_clock::time_point> lastFrameTime_;
  std::optional<std::chrono::steady_clock::time_point> lastStatsTime_;
};

// ---------------------------------------------------------------------------------------------

class HttpSession : public std::enable_shared_from_this<HttpSession> {
public:
  HttpSession(tcp::socket&& socket, std::shared_ptr<SharedState> state)
      : stream_(std::move(socket)), state_(std::move(state)) {}

  void run() {
    net::dispatch(stream_.get_executor(), beast::bind_front_handler(&HttpSession::doRead, shared_from_this()));
  }

private:
  void doRead() {
    parser_.emplace();
    parser_->body_limit(kMaxRequestBodyBytes);
    stream_.expires_after(kHttpTimeout);
    http::async_read(stream_, buffer_, *parser_, beast::bind_front_handler(&HttpSession::onRead, shared_from_this()));
  }

  void onRead(beast::error_code ec, std::size_t) {
    if (ec == http::error::end_of_stream) {
      stream_.socket().shutdown(tcp::socket::shutdown_send, ec);
      return;
    }
    if (ec) return fail(ec, "http read");
    if (websocket::is_upgrade(parser_->get())) {
      const auto target = parser_->get().target();
      if (target == "/ws" || target.starts_with("/ws?")) {
        stream_.expires_never(); // the websocket stream has its own timeouts
        std::make_shared<WebSocketSession>(stream_.release_socket(), state_)->run(parser_->release());
        return;
      }
    }
    try {
      response_ = handle(parser_->get());
    } catch (const std::exception& e) {
      spdlog::error("http {}: {}", std::string(parser_->get().target()), e.what());
      response_ = textResponse(http::status::internal_server_error, "internal error\n");
    }
    response_->version(parser_->get().version());
    response_->keep_alive(parser_->get().keep_alive());
    response_->prepare_payload();
    http::async_write(stream_, *response_, beast::bind_front_handler(&HttpSession::onWrite, shared_from_this()));
  }

  void onWrite(beast::error_code ec, std::size_t) {
    if (ec) return fail(ec, "http write");
    if (!response_->keep_alive()) {
      stream_.socket().shutdown(tcp::socket::shutdown_send, ec);
      return;
    }
    response_.reset();
    doRead();
  }

  using Response = http::response<http::string_body>;

  static std::unique_ptr<Response> textResponse(http::status status, std::string body,
                                                const std::string& type = "text/plain; charset=utf-8") {
    auto res = std::make_unique<Response>(status, 11);
    res->set(http::field::server, "apbr-server " APBR_VERSION);
    res->set(http::field::content_type, type);
    res->body() = std::move(body);
    return res;
  }

  std::unique_ptr<Response> handle(const http::request<http::string_body>& req) {
    if (req.method() != http::verb::get) return textResponse(http::status::method_not_allowed, "only GET\n");
    std::string_view target(req.target().data(), req.target().size());
    target = target.substr(0, target.find('?'));
    if (target == "/healthz") return textResponse(http::status::ok, "ok\n");
    if (target == "/metrics") return textResponse(http::status::ok, state_->metricsText(), "text/plain; version=0.0.4");
    if (target == "/api/datasets")
      return textResponse(http::status::ok, protocol::serialize(protocol::ServerMessage{{}, state_->datasets()}),
                          "application/json");
    return staticFile(target);
  }

  /// A file under the static root, or an error: nothing outside the root is ever read (README:
  /// '..', absolute paths and symlinks out of the root are refused).
  std::unique_ptr<Response> staticFile(std::string_view target) {
    const auto decoded = percentDecode(target);
    if (!decoded || decoded->empty() || decoded->front() != '/' || decoded->find('\\') != std::string::npos)
      return textResponse(http::status::bad_request, "bad path\n");
    std::string relative = decoded->substr(1);
    if (!relative.empty() && relative.front() == '/') return textResponse(http::status::bad_request, "absolute path\n");
    std::filesystem::path path(relative);
    for (const auto& part : path)
      if (part == "..") return textResponse(http::status::bad_request, "'..' in path\n");
    if (relative.empty() || relative.back() == '/') path /= "index.html";
    const auto& root = state_->staticRoot();
    std::error_code ec;
    const auto full = std::filesystem::weakly_canonical(root / path, ec);
    if (ec || !isUnder(full, root)) return textResponse(http::status::forbidden, "outside the static root\n");
    if (!std::filesystem::is_regular_file(full, ec)) return textResponse(http::status::not_found, "not found\n");
    const auto size = std::filesystem::file_size(full, ec);
    if (ec || size > kMaxStaticFileBytes) return textResponse(http::status::internal_server_error, "file too large\n");
    std::ifstream in(full, std::ios::binary);
    std::string body(size, '\0');
    if (!in.read(body.data(), static_cast<std::streamsize>(size)))
      return textResponse(http::status::internal_server_error, "cannot read file\n");
    return textResponse(http::status::ok, std::move(body), mimeType(full));
  }

  beast::tcp_stream stream_;
  beast::flat_buffer buffer_; // bounded by the parser's header and body limits
  std::shared_ptr<SharedState> state_;
  std::optional<http::request_parser<http::string_body>> parser_;
  std::unique_ptr<Response> response_; // the one write in flight
};

// ---------------------------------------------------------------------------------------------

class Listener : public std::enable_shared_from_this<Listener> {
public:
  Listener(net::io_context& ioc, const tcp::endpoint& endpoint, std::shared_ptr<SharedState> state)
      : ioc_(ioc), acceptor_(net::make_strand(ioc)), state_(std::move(state)) {
    acceptor_.open(endpoint.protocol());
    acceptor_.set_option(net::socket_base::reuse_address(true));
    acceptor_.bind(endpoint);
    acceptor_.listen(net::socket_base::max_listen_connections);
  }

  void run() { doAccept(); }
  void close() {
    net::post(acceptor_.get_executor(), [self = shared_from_this()] {
      beast::error_code ec;
      self->acceptor_.close(ec);
    });
  }
  tcp::endpoint endpoint() const { return acceptor_.local_endpoint(); }

private:
  void doAccept() {
    acceptor_.async_accept(net::make_strand(ioc_), beast::bind_front_handler(&Listener::onAccept, shared_from_this()));
  }

  void onAccept(beast::error_code ec, tcp::socket socket) {
    if (ec == net::error::operation_aborted) return;
    if (ec) fail(ec, "accept");
    else std::make_shared<HttpSession>(std::move(socket), state_)->run();
    doAccept();
  }

  net::io_context& ioc_;
  tcp::acceptor acceptor_;
  std::shared_ptr<SharedState> state_;
};

} // namespace

// ---------------------------------------------------------------------------------------------

struct Server::Impl {
  explicit Impl(const ServerConfig& config)
      : worker(config.gpuBudgetMb << 20, config.maxSessions), state(std::make_shared<SharedState>(config, worker)) {
    beast::error_code ec;
    const auto address = net::ip::make_address(config.bind, ec);
    if (ec) throw ConfigError("bind: '" + config.bind + "' is not an IP address");
    listener = std::make_shared<Listener>(ioc, tcp::endpoint(address, static_cast<unsigned short>(config.port)), state);
  }

  // Declaration order is destruction order reversed: the io_context (and with it every session,
  // which releases its worker slot) goes before the worker and its GPU accounts.
  RenderWorker worker;
  std::shared_ptr<SharedState> state;
  net::io_context ioc;
  std::shared_ptr<Listener> listener;
  std::vector<std::thread> threads;
  bool stopped = false;
};

Server::Server(const ServerConfig& config) {
  config.validate();
  impl_ = std::make_unique<Impl>(config);
}

Server::~Server() { stop(); }

void Server::start(int threads) {
  if (threads < 1 || threads > 64) throw ConfigError("network threads must be in 1..64");
  impl_->listener->run();
  for (int i = 0; i < threads; ++i)
    impl_->threads.emplace_back([this] {
      // Handlers catch their own exceptions; this is the last guard of the thread.
      for (;;) {
        try {
          impl_->ioc.run();
          return;
        } catch (const std::exception& e) {
          spdlog::error("network thread: {}", e.what());
        }
      }
    });
}

void Server::stop() {
  if (!impl_ || impl_->stopped) return;
  impl_->stopped = true;
  impl_->listener->close();
  impl_->worker.stop(); // no result callbacks after this
  impl_->ioc.stop();
  for (auto& thread : impl_->threads) thread.join();
  impl_->threads.clear();
}

std::string Server::address() const { return impl_->listener->endpoint().address().to_string(); }
unsigned short Server::port() const { return impl_->listener->endpoint().port(); }
std::int64_t Server::gpuBytesUsed() const { return impl_->worker.usedBytes(); }
int Server::sessionCount() const { return impl_->state->sessions(); }

} // namespace apbr::server
