// Fair rendering between sessions (issue 16, server/src/render_worker.hpp): one session's large
// frame does not stall another's frames, and a resize cuts the rest of a frame of the old size
// short. The bounds are the large frame's own render time measured in the same test, never a
// wall-clock figure.
//
// Both back ends: on the CPU the sessions render at once on the thread pool; on GL they take
// turns on the one context slice by slice (the GL turn: between ensembles and between I-PBR
// slices of about 512x512 pixels, renderer/src/gl/ipbr_pass.hpp), so the small session waits
// about one slice of the large frame, not the whole of it.
#include "server_fixture.hpp"

#include <algorithm>
#include <atomic>
#include <iostream>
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
/// ordering the test asserts holds at any such size. GL's slices are strips of about 512x512
/// pixels of an ensemble (IpbrPass::sliceRows), so a 512x512 frame would be only its ensembles'
/// two slices, and waiting one of them is half the frame: GL keeps 1024x1024 under the sanitizer
/// (8 slices; llvmpipe's own code is not instrumented, so it is about as fast as in release).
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
  if (gl()) {
    // The GL turn's slices of the large frame, if it was I-PBR: per ensemble, slices of whole
    // rows of about 512 x 512 pixels (IpbrPass::sliceRows); O-PBR's slice is an ensemble.
    const int rows = std::max(8, 512 * 512 / side / 8 * 8);
    const auto slices = full->header.ensembles * ((side + rows - 1) / rows);
    const double slice = largeSeconds / static_cast<double>(std::max<std::int64_t>(slices, 1));
    std::cout << "  GL turn: " << full->header.ensembles << " ensembles in the large frame, " << slices
              << " slices if I-PBR, about " << slice << " s each; the small session's longest gap is "
              << smallGap / slice << " of them\n";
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

INSTANTIATE_TEST_SUITE_P(Backends, FairnessTest, ::testing::Values(kCpuBackend, kGlSoftwareBackend),
                         [](const ::testing::TestParamInfo<ServerBackend>& param) { return param.param.name; });

} // namespace
} // namespace apbr::test
