// The server over real sockets on loopback: HTTP endpoints, the static file guard, and
// WebSocket sessions with a Beast client (protocol/README.md sections 4, 7, 8, 10).
#include "server_harness.hpp"
#include "test_support.hpp"

#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/json_codec.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/cpu_renderer.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/histogram.hpp"
#include "apbr/renderer/transfer_function.hpp"
#include "apbr/renderer/zarr_store.hpp"
#include "apbr/server/frame_encoding.hpp"
#include "apbr/renderer/synthetic_scene.hpp"
#include "apbr/server/config.hpp"
#include "apbr/server/server.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>
#include <OpenImageIO/imageio.h>
#include <turbojpeg.h>

#include <chrono>
#include <fstream>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <sstream>
#include <thread>
#include <tuple>

namespace {

using namespace apbr::test; // the harness: httpGet, WsClient, startSession, metric, kReplyTimeout

/// The back end a fixture's server renders on: the CPU back end (what `auto` takes without a
/// hardware GPU), and the GL back end on llvmpipe asked for by name (--backend gpu --gpu
/// software), so that CI, which has llvmpipe only, keeps the GL path tested.
struct ServerBackend {
  const char* name;
  const char* backend;
  const char* gpu;
};
const ServerBackend kCpuBackend{"Cpu", "cpu", "any"};
const ServerBackend kGlSoftwareBackend{"GlSoftware", "gpu", "software"};

class ServerFixture : public ::testing::TestWithParam<ServerBackend> {
protected:
  static void SetUpTestSuite() {
    dir_ = new apbr::test::TempDir();
    std::filesystem::create_directories(*dir_ / "data");
    std::filesystem::create_directories(*dir_ / "static");
    writeTestStore(*dir_ / "data" / "tiny.zarr", {48, 24, 24}, 1);
    writeTestStore(*dir_ / "data" / "steps.zarr", {32, 16, 16}, 4); // four steps, for playback
    std::ofstream(*dir_ / "static" / "index.html") << "<!doctype html><title>test</title>\n";
    std::ofstream(*dir_ / "secret.txt") << "secret\n";
  }
  static void TearDownTestSuite() {
    for (auto& [name, server] : servers_) delete server;
    servers_.clear();
    delete dir_;
    dir_ = nullptr;
  }

  /// One server per back end, started by the first test that runs on it.
  void SetUp() override {
    if (gl()) {
      REQUIRE_GPU();
    }
    apbr::server::Server*& server = servers_[GetParam().name];
    if (server) return;
    apbr::server::ServerConfig config;
    config.port = 0;
    config.dataRoots = {*dir_ / "data"};
    config.staticRoot = *dir_ / "static";
    config.gpuBudgetMb = 512;
    config.sessionBudgetMb = 128;
    config.maxSessionsPerAddress = 64; // every client is 127.0.0.1; the limit is tested in conformance_test
    config.resolutionScaleMoving = 0.5;
    config.logLevel = "warn";
    config.backend = GetParam().backend;
    config.gpu = GetParam().gpu;
    server = new apbr::server::Server(config);
    server->start(2);
  }

  bool gl() const { return std::string(GetParam().backend) == "gpu"; }
  apbr::server::Server* server() const { return servers_.at(GetParam().name); }
  unsigned short port() const { return server()->port(); }

