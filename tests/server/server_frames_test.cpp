// The server's frames over WebSocket: moving frames reduced then refined to the still frame, the
// newest camera winning, nothing for an unchanged view, the still frame against the offline
// render of the same request, PNG frames, two sessions at once.
#include "server_fixture.hpp"

namespace {

using namespace apbr::test; // the harness and the fixture: ServerFixture, WsClient, decode, ...

TEST_P(ServerFixture, MovingFrameIsReducedThenRefinesToAStillFrameOfTheRequestedSize) {
  WsClient client(port());
  startSession(client);
  client.send(R"({"type":"render","id":4,"mode":"ipbr","target_quality":{"ensembles":8}})");
  client.send(kCamera);
  std::vector<DecodedImage> seen;
  const auto still = readFramesUntil(
      client, [](const DecodedImage& f) { return isRequest(f.header.requestId, std::string("cam")) && f.header.still; }, 64,
      &seen);
  ASSERT_TRUE(still);
  // The first frame of the camera is a moving one: half the width and height (README 5.7).
  const auto first = std::find_if(seen.begin(), seen.end(),
                                  [](const DecodedImage& f) { return isRequest(f.header.requestId, std::string("cam")); });
  ASSERT_NE(first, seen.end());
  EXPECT_EQ(first->header.width, 24);
  EXPECT_EQ(first->header.height, 16);
  EXPECT_EQ(first->width, 24);
  EXPECT_FALSE(first->header.still);
  // The still one: full size, I-PBR, the target's ensembles.
  EXPECT_EQ(still->header.renderer, apbr::protocol::RenderMethod::Ipbr);
  EXPECT_EQ(still->header.width, 48);
  EXPECT_EQ(still->header.height, 32);
  EXPECT_EQ(still->width, 48);
  EXPECT_EQ(still->height, 32);
  EXPECT_GE(still->header.ensembles, 8);
  EXPECT_FALSE(blank(*still));
  // The stats carry the adaptive renderer's figures for that frame.
  client.send(R"({"type":"stats_request","id":"s"})");
  const auto stats = client.readText("stats");
  ASSERT_TRUE(stats);
  EXPECT_EQ(stats->at("renderer"), "ipbr");
  EXPECT_EQ(stats->at("still"), true);
  EXPECT_GE(stats->at("ensembles").get<int>(), 8);
  EXPECT_GT(stats->at("s_d_bytes").get<std::int64_t>(), 0);
  EXPECT_GT(stats->at("brick_bytes").get<std::int64_t>(), 0);
  EXPECT_GT(stats->at("used_bytes").get<std::int64_t>(), 0);
  EXPECT_LE(stats->at("used_bytes").get<std::int64_t>(), stats->at("budget_bytes").get<std::int64_t>());
  EXPECT_GT(stats->at("cache_misses").get<std::int64_t>(), 0); // the bricks were read once
  EXPECT_EQ(stats->at("frames_sent").get<std::int64_t>(), still->header.frame);
}

TEST_P(ServerFixture, NewestCameraWinsAndTheReplacedStatesCount) {
  WsClient client(port());
  startSession(client);
  // Eight cameras at once: while one renders, the next waits and each later one replaces it.
  for (int i = 0; i < 8; ++i)
    client.send(R"({"type":"camera","id":"c)" + std::to_string(i) + R"(","eye":[)" + std::to_string(40 + i) +
                R"(,-30,30],"target":[12,6,6],"up":[0,0,1]})");
  std::vector<DecodedImage> seen;
  ASSERT_TRUE(readFramesUntil(client, [](const DecodedImage& f) { return isRequest(f.header.requestId, std::string("c7")); },
                              64, &seen));
  int cameraFrames = 0;
  for (const auto& f : seen)
    if (f.header.requestId && std::holds_alternative<std::string>(*f.header.requestId)) ++cameraFrames;
  EXPECT_LT(cameraFrames, 8); // not one frame per camera: the states in between were dropped
  client.send(R"({"type":"stats_request","id":"s"})");
  const auto stats = client.readText("stats");
  ASSERT_TRUE(stats);
  EXPECT_GE(stats->at("frames_dropped").get<std::int64_t>(), 1);
}

TEST_P(ServerFixture, UnchangedViewSendsNothing) {
  WsClient client(port());
  startSession(client);
  client.send(R"({"type":"render","target_quality":{"ensembles":4}})");
  client.send(kCamera);
  ASSERT_TRUE(readFramesUntil(client, [](const DecodedImage& f) {
    return isRequest(f.header.requestId, std::string("cam")) && f.header.still;
  }));
  const double before = metric(httpGet(port(), "/metrics").body, "apbr_frames_unchanged_total");
  ASSERT_GE(before, 0.0);
  // The same camera again: the session is refined and idle, so nothing is rendered. The ping's
  // pong is queued after anything the camera caused, so no frame may come before it.
  client.send(kCamera);
  client.send(R"({"type":"ping","id":"p"})");
  for (int i = 0; i < 16; ++i) {
    const auto message = client.read();
    ASSERT_TRUE(message);
    ASSERT_FALSE(message->binary) << "a frame for an unchanged view";
    if (nlohmann::json::parse(message->data).at("type") == "pong") break;
  }
  EXPECT_EQ(metric(httpGet(port(), "/metrics").body, "apbr_frames_unchanged_total"), before + 1.0);
  // A real change renders again.
  client.send(R"({"type":"camera","id":"moved","eye":[44,-30,30],"target":[12,6,6],"up":[0,0,1]})");
  const auto frame = client.readFrame();
  ASSERT_TRUE(frame);
  EXPECT_TRUE(isRequest(decode(*frame).header.requestId, std::string("moved")));
}

/// Mean over pixels and channels of the squared difference of two 8-bit images, in [0, 1] units.
double meanSquaredDifference(const std::vector<unsigned char>& a, const std::vector<unsigned char>& b) {
  double sum = 0.0;
  for (std::size_t i = 0; i < a.size(); ++i) {
    const double d = (double(a[i]) - double(b[i])) / 255.0;
    sum += d * d;
  }
  return sum / double(a.size());
}

TEST_P(ServerFixture, StillFrameMatchesTheOfflineRenderOfTheSameRequest) {
  constexpr int kEnsembles = 16;
  WsClient client(port());
  startSession(client);
  client.send(R"({"type":"render","mode":"ipbr","estimator":"stochastic","codec":"png","target_quality":{"ensembles":16}})");
  client.send(kCamera);
  const auto still = readFramesUntil(client, [](const DecodedImage& f) {
    return isRequest(f.header.requestId, std::string("cam")) && f.header.still;
  });
  ASSERT_TRUE(still);
  ASSERT_EQ(still->header.codec, apbr::protocol::Codec::Png);
  ASSERT_EQ(still->header.renderer, apbr::protocol::RenderMethod::Ipbr);
  ASSERT_EQ(still->header.ensembles, kEnsembles);
  ASSERT_EQ(still->rgb.size(), std::size_t(48 * 32 * 3));

  // The same request through the renderer's GpuRenderer, twice with independent seeds: the
  // session's defaults (each field's default TF, the store's meshes) and the camera sent.
  using namespace apbr::renderer;
  const ZarrStore store(*dir_ / "data" / "tiny.zarr");
  BrickCache cache(store, std::int64_t{64} << 20);
  const auto& info = store.info();
  std::vector<FieldLayer> layers;
  for (std::size_t f = 0; f < info.fields.size(); ++f)
    layers.push_back({f, defaultTransferFunction(info.fields[f].valueMin, info.fields[f].valueMax,
                                                 info.grid.smallestWorldSpacing())});
  std::vector<TriangleMesh> meshes;
  for (std::size_t m = 0; m < info.meshes.size(); ++m) meshes.push_back(store.readMesh(m));
  Camera camera;
  camera.eye = {40, -30, 30};
  camera.target = {12, 6, 6};
  camera.up = {0, 0, 1};
  // Offline on the server's back end (the GL one on llvmpipe, or the CPU one).
  GpuMemoryAccount account("offline", std::int64_t{256} << 20);
  std::unique_ptr<GpuContext> context;
  std::unique_ptr<Renderer> renderer;
  if (gl()) {
    context = std::make_unique<GpuContext>(GpuContextOptions{GpuPreference::Software});
    renderer = std::make_unique<GpuRenderer>(*context, account);
  } else {
    renderer = std::make_unique<CpuRenderer>(account, 2);
  }
  FrameRequest offlineRequest;
  offlineRequest.scene.bricks = &cache;
  offlineRequest.scene.layers = layers;
  offlineRequest.scene.meshes = meshes;
  offlineRequest.camera = camera;
  FrameSettings& settings = offlineRequest.settings;
  settings.base.width = 48;
  settings.base.height = 32;
  settings.method = Method::Ipbr;
  settings.ensembles = kEnsembles;
  const glm::dvec3 background{apbr::server::kFrameBackground[0], apbr::server::kFrameBackground[1],
                              apbr::server::kFrameBackground[2]};
  std::vector<std::vector<unsigned char>> offline;
  for (std::uint32_t seed : {101u, 202u}) {
    settings.seed = seed;
    offline.push_back(apbr::server::compositeRgb8(renderer->render(offlineRequest), background).pixels);
  }
  // Each image is the mean of N independent ensembles with per-pixel variance s^2, so the
  // difference of two independent ones has expected mean square 2 mean(s^2) / N (plus the same
  // 8-bit rounding in both pairs); the offline pair measures exactly that. The server's frame
  // against one offline render has the same expectation if the two paths render the same
  // thing. Over 4608 pixel channels the two estimates agree to a few percent; a factor of 2
  // (3 dB of PSNR) is far outside that noise and far inside what a wrong camera, TF or
  // background costs.
  const double noise = meanSquaredDifference(offline[0], offline[1]);
  const double server = meanSquaredDifference(still->rgb, offline[0]);
  ASSERT_GT(noise, 0.0) << "the stochastic estimator shows no noise: the test would prove nothing";
  EXPECT_LE(server, 2.0 * noise) << "server PSNR " << -10 * std::log10(server) << " dB, offline pair "
                                 << -10 * std::log10(noise) << " dB";
  EXPECT_GE(server, 0.25 * noise) << "the server's frame is closer to the offline render than chance allows";
}

TEST_P(ServerFixture, PngFrameDecodesLosslessly) {
  // The encoder alone: every 8-bit value survives the round trip exactly.
  apbr::renderer::Image image(17, 5);
  for (std::size_t i = 0; i < image.pixelCount(); ++i)
    for (int c = 0; c < 4; ++c) image.rgba[4 * i + c] = c == 3 ? 1.0f : float((i * 37 + c * 91) % 256) / 255.0f;
  const auto rgb = apbr::server::compositeRgb8(image, {0.0, 0.0, 0.0});
  const auto png = apbr::server::encodePng(rgb);
  ASSERT_GE(png.size(), 8u);
  EXPECT_EQ(png[0], 0x89);
  int width = 0, height = 0;
  EXPECT_EQ(decodePng(png.data(), png.size(), width, height), rgb.pixels);
  EXPECT_EQ(width, 17);
  EXPECT_EQ(height, 5);
}

TEST_P(ServerFixture, PngCodecGivesPngFrames) {
  WsClient client(port());
  startSession(client);
  client.send(R"({"type":"render","id":"png","codec":"png","target_quality":{"ensembles":2}})");
  const auto frame = readFramesUntil(client, [](const DecodedImage& f) { return isRequest(f.header.requestId, std::string("png")); });
  ASSERT_TRUE(frame);
  EXPECT_EQ(frame->header.codec, apbr::protocol::Codec::Png);
  EXPECT_EQ(frame->rgb.size(), std::size_t(frame->header.width * frame->header.height * 3));
  EXPECT_FALSE(blank(*frame));
}

TEST_P(ServerFixture, TwoSessionsAtOnceBothGetFrames) {
  WsClient a(port());
  WsClient b(port());
  startSession(a);
  startSession(b);
  EXPECT_EQ(server()->sessionCount(), 2);
  const auto frameA = a.readFrame();
  const auto frameB = b.readFrame();
  ASSERT_TRUE(frameA);
  ASSERT_TRUE(frameB);
  EXPECT_FALSE(blank(decode(*frameA)));
  EXPECT_FALSE(blank(decode(*frameB)));
}


} // namespace
