// The session controller without sockets or GL: messages go in through handle(), replies come
// out through a fake transport, jobs go to a fake renderer that the test completes by hand.
#include "fakes.hpp"
#include "session_controller.hpp"
#include "shared_state.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>
#include <optional>
#include <string>

namespace apbr::server::test {
namespace {

const std::string kHello = R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":48,"height":32}})";
const std::string kOpen = R"({"type":"open","id":2,"dataset":"tiny"})";

std::string cameraMessage(int id, double eyeX) {
  return R"({"type":"camera","id":)" + std::to_string(id) + R"(,"eye":[)" + std::to_string(eyeX) +
         R"(,20,30],"target":[8,8,8],"up":[0,1,0]})";
}

class ControllerTest : public ControllerFixture {
protected:
  void send(const std::string& text) { controller->handle(text); }
  /// hello and open, with the histograms of every field answered.
  void openTiny() {
    send(kHello);
    send(kOpen);
    const auto fields = transport.payloads<protocol::Opened>().at(0).transferFunctions.size();
    ASSERT_TRUE(transport.runPostedFromOtherThreads(static_cast<int>(fields)));
    ASSERT_EQ(render.jobs.size(), 1u);
  }
  /// Completes the job in flight and runs its handling on the strand.
  void complete(bool refined) {
    ASSERT_TRUE(render.pending());
    render.complete(frameResult(render.jobs.back(), refined));
    ASSERT_EQ(transport.runPosted(), 1);
  }
  std::optional<protocol::ErrorReply> lastError(protocol::RequestId* id = nullptr) const {
    std::vector<protocol::RequestId> ids;
    const auto errors = transport.payloads<protocol::ErrorReply>(&ids);
    if (errors.empty()) return std::nullopt;
    if (id) *id = ids.back();
    return errors.back();
  }
};

TEST_F(ControllerTest, MessageBeforeHelloIsRefusedWithItsRequestId) {
  send(cameraMessage(5, 30.0));
  protocol::RequestId id;
  const auto error = lastError(&id);
  ASSERT_TRUE(error);
  EXPECT_EQ(error->code, protocol::ErrorCode::HelloRequired);
  EXPECT_EQ(id, protocol::RequestId(std::int64_t{5}));
  EXPECT_FALSE(transport.closing()); // not fatal: the session goes on
}

TEST_F(ControllerTest, HelloIsAnsweredWithWelcomeAndTheDatasets) {
  send(kHello);
  const auto welcome = transport.payloads<protocol::Welcome>();
  ASSERT_EQ(welcome.size(), 1u);
  EXPECT_EQ(welcome[0].budgetBytes, config.sessionBudgetMb << 20);
  EXPECT_EQ(welcome[0].session, "1");
  EXPECT_EQ(render.budgets.at(1), config.sessionBudgetMb << 20);
  const auto datasets = transport.payloads<protocol::DatasetList>();
  ASSERT_EQ(datasets.size(), 1u);
  ASSERT_EQ(datasets[0].list.size(), 1u);
  EXPECT_EQ(datasets[0].list[0].name, "tiny");
  send(kHello);
  EXPECT_EQ(lastError()->code, protocol::ErrorCode::DuplicateHello);
}

TEST_F(ControllerTest, ServerFullIsFatalAndCountedAsARefusal) {
  config.maxSessions = 1;
  start();
  send(kHello);
  FakeTransport other;
  SessionController second(*state, other, 2);
  second.handle(kHello);
  const auto errors = other.payloads<protocol::ErrorReply>();
  ASSERT_EQ(errors.size(), 1u);
  EXPECT_EQ(errors[0].code, protocol::ErrorCode::ServerFull);
  EXPECT_TRUE(errors[0].fatal);
  EXPECT_TRUE(other.closing());
  EXPECT_EQ(state->metrics().refusals[static_cast<std::size_t>(Refusal::ServerFull)].load(), 1);
  EXPECT_FALSE(second.admitted());
}

TEST_F(ControllerTest, OpenSendsOpenedAndHistogramsAndSubmitsAReducedMovingFrame) {
  openTiny();
  std::vector<protocol::RequestId> ids;
  const auto histograms = transport.payloads<protocol::Histogram>(&ids);
  EXPECT_EQ(histograms.size(), transport.payloads<protocol::Opened>()[0].transferFunctions.size());
  for (const auto& id : ids) EXPECT_EQ(id, protocol::RequestId(std::int64_t{2}));
  for (const auto& h : histograms) EXPECT_EQ(h.bins.size(), std::size_t(kDefaultHistogramBins));
  const auto& job = render.jobs[0];
  EXPECT_EQ(job.width, 24); // 48x32 at resolution_scale_moving 0.5
  EXPECT_EQ(job.height, 16);
  EXPECT_EQ(job.fullWidth, 48);
  EXPECT_EQ(job.jpegQuality, config.jpegQualityMoving);
  EXPECT_FALSE(job.playing);
  EXPECT_EQ(controller->view().phase, ViewPhase::Moving);
  ASSERT_TRUE(controller->view().inFlight);
  EXPECT_EQ(controller->view().inFlight->kind, FrameKind::Moving);
}

TEST_F(ControllerTest, AReducedMovingFrameIsNeverTheLastOfItsView) {
  openTiny();
  EXPECT_FALSE(render.jobs[0].mayBeFinal) << "reduced: a full-size refinement follows";
}

/// Moving frames at full size (resolution_scale_moving 1).
class FullSizeMovingTest : public ControllerTest {
protected:
  void SetUp() override {
    config.resolutionScaleMoving = 1.0;
    ControllerTest::SetUp();
  }
};

TEST_F(FullSizeMovingTest, AMovingFrameThatMeetsTheTargetIsEncodedAtTheStillQuality) {
  // A full-size moving frame may be the last of its view (the expected estimator meets any
  // target at once) and then stays on screen: the worker encodes it at the still quality when
  // its result reaches the target.
  openTiny();
  const auto& job = render.jobs[0];
  EXPECT_EQ(job.width, 48);
  EXPECT_EQ(job.jpegQuality, config.jpegQualityMoving);
  EXPECT_TRUE(job.mayBeFinal);
  EXPECT_EQ(job.jpegQualityFinal, config.jpegQualityStill);
}

TEST_F(ControllerTest, MovingFrameIsFollowedByFullSizeRefinementUntilTheTarget) {
  openTiny();
  complete(false);
  auto frames = transport.frames();
  ASSERT_EQ(frames.size(), 1u);
  EXPECT_EQ(frames[0].requestId, protocol::RequestId(std::int64_t{2}));
  EXPECT_FALSE(frames[0].still);
  EXPECT_EQ(frames[0].width, 24);
  EXPECT_EQ(controller->view().phase, ViewPhase::Refining);
  ASSERT_EQ(render.jobs.size(), 2u);
  EXPECT_EQ(render.jobs[1].width, 48);
  EXPECT_EQ(render.jobs[1].jpegQuality, config.jpegQualityStill);
  EXPECT_EQ(controller->view().inFlight->kind, FrameKind::Still);

  complete(true);
  frames = transport.frames();
  ASSERT_EQ(frames.size(), 2u);
  EXPECT_TRUE(frames[1].still);
  EXPECT_EQ(controller->view().phase, ViewPhase::Still);
  EXPECT_FALSE(render.pending()); // at the target nothing more is rendered
}

TEST_F(ControllerTest, UnacknowledgedFramesHoldTheNextJobUntilAnAck) {
  openTiny();
  complete(false);
  complete(false); // max_unacked_frames 2: both sent, neither acknowledged
  EXPECT_EQ(transport.frames().size(), 2u);
  EXPECT_EQ(controller->view().phase, ViewPhase::Refining);
  EXPECT_FALSE(render.pending());
  send(R"({"type":"ack","id":7,"frame":1})");
  EXPECT_TRUE(render.pending());
  send(R"({"type":"ack","id":8,"frame":9})");
  EXPECT_EQ(lastError()->code, protocol::ErrorCode::OutOfRange); // never sent
}

TEST_F(ControllerTest, ChangesWhileRenderingCoalesceIntoOneJobWithTheNewestCamera) {
  openTiny();
  send(cameraMessage(10, 30.0));
  EXPECT_EQ(controller->view().phase, ViewPhase::Changed);
  send(cameraMessage(11, 40.0)); // replaces the change not yet rendered
  EXPECT_EQ(state->metrics().framesDropped.load(), 1);
  EXPECT_EQ(render.jobs.size(), 1u); // one job at a time
  complete(false);
  ASSERT_EQ(render.jobs.size(), 2u);
  EXPECT_DOUBLE_EQ(render.jobs[1].camera.eye.x, 40.0);
  EXPECT_EQ(controller->view().inFlight->kind, FrameKind::Moving);
  EXPECT_EQ(controller->view().inFlight->requestId, protocol::RequestId(std::int64_t{11}));
  complete(false);
  EXPECT_EQ(transport.frames().back().requestId, protocol::RequestId(std::int64_t{11}));
}

TEST_F(ControllerTest, RefinementOfAViewThatChangedIsDroppedNotSent) {
  openTiny();
  complete(false); // job 1 now refines the opened view
  send(cameraMessage(12, 35.0));
  complete(false); // the stale refinement
  EXPECT_EQ(transport.frames().size(), 1u);
  EXPECT_EQ(state->metrics().framesDropped.load(), 1);
  ASSERT_EQ(render.jobs.size(), 3u);
  EXPECT_EQ(controller->view().inFlight->requestId, protocol::RequestId(std::int64_t{12}));
}

TEST_F(ControllerTest, FailedFrameIsAnErrorAnsweringTheViewsRequest) {
  openTiny();
  RenderResult failed;
  failed.errorCode = protocol::ErrorCode::DataError;
  failed.errorMessage = "brick 0 unreadable";
  render.complete(failed);
  transport.runPosted();
  protocol::RequestId id;
  const auto error = lastError(&id);
  ASSERT_TRUE(error);
  EXPECT_EQ(error->code, protocol::ErrorCode::DataError);
  EXPECT_EQ(error->message, "brick 0 unreadable");
  EXPECT_EQ(id, protocol::RequestId(std::int64_t{2}));
  EXPECT_EQ(controller->view().phase, ViewPhase::Moving);
  EXPECT_FALSE(render.pending());
}

TEST_F(ControllerTest, UnchangedCameraAtTheTargetNeedsNoFrame) {
  openTiny();
  complete(false);
  complete(true);
  ASSERT_EQ(controller->view().phase, ViewPhase::Still);
  const auto opened = transport.payloads<protocol::Opened>()[0].camera;
  send(protocol::serialize(protocol::ClientMessage{std::int64_t{30}, opened}));
  EXPECT_FALSE(render.pending());
  EXPECT_EQ(state->metrics().framesUnchanged.load(), 1);
  EXPECT_EQ(controller->view().phase, ViewPhase::Still);
}

TEST_F(ControllerTest, BadRequestsGetTheirCodesAndRequestIds) {
  openTiny();
  struct Case {
    std::string text;
    protocol::ErrorCode code;
    protocol::RequestId id;
  };
  const std::vector<Case> cases{
      {R"({"type":"time","id":40,"step":99})", protocol::ErrorCode::OutOfRange, std::int64_t{40}},
      {R"({"type":"transfer_function","id":41,"field":"nope","preset":"rbc"})", protocol::ErrorCode::BadValue,
       std::int64_t{41}},
      {R"({"type":"open","id":"o","dataset":"missing"})", protocol::ErrorCode::UnknownDataset, std::string("o")},
      {R"({"type":"camera","id":43,"eye":[0,0,1],"target":[0,0,0],"up":[0,0,1]})", protocol::ErrorCode::BadValue,
       std::int64_t{43}},
      {R"({"type":"histogram_request","id":44,"field":"nope"})", protocol::ErrorCode::BadValue, std::int64_t{44}},
      {R"({"type":"nonsense","id":45})", protocol::ErrorCode::UnknownType, std::int64_t{45}},
      {R"({"type":)", protocol::ErrorCode::BadJson, {}},
  };
  for (const auto& c : cases) {
    send(c.text);
    protocol::RequestId id;
    const auto error = lastError(&id);
    ASSERT_TRUE(error) << c.text;
    EXPECT_EQ(error->code, c.code) << c.text;
    EXPECT_EQ(id, c.id) << c.text;
    EXPECT_FALSE(error->fatal) << c.text;
  }
  EXPECT_EQ(state->metrics().errors.load(), static_cast<std::int64_t>(cases.size()));
}

TEST_F(ControllerTest, HistogramRequestIsAnsweredFromTheHistogramThread) {
  openTiny();
  const auto before = transport.payloads<protocol::Histogram>().size();
  send(R"({"type":"histogram_request","id":50,"field":")" +
       transport.payloads<protocol::Opened>()[0].transferFunctions[0].field + R"(","step":1,"bins":16})");
  ASSERT_TRUE(transport.runPostedFromOtherThreads(1));
  std::vector<protocol::RequestId> ids;
  const auto histograms = transport.payloads<protocol::Histogram>(&ids);
  ASSERT_EQ(histograms.size(), before + 1);
  EXPECT_EQ(histograms.back().bins.size(), 16u);
  EXPECT_EQ(histograms.back().step, 1);
  EXPECT_EQ(ids.back(), protocol::RequestId(std::int64_t{50}));
}

