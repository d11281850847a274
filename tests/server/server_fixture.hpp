#pragma once
// What the server's socket test files share (server_test.cpp, server_frames_test.cpp,
// server_sessions_test.cpp): a fixture that runs each case on both back ends with one server per
// back end, frame decoding (JPEG and PNG), reading frames until one matches, and a second server
// with small limits.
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


namespace apbr::test {


/// The back end a fixture's server renders on: the CPU back end (what `auto` takes without a
/// hardware GPU), and the GL back end on llvmpipe asked for by name (--backend gpu --gpu
/// software), so that CI, which has llvmpipe only, keeps the GL path tested. `cpuTurn`: the CPU
/// back end's frames take turns on the thread pool (config cpu_turn).
struct ServerBackend {
  const char* name;
  const char* backend;
  const char* gpu;
  bool cpuTurn = false;
};
inline const ServerBackend kCpuBackend{"Cpu", "cpu", "any"};
inline const ServerBackend kCpuTurnBackend{"CpuTurn", "cpu", "any", true};
inline const ServerBackend kGlSoftwareBackend{"GlSoftware", "gpu", "software"};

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
    config.cpuTurn = GetParam().cpuTurn;
    server = new apbr::server::Server(config);
    server->start(2);
  }

  bool gl() const { return std::string(GetParam().backend) == "gpu"; }
  apbr::server::Server* server() const { return servers_.at(GetParam().name); }
  unsigned short port() const { return server()->port(); }

  inline static apbr::test::TempDir* dir_ = nullptr;
  inline static std::map<std::string, apbr::server::Server*> servers_;
};

inline bool isRequest(const apbr::protocol::RequestId& id, const std::string& expected) {
  return id && std::holds_alternative<std::string>(*id) && std::get<std::string>(*id) == expected;
}

inline const std::string kCamera = R"({"type":"camera","id":"cam","eye":[40,-30,30],"target":[12,6,6],"up":[0,0,1]})";

struct DecodedImage {
  apbr::protocol::FrameHeader header;
  int width = 0;
  int height = 0;
  std::vector<unsigned char> rgb;
};

/// A PNG file's pixels as 8-bit RGB (read back through a temporary file, OpenImageIO's most
/// widely supported input path).
inline std::vector<unsigned char> decodePng(const unsigned char* data, std::size_t size, int& width, int& height) {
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

inline DecodedImage decode(const std::string& message) {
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
inline std::optional<DecodedImage> readFramesUntil(WsClient& client, const std::function<bool(const DecodedImage&)>& done,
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

inline bool blank(const DecodedImage& image) {
  if (image.rgb.empty()) return true;
  const auto [lo, hi] = std::minmax_element(image.rgb.begin(), image.rgb.end());
  return *hi - *lo < 16; // JPEG noise on a flat background stays far below this
}

/// A second server with its own small limits, over the same data, for admission and timeouts.
inline std::unique_ptr<apbr::server::Server> smallServer(const std::filesystem::path& dataRoot, int maxSessions,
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

} // namespace apbr::test
