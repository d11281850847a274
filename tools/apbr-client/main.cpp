// apbr-client --url ws://HOST:PORT/ws --dataset NAME --script S.json --out DIR [--save png|encoded|none]
// Runs a client script (config/scripts/) against apbr-server: saves every frame received as
// DIR/frame_NNNNN.png (or the received JPEG/PNG bytes), writes DIR/frames.csv, prints a summary.
// Exits 1 with one line naming the problem on any server error, timeout or bad script.
#include "apbr/client/script.hpp"
#include "apbr/client/session.hpp"
#include "apbr/client/statistics.hpp"

#include "apbr/renderer/image.hpp"

#include <CLI/CLI.hpp>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>

namespace {

/// Writes one frame: the bytes as received, or decoded through OpenImageIO and written as PNG
/// (the project's image helpers), which also proves the image decodes.
void saveFrame(const std::filesystem::path& dir, const std::string& save, const apbr::client::FrameRecord& frame,
               std::span<const std::byte> image) {
  char stem[32];
  std::snprintf(stem, sizeof stem, "frame_%05lld", static_cast<long long>(frame.index));
  const std::string extension = frame.header.codec == apbr::protocol::Codec::Png ? ".png" : ".jpg";
  const auto encoded = dir / (save == "encoded" ? std::string(stem) + extension : "." + std::string(stem) + extension);
  {
    std::ofstream out(encoded, std::ios::binary);
    out.write(reinterpret_cast<const char*>(image.data()), static_cast<std::streamsize>(image.size()));
    if (!out) throw std::runtime_error("cannot write " + encoded.string());
  }
  if (save == "encoded") return;
  const auto decoded = apbr::renderer::readImage(encoded.string());
  std::filesystem::remove(encoded);
  apbr::renderer::writeImage(decoded, (dir / (std::string(stem) + ".png")).string());
}

} // namespace

int main(int argc, char** argv) {
  CLI::App app{"Run a client script against apbr-server, saving frames and per-frame figures"};
  std::string url, dataset, scriptPath, out, save = "png", token;
  double connectTimeout = 10.0;
  app.add_option("--url", url, "Server WebSocket URL, ws://HOST:PORT/ws")->required();
  app.add_option("--dataset", dataset, "Dataset to open (a name from the server's list)")->required();
  app.add_option("--script", scriptPath, "Client script (config/scripts/*.json)")->required();
  app.add_option("--out", out, "Output folder: frame_NNNNN.png and frames.csv")->required();
  app.add_option("--save", save, "png (decoded, through OpenImageIO), encoded (the bytes received) or none")
      ->check(CLI::IsMember({"png", "encoded", "none"}));
  app.add_option("--connect-timeout", connectTimeout, "Seconds to connect and handshake")->check(CLI::Range(0.1, 600.0));
  app.add_option("--token", token, "The server's access token (default: $APBR_AUTH_TOKEN; none if unset)");
  CLI11_PARSE(app, argc, argv);

  try {
    auto script = std::make_shared<const apbr::client::Script>(apbr::client::loadScript(scriptPath));
    const std::filesystem::path dir(out);
    std::filesystem::create_directories(dir);
    std::ofstream csv(dir / "frames.csv");
    if (!csv) throw std::runtime_error("cannot write " + (dir / "frames.csv").string());
    csv << apbr::client::frameCsvHeader();

    apbr::client::SessionOptions options;
    options.endpoint = apbr::client::parseUrl(url);
    options.endpoint.token = apbr::client::authToken(token);
    options.dataset = dataset;
    options.script = script;
    options.connectTimeoutSeconds = connectTimeout;
    std::string saveError;
    options.onFrame = [&](const apbr::client::FrameRecord& frame, std::span<const std::byte> image) {
      const std::string_view type = frame.command >= 0 && std::size_t(frame.command) < script->commands.size()
                                        ? apbr::client::commandName(script->commands[std::size_t(frame.command)])
                                        : std::string_view("open");
      csv << apbr::client::frameCsvRow(frame, type);
      if (save == "none" || !saveError.empty()) return;
      try {
        saveFrame(dir, save, frame, image);
      } catch (const std::exception& e) {
        saveError = e.what();
      }
    };
    apbr::client::SessionResult result;
    apbr::client::SessionRunner runner(1);
    runner.addSession(std::move(options), result);
    runner.run();
    csv.flush();

    const double p50 = apbr::client::percentile(result.latenciesMs, 50);
    const double p95 = apbr::client::percentile(result.latenciesMs, 95);
    std::printf("%lld frames, %.1f kB, %.2f s; latency p50 %.1f ms, p95 %.1f ms; longest gap %.3f s; "
                "O-PBR %lld, I-PBR %lld frames\n",
                static_cast<long long>(result.frames), double(result.bytes) / 1e3, result.runSeconds,
                std::isnan(p50) ? 0.0 : p50, std::isnan(p95) ? 0.0 : p95, result.longestGapSeconds,
                static_cast<long long>(result.opbrFrames), static_cast<long long>(result.ipbrFrames));
    if (result.stillTimeouts > 0)
      std::fprintf(stderr, "apbr-client: %lld wait_until_still ran into their timeout\n",
                   static_cast<long long>(result.stillTimeouts));
    if (!saveError.empty()) throw std::runtime_error(saveError);
    if (!result.completed || !result.failure.empty())
      throw std::runtime_error(result.failure.empty() ? "the script did not complete" : result.failure);
    if (!csv) throw std::runtime_error("cannot write " + (dir / "frames.csv").string());
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "apbr-client: %s\n", e.what());
    return 1;
  }
}
