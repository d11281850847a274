// apbr-bench-server-latency: camera message -> first frame received, over a loopback WebSocket
// to an in-process apbr-server (one session), at each size; then the refinement of that view to
// its still frame. Prints latency p50 / p99, render and encode time and bytes per frame, as
// Markdown. Nothing here asserts a time.
//
//   apbr-bench-server-latency [--sizes 512x512,1280x720] [--moves 20] [--mode auto|opbr|ipbr]
//                             [--codec jpeg|png] [--data-root DIR --dataset NAME]
//                             [--resolution-scale-moving 0.5] [--target-ensembles 8 | --target-psnr 40]
//                             [--backend auto|gpu|cpu] [--gpu any|hardware|software]
//                             [--estimator stochastic|expected]
#include "apbr/protocol/frame.hpp"
#include "apbr/renderer/synthetic_scene.hpp"
#include "apbr/server/config.hpp"
#include "apbr/server/server.hpp"

#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
#endif
#include <boost/asio/ip/tcp.hpp>
#include <boost/beast/core.hpp>
#include <boost/beast/websocket.hpp>
#if defined(__GNUC__) && !defined(__clang__)
#pragma GCC diagnostic pop
#endif
#include <CLI/CLI.hpp>
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <numbers>
#include <sstream>
#include <string>
#include <sys/resource.h>
#include <vector>

namespace {

namespace beast = boost::beast;
namespace websocket = beast::websocket;
namespace net = boost::asio;
using tcp = net::ip::tcp;
namespace fs = std::filesystem;
using Clock = std::chrono::steady_clock;

double percentile(std::vector<double> values, double p) {
  if (values.empty()) return 0.0;
  std::sort(values.begin(), values.end());
  // Nearest rank: with 20 moves p99 is the largest, which is what a user notices.
  const auto rank = static_cast<std::size_t>(std::ceil(p / 100.0 * double(values.size())));
  return values[std::clamp<std::size_t>(rank, 1, values.size()) - 1];
}

double mean(const std::vector<double>& values) {
  double sum = 0.0;
  for (double v : values) sum += v;
  return values.empty() ? 0.0 : sum / double(values.size());
}

struct Frame {
  apbr::protocol::FrameHeader header;
  std::size_t bytes = 0;
};

/// A blocking client: every read waits for the next message (the server always answers).
class Client {
public:
  explicit Client(unsigned short port) : ws_(ioc_) {
    beast::get_lowest_layer(ws_).connect(tcp::endpoint(net::ip::make_address("127.0.0.1"), port));
    // As browsers do for WebSockets: without it the camera message written right after an ack
    // waits for the server's delayed ACK of that ack (Nagle), about 40 ms on Linux loopback.
    beast::get_lowest_layer(ws_).socket().set_option(tcp::no_delay(true));
    ws_.handshake("127.0.0.1:" + std::to_string(port), "/ws");
  }
  void send(const std::string& text) {
    ws_.text(true);
    ws_.write(net::buffer(text));
  }
  /// The next frame (acknowledged at once, as a client that draws it would), skipping text;
  /// an error message ends the run.
  Frame frame() {
    for (;;) {
      beast::flat_buffer buffer;
      ws_.read(buffer);
      const std::string data = beast::buffers_to_string(buffer.data());
      if (!ws_.got_binary()) {
        const auto j = nlohmann::json::parse(data);
        if (j.at("type") == "error") throw std::runtime_error("server error: " + j.dump());
        continue;
      }
      const auto decoded =
          apbr::protocol::decodeFrame(std::span(reinterpret_cast<const std::byte*>(data.data()), data.size()));
      send(R"({"type":"ack","frame":)" + std::to_string(decoded.header.frame) + "}");
      return {decoded.header, decoded.image.size()};
    }
  }
  nlohmann::json text(const std::string& type) {
    for (;;) {
      beast::flat_buffer buffer;
      ws_.read(buffer);
      if (ws_.got_binary()) continue;
      auto j = nlohmann::json::parse(beast::buffers_to_string(buffer.data()));
      if (j.at("type") == type) return j;
      if (j.at("type") == "error") throw std::runtime_error("server error: " + j.dump());
    }
  }

private:
  net::io_context ioc_;
  websocket::stream<beast::tcp_stream> ws_;
};

struct SizeResult {
  std::string size;
  std::vector<double> latencyMs;
  std::vector<Frame> moving, still;
  std::vector<double> stillSeconds; // camera to the still frame
  double cpuSeconds = 0.0;          // of the whole process (server and client) over the moves
};

/// User + system CPU seconds of this process so far (every thread: the server's and the client's).
double processCpuSeconds() {
  rusage usage{};
  getrusage(RUSAGE_SELF, &usage);
  auto seconds = [](const timeval& t) { return double(t.tv_sec) + double(t.tv_usec) / 1e6; };
  return seconds(usage.ru_utime) + seconds(usage.ru_stime);
}

void printFrames(const char* what, const std::vector<Frame>& frames) {
  std::vector<double> render, encode, bytes;
  for (const auto& f : frames) {
    render.push_back(f.header.renderMs);
    encode.push_back(f.header.encodeMs);
    bytes.push_back(double(f.bytes));
  }
  if (frames.empty()) return;
  const auto& h = frames.front().header;
  std::printf("| %s | %lldx%lld | %s | %zu | %.1f | %.2f | %.2f | %.0f |\n", what, (long long)h.width,
              (long long)h.height, std::string(apbr::protocol::wireName(h.renderer)).c_str(), frames.size(),
              percentile(render, 50), percentile(encode, 50), percentile(encode, 99), mean(bytes));
}

} // namespace

