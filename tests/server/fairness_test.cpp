// Fair rendering between sessions (issue 16, server/src/render_worker.hpp): one session's large
// frame does not stall another's frames, and a resize cuts the rest of a frame of the old size
// short. The bounds are the large frame's own render time measured in the same test, never a
// wall-clock figure.
//
// Both back ends: on the CPU the sessions render at once on the thread pool, or with the CPU
// turn (config cpu_turn) take turns on the whole pool slice by slice; on GL they take turns on
// the one context slice by slice (the GL turn). The slices: between ensembles (GL) or O-PBR
// particle sets (CPU), and between I-PBR strips of rows sized to the slice deadline by their
// measured time (renderer/src/core/strip_planner.hpp), so the small session waits about one
// slice of the large frame, not the whole of it; and sessions of different shares hold the turn
// in proportion to them.
#include "server_fixture.hpp"

#include <algorithm>
#include <atomic>
#include <cmath>
#include <iostream>
#include <limits>
#include <string>
#include <thread>

namespace apbr::test {
namespace {

using Clock = std::chrono::steady_clock;

/// A size inside the largest image of the fixture's 128 MiB session budget (opened's
/// max_image_pixels: 72 bytes a pixel on the CPU back end, 1398101 pixels; 52 on GL, 1935949
/// pixels), so the large session
/// asks for about the largest frame it may: 1152x1152, 864 times the small session's pixels a
/// frame at full size. Under AddressSanitizer (the Debug build of deploy/test.sh --asan, some
/// 15x slower) such a frame of the CPU back end outlasts the harness's wait for a frame, so there
/// 512x512: still many small frames long, and its tiles are the CPU back end's slices, so the
/// ordering the test asserts holds at any such size. GL's slices are strips of rows sized to the
/// slice deadline by their measured time; GL keeps 1024x1024 under the sanitizer (llvmpipe's own
/// code is not instrumented, so it is about as fast as in release).
constexpr int largeSide(bool gl) {
#if defined(__SANITIZE_ADDRESS__)
  return gl ? 1024 : 512;
#else
  (void)gl;
  return 1152;
#endif
}

/// A session's sample of a per-session figure in /metrics ("name{session="id",...} value");
/// -1 when there is none.
double sessionMetric(const std::string& body, const std::string& name, const std::string& session) {
  const auto at = body.find("\n" + name + "{session=\"" + session + "\",");
  if (at == std::string::npos) return -1.0;
  const auto value = body.find("} ", at);
  if (value == std::string::npos) return -1.0;
  return std::stod(body.substr(value + 2));
}

/// hello and open; the session's id from the welcome.
std::string openSession(WsClient& client) {
  client.send(kHello);
  const auto welcome = client.readText("welcome");
  if (!welcome || !client.readText("datasets")) return {};
  client.send(kOpen);
  if (!client.readText("opened")) return {};
  return welcome->at("session").get<std::string>();
}

std::string resizeMessage(int side) {
  return R"({"type":"resize","id":"size)" + std::to_string(side) + R"(","viewport":{"width":)" + std::to_string(side) +
         R"(,"height":)" + std::to_string(side) + "}}";
}

bool anyFrame(const DecodedImage&) { return true; }

class FairnessTest : public ServerFixture {};

TEST_P(FairnessTest, ALargeFrameDoesNotStallAnotherSessionsFrames) {
  const int side = largeSide(gl());
  WsClient large(port()), small(port());
  const std::string largeId = openSession(large), smallId = openSession(small);
  ASSERT_FALSE(largeId.empty());
  ASSERT_FALSE(smallId.empty());
  ASSERT_TRUE(readFramesUntil(large, anyFrame));
  ASSERT_TRUE(readFramesUntil(small, anyFrame));

  // The small session orbits (a camera message, then the next frame, 50 a second at most: a
  // camera and an ack each stay well inside the 240 messages a second of the rate limit) until
  // the large one has its full-size frame. The client's own longest gap is measured too.
  std::atomic<bool> stop{false}, orbitFailed{false};
  std::atomic<int> smallFrames{0};
  double clientGap = 0.0;
  std::thread orbit([&] {
    auto last = Clock::now();
    for (int i = 0; !stop.load(); ++i) {
      std::this_thread::sleep_for(20ms);
      small.send(R"({"type":"camera","eye":[)" + std::to_string(40 + i % 8) +
                 R"(,-30,30],"target":[12,6,6],"up":[0,0,1]})");
      if (!readFramesUntil(small, anyFrame, 1)) {
        orbitFailed = true;
        return;
      }
      const auto now = Clock::now();
      clientGap = std::max(clientGap, std::chrono::duration<double>(now - last).count());
      last = now;
      ++smallFrames;
    }
  });
  large.send(resizeMessage(side));
  const auto full = readFramesUntil(
      large, [&](const DecodedImage& f) { return f.header.width == side; }, 16);
  stop = true;
  orbit.join();
  ASSERT_TRUE(full) << "the large session still gets its frame";
  EXPECT_EQ(full->height, side);
  const double largeSeconds = full->header.renderMs / 1000.0;

  const auto body = httpGet(port(), "/metrics").body;
  const double smallGap = sessionMetric(body, "apbr_session_longest_frame_gap_seconds", smallId);
  const double largeGap = sessionMetric(body, "apbr_session_longest_frame_gap_seconds", largeId);
  std::cout << "  large frame " << side << "x" << side << ": " << largeSeconds
            << " s render; small session: " << smallFrames.load() << " frames meanwhile, longest gap " << smallGap
            << " s (" << clientGap << " s at the client); large session's gap " << largeGap << " s\n";
  if (gl() || GetParam().cpuTurn) {
    // The turn's slices over the server's life (both sessions'): strips sized to the deadline.
    const double count = metric(body, "apbr_render_slice_seconds_count");
    const double mean = metric(body, "apbr_render_slice_seconds_sum") / std::max(count, 1.0);
    const double longest = metric(body, "apbr_render_slice_seconds_max");
    std::cout << "  turn: " << count << " slices, mean " << mean << " s, longest " << longest << " s (deadline "
              << metric(body, "apbr_render_slice_deadline_seconds") << " s); the small session's longest gap is "
              << smallGap / std::max(longest, 1e-9) << " times the longest slice\n";
  }
  ASSERT_FALSE(orbitFailed) << "the small session kept asking and getting frames until the large frame came";
  ASSERT_GE(smallGap, 0.0) << body;
  EXPECT_GE(largeGap, largeSeconds) << "the large session's gap includes its large frame";
  EXPECT_GE(smallFrames.load(), 2) << "the small session kept getting frames during the large one";
  // Behind one worker the small session waited for each of the large session's frames whole;
  // sharing the cores tile by tile (CPU) or the context slice by slice (GL), its gap is a small
  // part of one.
  EXPECT_LT(smallGap, 0.5 * largeSeconds);
  EXPECT_LT(clientGap, 0.5 * largeSeconds);
}

TEST_P(FairnessTest, AResizeBackCutsTheLargeFrameShort) {
  WsClient client(port());
  ASSERT_FALSE(openSession(client).empty());
  ASSERT_TRUE(readFramesUntil(client, anyFrame));
  const int side = largeSide(gl());
  client.send(resizeMessage(side));
  const auto full = readFramesUntil(
      client, [&](const DecodedImage& f) { return f.header.width == side; }, 16);
  ASSERT_TRUE(full);
  const double largeSeconds = full->header.renderMs / 1000.0;
  // The refinement of the large size is rendering now; the resize back cancels it.
  const double droppedBefore = metric(httpGet(port(), "/metrics").body, "apbr_frames_dropped_total");
  const auto resized = Clock::now();
  client.send(resizeMessage(48));
  const auto back = readFramesUntil(
      client, [](const DecodedImage& f) { return f.header.width <= 48; }, 16);
  const double waited = std::chrono::duration<double>(Clock::now() - resized).count();
  ASSERT_TRUE(back);
  const double droppedAfter = metric(httpGet(port(), "/metrics").body, "apbr_frames_dropped_total");
  std::cout << "  large frame " << largeSeconds << " s; the resize back answered after " << waited << " s\n";
  EXPECT_GT(droppedAfter, droppedBefore) << "the large refinement was cancelled, not sent";
  EXPECT_LT(waited, 0.5 * largeSeconds);
}

/// A histogram bucket's sample ("name_bucket{le="bound"} value"); -1 when there is none.
double bucket(const std::string& body, const std::string& name, const std::string& bound) {
  const std::string key = "\n" + name + "_bucket{le=\"" + bound + "\"} ";
  const auto at = body.find(key);
  return at == std::string::npos ? -1.0 : std::stod(body.substr(at + key.size()));
}

/// The upper bound of the longest slice held between two /metrics readings: the smallest bucket
/// whose count grew as much as the whole histogram did (+Inf: none; the bounds are the server's,
/// SliceTimes::kBuckets).
double longestSliceBetween(const std::string& before, const std::string& after) {
  const double all = metric(after, "apbr_render_slice_seconds_count") - metric(before, "apbr_render_slice_seconds_count");
  for (const char* bound : {"0.01", "0.025", "0.05", "0.1", "0.25", "0.5", "1", "2.5", "5"}) {
    const std::string name = "apbr_render_slice_seconds";
    if (bucket(after, name, bound) - bucket(before, name, bound) >= all) return std::stod(bound);
  }
  return std::numeric_limits<double>::infinity();
}

/// Shares are served as time holding the turn: GL's on the context, or the CPU turn on the
/// thread pool, which shares given turn on (ServerConfig::cpuTurnInEffect; frames sharing the
/// pool at once, a worker each, would split the cores equally whatever the shares). The CPU case
/// leaves cpu_turn false, so it tests that too.
class SharesTest : public FairnessTest {};

TEST_P(SharesTest, SessionsAreServedTurnTimeInProportionToTheirShares) {
  // Its own server: the shares are the operator's, by client address, here X-Forwarded-For's.
  apbr::server::ServerConfig config;
  config.port = 0;
  config.dataRoots = {*dir_ / "data"};
  config.staticRoot = *dir_ / "static";
  config.gpuBudgetMb = 512;
  config.sessionBudgetMb = 128;
  config.maxSessionsPerAddress = 64;
  config.trustForwardedFor = true;
  config.renderShares = {{"10.0.0.3", 3.0}};
  config.logLevel = "warn";
  config.backend = GetParam().backend;
  config.gpu = GetParam().gpu;
  config.cpuTurn = GetParam().cpuTurn;
  apbr::server::Server server(config);
  server.start(2);
  WsClient one(server.port(), "/ws", {{"X-Forwarded-For", "10.0.0.1"}});
  WsClient three(server.port(), "/ws", {{"X-Forwarded-For", "10.0.0.3"}});
  const std::string oneId = openSession(one), threeId = openSession(three);
  ASSERT_FALSE(oneId.empty());
  ASSERT_FALSE(threeId.empty());
  const auto start = httpGet(server.port(), "/metrics").body;
  EXPECT_EQ(sessionMetric(start, "apbr_session_render_share", threeId), 3.0);
  EXPECT_EQ(sessionMetric(start, "apbr_session_render_share", oneId), 1.0);

  // Both busy: I-PBR refining a still view towards far more ensembles than the test waits for,
  // each frame read and acknowledged at once by its own thread. Each frame spans several slices:
  // at a frame's end the turn goes to whoever waits, and the session whose frame ended is not
  // waiting (it encodes, then asks again), so frames shorter than a slice would alternate turn
  // for turn whatever the shares; the passes decide at the boundaries inside a frame. A still
  // frame adds up to 32 ensembles; llvmpipe takes several slices for them at 192x192, the CPU
  // back end (about 11 times llvmpipe's speed here) at 640x640.
  const int kSide = gl() ? 192 : 640;
  std::atomic<bool> stop{false};
  std::atomic<int> failures{0};
  std::atomic<std::int64_t> ensembles[2] = {0, 0};
  auto keepBusy = [&](WsClient& client, int index) {
    client.send(R"({"type":"render","mode":"ipbr","target_quality":{"ensembles":4096}})");
    client.send(resizeMessage(kSide));
    while (!stop.load()) {
      const auto frame = readFramesUntil(client, anyFrame, 1);
      if (!frame) {
        ++failures;
        return;
      }
      if (frame->header.width == kSide) ensembles[index] = frame->header.ensembles;
    }
  };
  std::thread first([&] { keepBusy(one, 0); }), second([&] { keepBusy(three, 1); });
  // The window starts once both draw their full size (shaders compiled, bricks resident).
  while (!failures.load() && (ensembles[0].load() == 0 || ensembles[1].load() == 0))
    std::this_thread::sleep_for(50ms);
  const auto before = httpGet(server.port(), "/metrics").body;
  // Stride scheduling keeps the two passes (time served over the share) within about one slice
  // of each other while both wait for the turn; a pause between a session's frames (encoding its
  // image) lets the other hold the turn alone for up to a slice more, which the passes make up
  // afterwards. So at each reading |served(3)/3 - served(1)| <= 2 slices, and over a window
  // |delta(3)/3 - delta(1)| <= 4 slices. The window lasts until that bound is under a third of
  // delta(1), where equal service (delta(3)/3 - delta(1) = -2/3 delta(1)) would break it.
  const double one0 = sessionMetric(before, "apbr_session_render_seconds_total", oneId);
  const double three0 = sessionMetric(before, "apbr_session_render_seconds_total", threeId);
  std::string after;
  double deltaOne = 0.0, deltaThree = 0.0, slice = 0.0;
  for (int poll = 0; poll < 600 && !failures.load(); ++poll) {
    std::this_thread::sleep_for(200ms);
    after = httpGet(server.port(), "/metrics").body;
    deltaOne = sessionMetric(after, "apbr_session_render_seconds_total", oneId) - one0;
    deltaThree = sessionMetric(after, "apbr_session_render_seconds_total", threeId) - three0;
    slice = longestSliceBetween(before, after);
    if (4.0 * slice < deltaOne / 3.0) break;
  }
  stop = true; // each thread ends after its next frame, which the refinement still sends
  first.join();
  second.join();
  std::cout << "  shares 1 and 3: turn time served " << deltaOne << " s and " << deltaThree << " s (ratio "
            << deltaThree / std::max(deltaOne, 1e-9) << "), longest slice in the window <= " << slice << " s; "
            << ensembles[0].load() << " and " << ensembles[1].load() << " ensembles accumulated\n";
  ASSERT_EQ(failures.load(), 0) << "both sessions kept getting frames";
  ASSERT_LT(4.0 * slice, deltaOne / 3.0) << "the window never became long enough to tell the shares apart";
  EXPECT_LT(ensembles[0].load(), 4096) << "the share-1 session was still refining";
  EXPECT_LT(ensembles[1].load(), 4096) << "the share-3 session was still refining";
  EXPECT_LE(std::abs(deltaThree / 3.0 - deltaOne), 4.0 * slice) << after;
}

INSTANTIATE_TEST_SUITE_P(Backends, FairnessTest, ::testing::Values(kCpuBackend, kCpuTurnBackend, kGlSoftwareBackend),
                         [](const ::testing::TestParamInfo<ServerBackend>& param) { return param.param.name; });
// The CPU back end without cpu_turn: the shares turn the CPU turn on (ServerConfig::cpuTurnInEffect).
INSTANTIATE_TEST_SUITE_P(Backends, SharesTest, ::testing::Values(kCpuBackend, kGlSoftwareBackend),
                         [](const ::testing::TestParamInfo<ServerBackend>& param) { return param.param.name; });

} // namespace
} // namespace apbr::test
