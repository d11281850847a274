#pragma once
// One session's logic (protocol/README.md), with no Beast in it: every message type's dispatch,
// the view state and frame scheduling, playback, scripts, histograms and stats. It talks to its
// connection through a SessionTransport and to the renderer through the shared RenderService,
// so it runs without sockets (tests/server/units). Everything runs on the session's strand.
#include "apbr/protocol/messages.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/camera.hpp"
#include "playback.hpp"
#include "render_service.hpp"
#include "session_transport.hpp"
#include "shared_state.hpp"
#include "view_state.hpp"

#include <chrono>
#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace apbr::server {

// Written bounds (STYLE.md habit 8).
inline constexpr int kDefaultHistogramBins = 256; // README 5.10, the histograms after open
// Histograms waiting per session: one per field after open, plus a few requests.
inline constexpr std::size_t kMaxPendingHistograms = protocol::kMaxFieldsPerDataset + 16;
inline constexpr auto kStatsInterval = std::chrono::milliseconds(250); // stats at most 4 a second

class SessionController {
public:
  /// `address`: the client address, for the session list of /metrics (empty: not known).
  SessionController(SharedState& state, SessionTransport& transport, std::uint64_t id, std::string address = {});
  ~SessionController(); // gives the admitted budget back
  SessionController(const SessionController&) = delete;
  SessionController& operator=(const SessionController&) = delete;

  /// One text message from the client. Every failure becomes an error reply (with the message's
  /// request id when it could be read); nothing throws.
  void handle(const std::string& text);
  /// An error reply, counted as a refusal when its code is one (refusalOf). A fatal code closes
  /// the session once the reply is written.
  void replyError(protocol::ErrorCode code, const std::string& message, const protocol::RequestId& id);
  /// An error reply, not counted as a refusal (the caller counted it, or it is none). `fatal`
  /// (default: protocol::isFatal(code)) closes the session once the reply is written.
  void sendError(protocol::ErrorCode code, const std::string& message, const protocol::RequestId& id,
                 std::optional<bool> fatal = std::nullopt);

  std::uint64_t id() const { return id_; }
  const ViewState& view() const { return view_; }
  bool admitted() const { return budget_.has_value(); }

private:
  using Clock = std::chrono::steady_clock;

  /// A script being run (README 9). At most one per session; its commands are bounded by the
  /// parser (max_script_commands).
  struct RunningScript {
    protocol::RequestId id;
    std::vector<protocol::ScriptCommand> commands;
    std::size_t next = 0;      // the next command to run
    std::int64_t current = -1; // the command frames belong to
    std::int64_t frames = 0;
    std::optional<std::uint64_t> waitFrame; // a camera or time command waits for a frame of this view
    bool waitStill = false;
    bool waitTimer = false;
  };
  struct HistogramJob {
    protocol::RequestId id;
    std::shared_ptr<OpenDataset> dataset; // the one open when asked, kept alive by the job
    std::size_t field = 0;
    std::int64_t step = 0;
    int bins = kDefaultHistogramBins;
  };
  struct HistogramResult {
    protocol::RequestId id;
    std::optional<protocol::Histogram> histogram;
    protocol::ErrorCode code = protocol::ErrorCode::Internal;
    std::string error;
    bool cached = false; // served from the dataset's histogram cache
  };

  // ----- dispatch (session_controller.cpp)
  void sendMessage(const protocol::RequestId& id, protocol::ServerPayload payload);
  void requireHello(const protocol::RequestId& id, std::string_view type) const;
  void requireOpen(const protocol::RequestId& id, std::string_view type) const;
  std::size_t fieldIndex(const protocol::RequestId& id, std::string_view type, const std::string& field) const;
  /// true: the size changed. A size that rounds to 0 pixels is out_of_range (`type`: the message).
  bool setViewport(const protocol::Viewport& viewport, double devicePixelRatio, const protocol::RequestId& id,
                   std::string_view type);
  void dispatch(const protocol::RequestId& id, const protocol::Hello& hello);
  void dispatch(const protocol::RequestId& id, const protocol::Open& open);
  void dispatch(const protocol::RequestId& id, const protocol::Camera& camera);
  void dispatch(const protocol::RequestId& id, const protocol::Time& time);
  void dispatch(const protocol::RequestId& id, const protocol::TransferFunction& tf);
  void dispatch(const protocol::RequestId& id, const protocol::Render& render);
  void dispatch(const protocol::RequestId& id, const protocol::Resize& resize);
  void dispatch(const protocol::RequestId& id, const protocol::Ack& ack);
  void dispatch(const protocol::RequestId& id, const protocol::Script& script);
  void dispatch(const protocol::RequestId& id, const protocol::StatsRequest&);
  void dispatch(const protocol::RequestId& id, const protocol::HistogramRequest& request);
  void dispatch(const protocol::RequestId& id, const protocol::Ping&);