int main(int argc, char** argv) {
  CLI::App app{"camera -> frame latency of apbr-server over loopback"};
  std::string sizes = "512x512,1280x720", mode = "auto", codec = "jpeg", dataset = "sample";
  std::string dataRoot;
  int moves = 20, targetEnsembles = 8;
  double scale = 0.5, targetPsnr = 0.0;
  bool each = false;
  std::string backend = "auto", gpu = "any", estimator = "stochastic";
  app.add_option("--sizes", sizes, "Comma-separated WxH");
  app.add_option("--moves", moves, "Camera moves per size")->check(CLI::Range(1, 10000));
  app.add_option("--mode", mode, "auto, opbr, ipbr");
  app.add_option("--codec", codec, "jpeg, png");
  app.add_option("--data-root", dataRoot, "Folder of stores (default: the server's sample, generated if absent)");
  app.add_option("--dataset", dataset, "Dataset name under the data root");
  app.add_option("--resolution-scale-moving", scale, "Moving-frame scale")->check(CLI::Range(0.1, 1.0));
  app.add_option("--target-ensembles", targetEnsembles, "Still target")->check(CLI::Range(1, 4096));
  app.add_option("--target-psnr", targetPsnr, "Still target in dB (the renderer's error estimate) instead of ensembles")
      ->check(CLI::Range(1.0, 100.0));
  app.add_option("--backend", backend, "Server back end: auto, gpu, cpu");
  app.add_option("--gpu", gpu, "GL device: any, hardware, software");
  app.add_flag("--each", each, "Print every move's latency, render and encode times, and the still frame's ensembles");
  app.add_option("--estimator", estimator, "I-PBR estimator the session asks for: stochastic, expected");
  CLI11_PARSE(app, argc, argv);
  try {
    if (dataRoot.empty()) {
      // The store apbr-server generates on its first run without arguments.
      const char* xdg = std::getenv("XDG_CACHE_HOME");
      const char* home = std::getenv("HOME");
      const fs::path root = xdg && *xdg ? fs::path(xdg) / "apbr" : fs::path(home ? home : "/tmp") / ".cache" / "apbr";
      if (!fs::exists(root / "sample.zarr")) {
        std::fprintf(stderr, "generating %s\n", (root / "sample.zarr").c_str());
        fs::create_directories(root);
        apbr::renderer::SynthOptions options;
        options.dims = {192, 64, 64}; // as apbr-server's sample
        options.steps = 4;
        options.name = "sample";
        apbr::renderer::writeSyntheticScene(root / "sample.zarr", options, {});
      }
      dataRoot = root.string();
    }
    apbr::server::ServerConfig config;
    config.port = 0;
    config.dataRoots = {dataRoot};
    config.logLevel = "warn";
    config.backend = backend;
    config.gpu = gpu;
    apbr::server::Server server(config);
    server.start(2);

    std::vector<SizeResult> results;
    for (std::stringstream list(sizes); list.good();) {
      std::string size;
      std::getline(list, size, ',');
      int width = 0, height = 0;
      if (std::sscanf(size.c_str(), "%dx%d", &width, &height) != 2) throw std::runtime_error("bad size '" + size + "'");
      Client client(server.port());
      client.send(R"({"type":"hello","protocol":1,"viewport":{"width":)" + std::to_string(width) + R"(,"height":)" +
                  std::to_string(height) + "}}");
      client.text("welcome");
      client.send(R"({"type":"open","dataset":")" + dataset + R"("})");
      const auto opened = client.text("opened");
      client.send(R"({"type":"render","mode":")" + mode + R"(","codec":")" + codec + R"(","estimator":")" + estimator +
                  R"(","resolution_scale_moving":)" + std::to_string(scale) + R"(,"target_quality":)" +
                  (targetPsnr > 0.0 ? R"({"psnr_db":)" + std::to_string(targetPsnr) + "}"
                                    : R"({"ensembles":)" + std::to_string(targetEnsembles) + "}") +
                  "}");
      // Settle: the open's frames up to its still one.
      while (!client.frame().header.still) {
      }
      const auto& camera = opened.at("camera");
      const std::vector<double> eye = camera.at("eye"), target = camera.at("target");
      const double dx = eye[0] - target[0], dy = eye[1] - target[1];
      const double radius = std::hypot(dx, dy), start = std::atan2(dy, dx);
      SizeResult result;
      result.size = size;
      const double cpuBefore = processCpuSeconds();
      for (int m = 0; m < moves; ++m) {
        // An orbit about the target, 3 degrees a move: every move changes the view.
        const double angle = start + (m + 1) * 3.0 * std::numbers::pi / 180.0;
        nlohmann::json message = camera;
        message["type"] = "camera";
        message["id"] = m;
        message["eye"] = {target[0] + radius * std::cos(angle), target[1] + radius * std::sin(angle), eye[2]};
        const auto sent = Clock::now();
        client.send(message.dump());
        int frames = 0;
        for (;;) {
          const Frame f = client.frame();
          const bool answers = f.header.requestId && std::holds_alternative<std::int64_t>(*f.header.requestId) &&
                               std::get<std::int64_t>(*f.header.requestId) == m;
          if (!answers) continue;
          if (result.latencyMs.size() == std::size_t(m)) {
            result.latencyMs.push_back(std::chrono::duration<double, std::milli>(Clock::now() - sent).count());
            result.moving.push_back(f);
          }
          ++frames;
          if (f.header.still) {
            result.still.push_back(f);
            result.stillSeconds.push_back(std::chrono::duration<double>(Clock::now() - sent).count());
            if (each) {
              const auto& first = result.moving.back().header;
              std::fprintf(
                  stderr,
                  "move %d: first frame %.1f ms (render %.1f, encode %.2f), still %.2f s after %d frames, %lld "
                  "ensembles, last render %.1f ms\n",
                  m, result.latencyMs.back(), first.renderMs, first.encodeMs, result.stillSeconds.back(), frames,
                  (long long)f.header.ensembles, f.header.renderMs);
            }
            break;
          }
        }
      }
      result.cpuSeconds = processCpuSeconds() - cpuBefore;
      results.push_back(std::move(result));
    }
    std::printf(
        "\nOne session, loopback, back end %s (gpu %s), mode %s, estimator %s, codec %s, moving scale %.2f, still "
        "target %s, %d moves.\n\n",
        backend.c_str(), gpu.c_str(), mode.c_str(), estimator.c_str(), codec.c_str(), scale,
        (targetPsnr > 0.0 ? std::to_string(targetPsnr) + " dB" : std::to_string(targetEnsembles) + " ensembles")
            .c_str(),
        moves);
    std::printf("| viewport | camera -> first frame p50 ms | p99 ms | camera -> still frame p50 s | CPU s per move |\n"
                "| --- | ---: | ---: | ---: | ---: |\n");
    for (const auto& r : results)
      std::printf("| %s | %.1f | %.1f | %.2f | %.2f |\n", r.size.c_str(), percentile(r.latencyMs, 50),
                  percentile(r.latencyMs, 99), percentile(r.stillSeconds, 50),
                  r.latencyMs.empty() ? 0.0 : r.cpuSeconds / double(r.latencyMs.size()));
    std::printf("\n| frame | size | renderer | frames | render p50 ms | encode p50 ms | encode p99 ms | bytes mean |\n"
                "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: |\n");
    for (const auto& r : results) {
      printFrames("moving (first of a camera)", r.moving);
      printFrames("still (last of a camera)", r.still);
    }
    server.stop();
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "apbr-bench-server-latency: %s\n", e.what());
    return 1;
  }
}