TEST_F(ControllerTest, ScriptCameraWaitsForItsFrameAndWaitUntilStillForTheTarget) {
  openTiny();
  complete(false);
  complete(true); // the opened view is still
  send(R"({"type":"script","id":"s","commands":[{"type":"camera","eye":[30,20,30],"target":[8,8,8],"up":[0,1,0]},)"
       R"({"type":"wait_until_still","timeout_seconds":30}]})");
  EXPECT_TRUE(transport.payloads<protocol::ScriptDone>().empty());
  EXPECT_TRUE(transport.timers.empty());
  send(R"({"type":"ack","id":60,"frame":2})");
  complete(false); // the camera's frame: the script goes on to wait_until_still
  EXPECT_EQ(transport.frames().back().requestId, protocol::RequestId(std::string("s")));
  EXPECT_EQ(transport.frames().back().scriptCommand, 0);
  EXPECT_TRUE(transport.timers.count(SessionTimer::Script)); // the wait's timeout
  EXPECT_TRUE(transport.payloads<protocol::ScriptDone>().empty());
  complete(true); // still: the script completes
  const auto done = transport.payloads<protocol::ScriptDone>();
  ASSERT_EQ(done.size(), 1u);
  EXPECT_EQ(done[0].status, protocol::ScriptStatus::Completed);
  EXPECT_EQ(done[0].commandsRun, 2);
  EXPECT_EQ(done[0].frames, 2);
  EXPECT_FALSE(transport.timers.count(SessionTimer::Script));
}