  static apbr::test::TempDir* dir_;
  static std::map<std::string, apbr::server::Server*> servers_;
};
apbr::test::TempDir* ServerFixture::dir_ = nullptr;
std::map<std::string, apbr::server::Server*> ServerFixture::servers_;

bool isRequest(const apbr::protocol::RequestId& id, const std::string& expected) {
  return id && std::holds_alternative<std::string>(*id) && std::get<std::string>(*id) == expected;
}

const std::string kCamera = R"({"type":"camera","id":"cam","eye":[40,-30,30],"target":[12,6,6],"up":[0,0,1]})";

struct DecodedImage {
  apbr::protocol::FrameHeader header;
  int width = 0;
  int height = 0;
  std::vector<unsigned char> rgb;
};

/// A PNG file's pixels as 8-bit RGB (read back through a temporary file, OpenImageIO's most
/// widely supported input path).
std::vector<unsigned char> decodePng(const unsigned char* data, std::size_t size, int& width, int& height) {
  apbr::test::TempDir dir;
  const auto path = (dir / "frame.png").string();
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
  auto in = OIIO::ImageInput::open(path);
  if (!in) return {};
  const auto& spec = in->spec();
  width = spec.width;
  height = spec.height;
  std::vector<unsigned char> rgb(std::size_t(width) * height * 3);
  if (spec.nchannels != 3 || !in->read_image(0, 0, 0, 3, OIIO::TypeDesc::UINT8, rgb.data())) rgb.clear();
  return rgb;
}

DecodedImage decode(const std::string& message) {
  const auto frame = apbr::protocol::decodeFrame(
      std::span(reinterpret_cast<const std::byte*>(message.data()), message.size()));
  DecodedImage image;
  image.header = frame.header;
  auto* bytes = reinterpret_cast<const unsigned char*>(frame.image.data());
  if (frame.header.codec == apbr::protocol::Codec::Png) {
    image.rgb = decodePng(bytes, frame.image.size(), image.width, image.height);
    return image;
  }
  tjhandle handle = tjInitDecompress();
  int subsampling = 0, colourspace = 0;
  const auto size = static_cast<unsigned long>(frame.image.size());
  if (tjDecompressHeader3(handle, bytes, size, &image.width, &image.height, &subsampling, &colourspace) == 0) {
    image.rgb.resize(std::size_t(image.width) * image.height * 3);
    if (tjDecompress2(handle, bytes, size, image.rgb.data(), image.width, 0, image.height, TJPF_RGB, 0) != 0)
      image.rgb.clear();
  }
  tjDestroy(handle);
  return image;
}

/// Reads frames, acknowledging each (so that flow control never stalls the session), until one
/// satisfies `done`; every frame read is appended to `seen` when given. Nothing on a timeout or
/// after `limit` frames.
std::optional<DecodedImage> readFramesUntil(WsClient& client, const std::function<bool(const DecodedImage&)>& done,
                                            int limit = 64, std::vector<DecodedImage>* seen = nullptr) {
  for (int i = 0; i < limit; ++i) {
    auto frame = client.readFrame();
    if (!frame) return std::nullopt;
    auto decoded = decode(*frame);
    client.send(R"({"type":"ack","frame":)" + std::to_string(decoded.header.frame) + "}");
    if (seen) seen->push_back(decoded);
    if (done(decoded)) return decoded;
  }
  return std::nullopt;
}

bool blank(const DecodedImage& image) {
  if (image.rgb.empty()) return true;
  const auto [lo, hi] = std::minmax_element(image.rgb.begin(), image.rgb.end());
  return *hi - *lo < 16; // JPEG noise on a flat background stays far below this
}

TEST_P(ServerFixture, HealthzAnswersOk) {
  const auto res = httpGet(port(), "/healthz");
  EXPECT_EQ(res.status, 200);
  EXPECT_EQ(res.body, "ok\n");
}

TEST_P(ServerFixture, DatasetsListsTheStoreByFolderName) {
  const auto res = httpGet(port(), "/api/datasets");
  ASSERT_EQ(res.status, 200);
  EXPECT_EQ(res.contentType, "application/json");
  const auto j = nlohmann::json::parse(res.body);
  ASSERT_EQ(j.at("list").size(), 2u);
  std::map<std::string, nlohmann::json> byName;
  for (const auto& d : j["list"]) byName[d.at("name")] = d;
  ASSERT_EQ(byName.count("tiny"), 1u);
  EXPECT_EQ(byName["tiny"].at("dims"), nlohmann::json({48, 24, 24}));
  EXPECT_EQ(byName["steps"].at("steps"), 4);
}

TEST_P(ServerFixture, ServesIndexWithItsMimeType) {
  const auto res = httpGet(port(), "/");
  ASSERT_EQ(res.status, 200);
  EXPECT_EQ(res.contentType, "text/html; charset=utf-8");
  EXPECT_NE(res.body.find("<title>test</title>"), std::string::npos);
  EXPECT_EQ(httpGet(port(), "/missing.js").status, 404);
}

TEST_P(ServerFixture, StaticServerRefusesDotDot) {
  for (const char* target : {"/../secret.txt", "/a/../../secret.txt", "/%2e%2e/secret.txt", "/..%2fsecret.txt"}) {
    const auto res = httpGet(port(), target);
    EXPECT_EQ(res.status, 400) << target;
    EXPECT_EQ(res.body.find("secret\n"), std::string::npos) << target;
  }
}

TEST_P(ServerFixture, StaticServerRefusesAbsolutePath) {
  const std::string secret = (*dir_ / "secret.txt").string();
  for (const std::string& target : {"/" + secret, "/%2F" + secret.substr(1), std::string("//etc/passwd")}) {
    const auto res = httpGet(port(), target);
    EXPECT_EQ(res.status, 400) << target;
    EXPECT_EQ(res.body.find("secret\n"), std::string::npos) << target;
  }
}

TEST_P(ServerFixture, StaticServerRefusesSymlinkOutOfRoot) {
  std::error_code ec;
  std::filesystem::create_symlink(*dir_ / "secret.txt", *dir_ / "static" / "link.txt", ec);
  if (ec) GTEST_SKIP() << "cannot create a symlink: " << ec.message();
  const auto res = httpGet(port(), "/link.txt");
  EXPECT_EQ(res.status, 403);
}

TEST_P(ServerFixture, MetricsAreInPrometheusTextFormat) {
  const auto res = httpGet(port(), "/metrics");
  ASSERT_EQ(res.status, 200);
  for (const char* name : {"apbr_sessions ", "apbr_frames_sent_total ", "apbr_bytes_sent_total ", "apbr_errors_total ",
                           "apbr_render_seconds_count ", "apbr_gpu_budget_used_bytes "})
    EXPECT_NE(res.body.find(std::string("\n") + name), std::string::npos) << name;
}

TEST_P(ServerFixture, StatsAndMetricsNameTheBackEnd) {
  WsClient client(port());
  startSession(client);
  client.send(kCamera);
  ASSERT_TRUE(client.readFrame()); // the back end is known once a frame is rendered
  client.send(R"({"type":"stats_request","id":"s"})");
  const auto stats = client.readText("stats");
  ASSERT_TRUE(stats);
  const std::string expected = gl() ? "gl" : "cpu";
  EXPECT_EQ(stats->at("backend"), expected);
  const auto res = httpGet(port(), "/metrics");
  ASSERT_EQ(res.status, 200);
  EXPECT_EQ(metric(res.body, "apbr_render_backend{backend=\"" + expected + "\"}"), 1.0) << res.body;
  EXPECT_EQ(metric(res.body, std::string("apbr_render_backend{backend=\"") + (gl() ? "cpu" : "gl") + "\"}"), 0.0);
}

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

TEST_P(ServerFixture, BadMessagesGetErrorsAndTheSessionGoesOn) {
  WsClient client(port());
  startSession(client);
  auto first = client.readFrame();
  ASSERT_TRUE(first);
  client.send(R"({"type":"ack","frame":)" + std::to_string(decode(*first).header.frame) + "}");
  const std::pair<std::string, std::string> cases[] = {
      {"{not json", "bad_json"},
      {R"({"type":"teleport","id":7})", "unknown_type"},
      {R"({"type":"camera","id":8,"eye":[1,2,3],"target":[0,0,0],"zoom":2})", "unknown_field"},
      {R"({"type":"camera","id":9,"eye":[1,1,1],"target":[1,1,1]})", "bad_value"},
      {R"({"type":"hello","id":10,"protocol":1,"viewport":{"width":8,"height":8}})", "duplicate_hello"},
      {R"({"type":"ack","id":11,"frame":99})", "out_of_range"},
  };
  for (const auto& [text, code] : cases) {
    client.send(text);
    const auto error = client.readText("error");
    ASSERT_TRUE(error) << text;
    EXPECT_EQ(error->at("code"), code) << text;
    EXPECT_EQ(error->at("fatal"), false) << text;
  }
  // readText skipped the open's refinement frames without acknowledging them: ack them all,
  // or flow control holds the next frame back (README 8).
  client.send(R"({"type":"stats_request","id":"s"})");
  const auto stats = client.readText("stats");
  ASSERT_TRUE(stats);
  if (stats->at("frames_sent").get<std::int64_t>() > 0)
    client.send(R"({"type":"ack","frame":)" + stats->at("frames_sent").dump() + "}");
  client.send(kCamera);
  // The open's refinement frames come first; a client acks every frame it draws.
  const auto image = readFramesUntil(client, [](const DecodedImage& f) { return isRequest(f.header.requestId, std::string("cam")); });
  ASSERT_TRUE(image);
  EXPECT_FALSE(blank(*image));
}

TEST_P(ServerFixture, ErrorRepliesCarryTheRequestId) {
  WsClient client(port());
  client.send(R"({"type":"open","id":"before-hello","dataset":"tiny"})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "hello_required");
  EXPECT_EQ(error->at("request_id"), "before-hello");
}

TEST_P(ServerFixture, UnknownDatasetIsReported) {
  WsClient client(port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  client.send(R"({"type":"open","id":5,"dataset":"nonexistent"})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "unknown_dataset");
  EXPECT_EQ(error->at("request_id"), 5);
  client.send(R"({"type":"ping","id":6})"); // the session goes on
  EXPECT_TRUE(client.readText("pong"));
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

TEST_P(ServerFixture, OpenSendsOneHistogramPerFieldCountingEveryVoxel) {
  WsClient client(port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  const auto datasets = client.readText("datasets");
  ASSERT_TRUE(datasets);
  nlohmann::json tiny;
  for (const auto& d : datasets->at("list"))
    if (d.at("name") == "tiny") tiny = d;
  client.send(kOpen);
  ASSERT_TRUE(client.readText("opened"));
  const std::int64_t voxels = 48 * 24 * 24; // the synthetic scene has no missing voxels
  for (const auto& field : tiny.at("fields")) {
    const auto histogram = client.readText("histogram");
    ASSERT_TRUE(histogram);
    EXPECT_EQ(histogram->at("field"), field.at("name"));
    EXPECT_EQ(histogram->at("request_id"), 2);
    EXPECT_EQ(histogram->at("step"), 0);
    EXPECT_EQ(histogram->at("bins").size(), 256u);
    EXPECT_EQ(histogram->at("range"), field.at("range"));
    std::int64_t sum = 0;
    for (const auto& n : histogram->at("bins")) sum += n.get<std::int64_t>();
    EXPECT_EQ(sum, voxels) << field.at("name");
  }
}

TEST_P(ServerFixture, HistogramRequestBinsNestInTheFinerOnes) {
  WsClient client(port());
  startSession(client);
  client.send(R"({"type":"histogram_request","id":"h","field":"no-such-field","bins":16})");
  const auto unknown = client.readText("error");
  ASSERT_TRUE(unknown);
  EXPECT_EQ(unknown->at("code"), "bad_value");
  EXPECT_EQ(unknown->at("request_id"), "h");
  // The field names of the store, in order.
  const apbr::renderer::ZarrStore store(*dir_ / "data" / "tiny.zarr");
  const std::string name = store.info().fields[0].name;
  client.send(R"({"type":"histogram_request","id":"fine","field":")" + name + R"(","bins":256})");
  client.send(R"({"type":"histogram_request","id":"coarse","field":")" + name + R"(","step":0,"bins":16})");
  std::optional<nlohmann::json> fine, coarse;
  for (int i = 0; i < 8 && !(fine && coarse); ++i) {
    auto h = client.readText("histogram");
    ASSERT_TRUE(h);
    if (h->at("request_id") == "fine") fine = h;
    if (h->at("request_id") == "coarse") coarse = h;
  }
  ASSERT_TRUE(fine && coarse);
  ASSERT_EQ(coarse->at("bins").size(), 16u);
  // Equal-width bins over one range: each coarse bin holds exactly 16 fine ones.
  for (std::size_t b = 0; b < 16; ++b) {
    std::int64_t sum = 0;
    for (std::size_t k = 0; k < 16; ++k) sum += fine->at("bins")[16 * b + k].get<std::int64_t>();
    EXPECT_EQ(coarse->at("bins")[b].get<std::int64_t>(), sum) << "bin " << b;
  }
  client.send(R"({"type":"histogram_request","id":"late","field":")" + name + R"(","step":3})");
  const auto late = client.readText("error");
  ASSERT_TRUE(late);
  EXPECT_EQ(late->at("code"), "out_of_range");
}

TEST_P(ServerFixture, PlaybackAdvancesTheStepsAndStopsOnTheLast) {
  WsClient client(port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  client.send(R"({"type":"open","id":2,"dataset":"steps"})");
  ASSERT_TRUE(client.readText("opened"));
  client.send(R"({"type":"render","mode":"opbr","target_quality":{"ensembles":2}})");
  client.send(R"({"type":"time","id":"play","play":true,"rate":8,"loop":false})");
  std::vector<DecodedImage> seen;
  const auto last = readFramesUntil(
      client, [](const DecodedImage& f) { return f.header.still && f.header.step == 3; }, 64, &seen);
  ASSERT_TRUE(last) << seen.size() << " frames, none still at step 3";
  std::int64_t previous = 0;
  int playing = 0;
  for (const auto& frame : seen) {
    if (!isRequest(frame.header.requestId, std::string("play"))) continue;
    ++playing;
    EXPECT_GE(frame.header.step, previous) << "frame " << frame.header.frame; // no loop: never back
    previous = frame.header.step;
  }
  EXPECT_GE(playing, 2);
  client.send(R"({"type":"stats_request","id":"s"})");
  const auto stats = client.readText("stats");
  ASSERT_TRUE(stats);
  EXPECT_EQ(stats->at("step"), 3);
  EXPECT_GE(stats->at("steps_skipped").get<std::int64_t>(), 0);
}

TEST_P(ServerFixture, ScriptRunsItsCommandsInOrder) {
  WsClient client(port());
  startSession(client);
  client.send(R"({"type":"script","id":"s1","commands":[
      {"type":"render","target_quality":{"ensembles":2}},
      {"type":"camera","eye":[40,-30,30],"target":[12,6,6],"up":[0,0,1]},
      {"type":"wait_until_still","timeout_seconds":60},
      {"type":"camera","eye":[44,-30,30],"target":[12,6,6],"up":[0,0,1]}]})");
  std::optional<nlohmann::json> done;
  std::vector<std::int64_t> commands;
  for (int i = 0; i < 128 && !done; ++i) {
    const auto message = client.read();
    ASSERT_TRUE(message);
    if (message->binary) {
      const auto frame = decode(message->data);
      client.send(R"({"type":"ack","frame":)" + std::to_string(frame.header.frame) + "}");
      if (frame.header.scriptCommand) {
        EXPECT_TRUE(isRequest(frame.header.requestId, std::string("s1")));
        commands.push_back(*frame.header.scriptCommand);
      }
      continue;
    }
    const auto j = nlohmann::json::parse(message->data);
    if (j.at("type") == "script_done") done = j;
  }
  ASSERT_TRUE(done);
  EXPECT_EQ(done->at("status"), "completed");
  EXPECT_EQ(done->at("commands_run"), 4);
  EXPECT_EQ(done->at("frames").get<std::size_t>(), commands.size());
  ASSERT_FALSE(commands.empty());
  EXPECT_TRUE(std::is_sorted(commands.begin(), commands.end()));
  // The render command's frame may come first; the first camera's frames must be there, and the
  // last camera's first frame ends the script.
  EXPECT_NE(std::find(commands.begin(), commands.end(), 1), commands.end());
  EXPECT_EQ(commands.back(), 3);
}

TEST_P(ServerFixture, ScriptCommandThatFailsEndsTheScript) {
  WsClient client(port());
  startSession(client);
  client.send(R"({"type":"script","id":"bad","commands":[{"type":"render","lr":3},{"type":"time","step":5}]})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "out_of_range");
  EXPECT_EQ(error->at("request_id"), "bad");
  EXPECT_EQ(error->at("message").get<std::string>().rfind("script.commands[1]: ", 0), 0u) << error->at("message");
  const auto done = client.readText("script_done");
  ASSERT_TRUE(done);
  EXPECT_EQ(done->at("status"), "failed");
  EXPECT_EQ(done->at("commands_run"), 1);
}

TEST_P(ServerFixture, NewMessageCancelsARunningScript) {
  WsClient client(port());
  startSession(client);
  client.send(R"({"type":"script","id":"long","commands":[{"type":"wait","seconds":600}]})");
  client.send(R"({"type":"render","id":"me","lr":3})");
  const auto done = client.readText("script_done");
  ASSERT_TRUE(done);
  EXPECT_EQ(done->at("request_id"), "long");
  EXPECT_EQ(done->at("status"), "cancelled");
}

void ipbrBeyondTheBudgetFallsBackToOpbr(const ServerBackend& backend) {
  // Bricks of 8 voxels: many small (field, brick) slots, about 4 MB in all for both fields,
  // against a 1 MiB session budget (the smallest the configuration takes).
  apbr::test::TempDir dir;
  apbr::renderer::SynthOptions options;
  options.dims = {160, 64, 64};
  options.steps = 1;
  options.brickSize = 8;
  options.threads = 2;
  apbr::renderer::StoreWriteOptions storeOptions;
  storeOptions.threads = 2;
  std::filesystem::create_directories(dir / "data");
  apbr::renderer::writeSyntheticScene(dir / "data" / "big.zarr", options, storeOptions);
  apbr::server::ServerConfig config;
  config.port = 0;
  config.dataRoots = {dir / "data"};
  config.gpuBudgetMb = 1;
  config.sessionBudgetMb = 1;
  config.logLevel = "err";
  config.backend = backend.backend;
  config.gpu = backend.gpu;
  apbr::server::Server server(config);
  server.start(1);
  WsClient client(server.port());
  client.send(R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":32,"height":24}})");
  ASSERT_TRUE(client.readText("welcome"));
  client.send(R"({"type":"open","id":2,"dataset":"big"})");
  ASSERT_TRUE(client.readText("opened"));
  client.send(R"({"type":"render","id":"force","mode":"ipbr","target_quality":{"ensembles":2}})");
  std::optional<nlohmann::json> error;
  std::vector<DecodedImage> frames;
  for (int i = 0; i < 64 && (!error || frames.empty()); ++i) {
    const auto message = client.read();
    ASSERT_TRUE(message);
    if (message->binary) {
      frames.push_back(decode(message->data));
      client.send(R"({"type":"ack","frame":)" + std::to_string(frames.back().header.frame) + "}");
      continue;
    }
    const auto j = nlohmann::json::parse(message->data);
    if (j.at("type") == "error") {
      EXPECT_FALSE(error) << "budget_exceeded is answered once: " << j.dump();
      error = j;
    }
  }
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "budget_exceeded");
  EXPECT_EQ(error->at("fatal"), false);
  // README 5.7: O-PBR renders meanwhile, and the session goes on.
  ASSERT_FALSE(frames.empty());
  EXPECT_EQ(frames.back().header.renderer, apbr::protocol::RenderMethod::Opbr);
  client.send(R"({"type":"stats_request","id":"s"})");
  const auto stats = client.readText("stats");
  ASSERT_TRUE(stats);
  EXPECT_GT(stats->at("s_d_bytes").get<std::int64_t>(), stats->at("budget_bytes").get<std::int64_t>())
      << "the dataset must not fit the budget for this test to mean anything";
  EXPECT_EQ(stats->at("renderer"), "opbr");
}

TEST(ServerBudget, IpbrBeyondTheSessionBudgetIsAnsweredOnceAndFallsBackToOpbrOnCpu) {
  ipbrBeyondTheBudgetFallsBackToOpbr(kCpuBackend);
}

TEST(ServerBudget, IpbrBeyondTheSessionBudgetIsAnsweredOnceAndFallsBackToOpbrOnGlSoftware) {
  REQUIRE_GPU();
  ipbrBeyondTheBudgetFallsBackToOpbr(kGlSoftwareBackend);
}

TEST_P(ServerFixture, DisconnectMidFrameLeavesNoGpuMemoryCharged) {
  {
    WsClient client(port());
    startSession(client);
    client.send(kCamera);
    client.drop(); // a render is in flight or queued
  }
  // The server notices the closed socket and frees the session's memory on the render thread.
  const auto deadline = std::chrono::steady_clock::now() + kReplyTimeout;
  while ((server()->sessionCount() != 0 || server()->gpuBytesUsed() != 0) && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(20ms);
  EXPECT_EQ(server()->sessionCount(), 0);
  EXPECT_EQ(server()->gpuBytesUsed(), 0);
}

/// A second server with its own small limits, over the same data, for admission and timeouts.
std::unique_ptr<apbr::server::Server> smallServer(const std::filesystem::path& dataRoot, int maxSessions,
                                                  double idleTimeoutSeconds) {
  apbr::server::ServerConfig config;
  config.port = 0;
  config.dataRoots = {dataRoot};
  config.maxSessions = maxSessions;
  config.idleTimeoutSeconds = idleTimeoutSeconds;
  config.gpuBudgetMb = 64;
  config.sessionBudgetMb = 64;
  config.maxSessionsPerAddress = 64;
  config.logLevel = "warn";
  auto server = std::make_unique<apbr::server::Server>(config);
  server->start(1);
  return server;
}

TEST_P(ServerFixture, ClosedSessionReleasesTheGpuMemoryItHeld) {
  {
    WsClient client(port());
    startSession(client);
    ASSERT_TRUE(client.readFrame());
    // The session's renderer keeps its buffers between frames, charged to its account.
    EXPECT_GT(server()->gpuBytesUsed(), 0);
  }
  const auto deadline = std::chrono::steady_clock::now() + kReplyTimeout;
  while ((server()->sessionCount() != 0 || server()->gpuBytesUsed() != 0) && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(20ms);
  EXPECT_EQ(server()->gpuBytesUsed(), 0);
}

TEST_P(ServerFixture, VersionMismatchIsFatal) {
  WsClient client(port());
  client.send(R"({"type":"hello","id":1,"protocol":2,"viewport":{"width":8,"height":8}})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "version_mismatch");
  EXPECT_EQ(error->at("fatal"), true);
  EXPECT_FALSE(client.read()); // the server closed the connection
  EXPECT_EQ(client.closeReason().code, 1008);
  EXPECT_EQ(std::string(client.closeReason().reason.data(), client.closeReason().reason.size()), "version_mismatch");
}

TEST_P(ServerFixture, OversizedMessageIsTooLargeThenClosed) {
  WsClient client(port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  (void)client.trySend(R"({"type":"ping","id":"x","pad":")" + std::string(std::size_t{1} << 20, 'a') + "\"}");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "too_large");
  EXPECT_EQ(error->at("fatal"), true);
  EXPECT_FALSE(client.read());
  EXPECT_EQ(client.closeReason().code, 1009);
}

TEST_P(ServerFixture, MessagesOverTheRateLimitAreDropped) {
  WsClient client(port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  const int limit = static_cast<int>(apbr::protocol::Limits{}.maxMessagesPerSecond);
  for (int i = 0; i < limit + 10; ++i) client.send(R"({"type":"ping"})");
  // The hello counts too: at most limit - 1 pongs, then one rate_limited error.
  int pongs = 0;
  std::optional<nlohmann::json> error;
  for (int i = 0; i < limit + 10 && !error; ++i) {
    const auto message = client.read();
    ASSERT_TRUE(message);
    auto j = nlohmann::json::parse(message->data);
    if (j.at("type") == "pong") ++pongs;
    else if (j.at("type") == "error") error = j;
  }
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "rate_limited");
  EXPECT_LE(pongs, limit - 1);
}

TEST_P(ServerFixture, SessionBeyondMaxSessionsIsRefused) {
  auto server = smallServer(*dir_ / "data", 1, 600.0);
  WsClient first(server->port());
  first.send(kHello);
  ASSERT_TRUE(first.readText("welcome"));
  WsClient second(server->port());
  second.send(kHello);
  const auto error = second.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "server_full");
  EXPECT_EQ(error->at("fatal"), true);
  EXPECT_EQ(server->sessionCount(), 1);
}

TEST_P(ServerFixture, IdleSessionIsClosed) {
  auto server = smallServer(*dir_ / "data", 4, 0.2);
  WsClient client(server->port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  const auto warning = client.readText("error");
  ASSERT_TRUE(warning);
  EXPECT_EQ(warning->at("code"), "idle_timeout");
  EXPECT_EQ(warning->at("fatal"), false);
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "idle_timeout");
  EXPECT_EQ(error->at("fatal"), true);
  EXPECT_FALSE(client.read());
  EXPECT_EQ(client.closeReason().code, 1000);
}

TEST(ServerConfig, UnknownKeyIsAnError) {
  apbr::server::ServerConfig config;
  EXPECT_THROW(apbr::server::applyConfigJson(nlohmann::json{{"prot", 80}}, ".", config), apbr::server::ConfigError);
  EXPECT_THROW(apbr::server::applyConfigJson(nlohmann::json{{"port", "80"}}, ".", config), apbr::server::ConfigError);
  apbr::server::applyConfigJson(nlohmann::json{{"port", 0}, {"data_roots", {"d"}}}, "/base", config);
  EXPECT_EQ(config.port, 0);
  ASSERT_EQ(config.dataRoots.size(), 1u);
  EXPECT_EQ(config.dataRoots[0], std::filesystem::path("/base/d"));
}

TEST(ServerConfig, BackendAndGpuAreCheckedWithAClearError) {
  for (const auto& [key, value, message] :
       {std::tuple{"backend", "vulkan", "backend must be one of auto, gpu, cpu (got 'vulkan')"},
        std::tuple{"gpu", "llvmpipe", "gpu must be one of any, hardware, software (got 'llvmpipe')"}}) {
    apbr::server::ServerConfig config;
    apbr::server::applyConfigJson(nlohmann::json{{key, value}}, ".", config);
    try {
      config.validate();
      ADD_FAILURE() << key << " '" << value << "' was accepted";
    } catch (const apbr::server::ConfigError& e) {
      EXPECT_NE(std::string(e.what()).find(message), std::string::npos) << e.what();
    }
  }
  apbr::server::ServerConfig config;
  apbr::server::applyConfigJson(nlohmann::json{{"backend", "cpu"}, {"gpu", "software"}}, ".", config);
  EXPECT_NO_THROW(config.validate());
  EXPECT_EQ(config.backend, "cpu");
  EXPECT_EQ(apbr::server::ServerConfig{}.backend, "auto") << "auto is the default";
}

TEST(ServerConfig, ShippedConfigLoads) {
  apbr::server::ServerConfig config;
  apbr::server::applyConfigFile(apbr::test::sourceDir() / "config" / "server.json", config);
  EXPECT_NO_THROW(config.validate());
}

INSTANTIATE_TEST_SUITE_P(Backends, ServerFixture, ::testing::Values(kCpuBackend, kGlSoftwareBackend),
                         [](const ::testing::TestParamInfo<ServerBackend>& param) { return std::string(param.param.name); });

} // namespace