  // ----- frames and playback (session_frames.cpp)
  void requestFrame(const protocol::RequestId& id);
  void unchangedRequest();
  void submitIfReady();
  /// The playing frame's step and read-ahead; false when no frame is due now (a timer waits
  /// for the next step, or playback ended and the last step was resubmitted).
  bool preparePlayingFrame(RenderJob& job);
  void submit(FrameKind kind, RenderJob job);
  void onRendered(RenderResult result);
  /// The most pixels a frame of this session may have (README 6.1, 6.3): the budget's figure
  /// for the back end (the least over both while it is unknown), at most max_image_size squared.
  std::int64_t largestImagePixels() const;
  void onFailed(const InFlight& job, const RenderResult& result);
  void onUnchanged(const InFlight& job, const renderer::AdaptiveFrameStats& stats);
  void sendFrame(const InFlight& job, const RenderResult& result, bool still);
  void sendStats(const protocol::RequestId& id);
  void startClock();
  void armPlayTimer(double secondsSincePlay);

  // ----- scripts (session_scripts.cpp)
  static bool takesOver(const protocol::ClientPayload& payload);
  void finishScript(protocol::ScriptStatus status);
  void continueScriptIfStill();
  void armScriptTimer(double seconds);
  void runScript();
  void runCommand(const protocol::RequestId& id, const protocol::ScriptCommand& command);
  void scriptFrameSent(std::uint64_t viewSerial, bool ofScript);

  // ----- histograms (session_histograms.cpp)
  void sendHistogram(const protocol::RequestId& id, std::size_t field, std::int64_t step, int bins);
  void startHistogram();
  static HistogramResult computeHistogram(const HistogramJob& job);
  void onHistogram(HistogramResult result);

  SharedState& state_;
  SessionTransport& transport_;
  const std::uint64_t id_;
  const std::string address_;

  std::optional<std::int64_t> budget_; // set once admitted (hello)
  int width_ = 1;
  int height_ = 1;
  std::shared_ptr<OpenDataset> dataset_;
  std::string datasetName_;
  renderer::Camera camera_;
  std::vector<renderer::FieldLayer> layers_;
  protocol::Playback time_;
  protocol::RenderSettings render_;
  std::uint64_t sceneRevision_ = 0;
  SessionPlayback playback_;

  std::optional<RunningScript> script_;
  std::deque<HistogramJob> histograms_; // at most kMaxPendingHistograms; front() is being computed

  ViewState view_;
  bool budgetErrorSent_ = false;  // forced I-PBR over the budget, said once per mode or dataset
  bool frameRefusalSent_ = false; // a frame nothing fits, said once until a frame renders
  std::int64_t framesSent_ = 0;
  std::int64_t framesDropped_ = 0;
  std::int64_t lastAcked_ = 0;
  std::int64_t lastStep_ = 0;
  bool lastStill_ = false;
  std::int64_t switchCount_ = 0;
  std::int64_t switchFrame_ = 0;                          // the frame at which the newest switch was seen
  std::optional<renderer::AdaptiveFrameStats> lastStats_; // the newest frame's figures, for stats
  std::optional<double> latencyMs_;
  double fps_ = 0.0;
  std::optional<Clock::time_point> lastFrameTime_;
  std::optional<Clock::time_point> submittedAt_; // of the render in flight, for the frame wait in /metrics
  /// The first submit since the last frame sent (or since nothing was owed): where the gap to
  /// the next frame starts, for the longest gap in /metrics.
  std::optional<Clock::time_point> owedSince_;
  std::optional<Clock::time_point> lastStatsTime_;
};

} // namespace apbr::server