TEST_F(ControllerTest, NewViewMessageCancelsARunningScript) {
  openTiny();
  send(R"({"type":"script","id":"s","commands":[{"type":"wait","seconds":100}]})");
  EXPECT_TRUE(transport.timers.count(SessionTimer::Script));
  send(cameraMessage(61, 33.0));
  const auto done = transport.payloads<protocol::ScriptDone>();
  ASSERT_EQ(done.size(), 1u);
  EXPECT_EQ(done[0].status, protocol::ScriptStatus::Cancelled);
  EXPECT_FALSE(transport.timers.count(SessionTimer::Script));
}

TEST_F(ControllerTest, PlayingFramesWaitOnThePlaybackTimerAndPauseRefines) {
  openTiny();
  complete(false);
  complete(true);
  send(R"({"type":"ack","id":70,"frame":2})");
  send(R"({"type":"time","id":71,"play":true,"rate":0.01})"); // 100 s a step: no step falls due in the test
  ASSERT_TRUE(render.pending());
  EXPECT_TRUE(render.jobs.back().playing);
  EXPECT_EQ(render.jobs.back().width, 24);
  EXPECT_EQ(controller->view().inFlight->kind, FrameKind::Playing);
  complete(false);
  EXPECT_FALSE(render.pending());
  ASSERT_TRUE(transport.timers.count(SessionTimer::Playback)); // woken for the next step
  EXPECT_GT(transport.timers.at(SessionTimer::Playback).seconds, 1.0);
  send(R"({"type":"time","id":72,"play":false})");
  EXPECT_FALSE(transport.timers.count(SessionTimer::Playback));
  ASSERT_TRUE(render.pending()); // the paused step renders as a moving frame, then refines
  EXPECT_FALSE(render.jobs.back().playing);
  EXPECT_EQ(controller->view().inFlight->kind, FrameKind::Moving);
  EXPECT_EQ(controller->view().inFlight->requestId, protocol::RequestId(std::int64_t{72}));
}

TEST_F(ControllerTest, StatsCountFramesAndSayWhenTheViewIsStill) {
  openTiny();
  complete(false);
  send(R"({"type":"stats_request","id":80})");
  auto stats = transport.payloads<protocol::Stats>().back();
  EXPECT_EQ(stats.framesSent, 1);
  EXPECT_FALSE(stats.still);
  EXPECT_EQ(stats.budgetBytes, config.sessionBudgetMb << 20);
  EXPECT_EQ(stats.renderer, protocol::RenderMethod::Opbr);
  complete(true);
  send(R"({"type":"stats_request","id":81})");
  stats = transport.payloads<protocol::Stats>().back();
  EXPECT_EQ(stats.framesSent, 2);
  EXPECT_TRUE(stats.still);
  EXPECT_EQ(state->metrics().framesSent.load(), 2);
}

TEST_F(ControllerTest, AResizeWhileAFrameRendersCancelsItAndTheNewSizeRendersNext) {
  openTiny();
  ASSERT_TRUE(render.pending());
  send(R"({"type":"resize","id":90,"viewport":{"width":64,"height":48}})");
  EXPECT_EQ(render.cancels, 1) << "a frame of the old size cannot answer the resize";
  ASSERT_EQ(render.jobs.size(), 1u) << "one job in flight per session";
  RenderResult cancelled;
  cancelled.cancelled = true;
  render.complete(std::move(cancelled));
  ASSERT_EQ(transport.runPosted(), 1);
  EXPECT_TRUE(transport.frames().empty()) << "a cancelled render sends nothing";
  EXPECT_TRUE(transport.payloads<protocol::ErrorReply>().empty()) << "and is no error";
  ASSERT_EQ(render.jobs.size(), 2u);
  EXPECT_EQ(render.jobs.back().fullWidth, 64);
  EXPECT_EQ(state->metrics().framesDropped.load(), 1);
  complete(false);
  ASSERT_EQ(transport.frames().size(), 1u);
  EXPECT_EQ(transport.frames()[0].requestId, protocol::RequestId(std::int64_t{90}));
}

TEST_F(ControllerTest, AViewChangeCancelsARefinementOfTheOldViewButNotAMovingFrame) {
  openTiny();
  send(cameraMessage(91, 31.0)); // the moving frame in flight has the session's size: it goes on
  EXPECT_EQ(render.cancels, 0);
  complete(false);
  send(R"({"type":"ack","frame":1})");
  ASSERT_TRUE(render.pending()); // the change, as a moving frame
  complete(false);
  send(R"({"type":"ack","frame":2})");
  ASSERT_TRUE(render.pending());
  ASSERT_EQ(controller->view().inFlight->kind, FrameKind::Still);
  send(cameraMessage(92, 32.0)); // a refinement of a replaced view would be dropped: cut short
  EXPECT_EQ(render.cancels, 1);
}

} // namespace
} // namespace apbr::server::test
