// apbr-server [--config FILE] [--port P] [--bind ADDR] [--data-root DIR]... [one flag per config key]
// With no data roots it serves the embedded sample, generated on first run into
// ${XDG_CACHE_HOME:-~/.cache}/apbr/sample.zarr.
#include "apbr/renderer/synthetic_scene.hpp"
#include "apbr/server/config.hpp"
#include "apbr/server/server.hpp"

#include <CLI/CLI.hpp>
#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <functional>
#include <iostream>
#include <memory>
#include <optional>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>
#include <string>
#include <vector>

namespace {

std::filesystem::path cacheDirectory() {
  if (const char* xdg = std::getenv("XDG_CACHE_HOME"); xdg && *xdg) return std::filesystem::path(xdg) / "apbr";
  if (const char* home = std::getenv("HOME"); home && *home) return std::filesystem::path(home) / ".cache" / "apbr";
  throw apbr::server::ConfigError("neither XDG_CACHE_HOME nor HOME is set: give --data-root");
}

/// The sample's folder (the data root), generating the store on first run.
std::filesystem::path ensureSample() {
  const auto root = cacheDirectory();
  const auto store = root / "sample.zarr";
  if (std::filesystem::exists(store)) return root;
  std::filesystem::create_directories(root);
  apbr::renderer::SynthOptions options;
  // Small enough to generate in seconds and to render interactively on llvmpipe.
  options.dims = {192, 64, 64};
  options.steps = 4;
  options.name = "sample";
  apbr::renderer::StoreWriteOptions storeOptions;
  int lastPercent = -1;
  storeOptions.progress = [&](std::int64_t done, std::int64_t total) {
    const int percent = total > 0 ? static_cast<int>(100 * done / total) : 100;
    if (percent == lastPercent) return;
    lastPercent = percent;
    std::fprintf(stderr, "\rgenerating the sample dataset %s: %3d%%", store.c_str(), percent);
    std::fflush(stderr);
  };
  apbr::renderer::writeSyntheticScene(store, options, storeOptions);
  std::fprintf(stderr, "\n");
  return root;
}

/// The flags of the config keys. Each is read into an optional and applied after the config
/// file, so that a flag wins over the file and the file over the defaults.
class ConfigFlags {
public:
  explicit ConfigFlags(CLI::App& app) : app_(app) {}

  /// A flag for `field`, read as T (a string for paths).
  template <typename T, typename Field>
  void add(const std::string& name, Field apbr::server::ServerConfig::*field, const std::string& description) {
    auto value = std::make_shared<std::optional<T>>();
    app_.add_option(name, *value, description);
    apply_.push_back([value, field](apbr::server::ServerConfig& config) {
      if (*value) config.*field = **value;
    });
  }
  /// A repeatable flag for a list key: given at least once, it replaces the file's list.
  template <typename Field>
  void addList(const std::string& name, Field apbr::server::ServerConfig::*field, const std::string& description) {
    auto values = std::make_shared<std::vector<std::string>>();
    app_.add_option(name, *values, description);
    apply_.push_back([values, field](apbr::server::ServerConfig& config) {
      if (!values->empty()) (config.*field).assign(values->begin(), values->end());
    });
  }
  /// A repeatable ADDRESS=SHARE flag for render_shares: given at least once, it replaces the
  /// file's shares; a value that is not ADDRESS=NUMBER is a ConfigError.
  void addShares(const std::string& name, const std::string& description) {
    auto values = std::make_shared<std::vector<std::string>>();
    app_.add_option(name, *values, description);
    apply_.push_back([values, name](apbr::server::ServerConfig& config) {
      if (values->empty()) return;
      config.renderShares.clear();
      for (const auto& value : *values) {
        const auto equals = value.rfind('=');
        double share = 0.0;
        std::size_t used = 0;
        try {
          if (equals != std::string::npos) share = std::stod(value.substr(equals + 1), &used);
        } catch (const std::exception&) {
          used = 0;
        }
        if (equals == std::string::npos || equals == 0 || used == 0 || used != value.size() - equals - 1)
          throw apbr::server::ConfigError(name + ": expected ADDRESS=SHARE, got '" + value + "'");
        config.renderShares[value.substr(0, equals)] = share;
      }
    });
  }
  void applyTo(apbr::server::ServerConfig& config) const {
    for (const auto& apply : apply_) apply(config);
  }

private:
  CLI::App& app_;
  std::vector<std::function<void(apbr::server::ServerConfig&)>> apply_;
};

void addConfigFlags(ConfigFlags& flags) {
  using C = apbr::server::ServerConfig;
  flags.add<std::string>("--bind", &C::bind, "Address to listen on");
  flags.add<int>("--port", &C::port, "Port (0: pick a free one)");
  flags.addList("--data-root", &C::dataRoots, "Folder whose stores are the datasets (repeatable)");
  flags.add<std::int64_t>("--gpu-budget-mb", &C::gpuBudgetMb, "GPU memory for all sessions, MiB");
  flags.add<std::int64_t>("--session-budget-mb", &C::sessionBudgetMb, "GPU memory per session, MiB");
  flags.add<int>("--max-sessions", &C::maxSessions, "Most sessions at once");
  flags.add<double>("--idle-timeout-s", &C::idleTimeoutSeconds, "Warn, then close a session silent for this long");
  flags.add<double>("--hello-timeout-s", &C::helloTimeoutSeconds, "Close a connection that sends no hello for this long");
  flags.add<int>("--jpeg-quality-moving", &C::jpegQualityMoving, "JPEG quality while the view moves");
  flags.add<int>("--jpeg-quality-still", &C::jpegQualityStill, "JPEG quality when still");
  flags.add<double>("--resolution-scale-moving", &C::resolutionScaleMoving,
                    "Fraction of the width and height rendered while the view moves (0.1..1)");
  flags.add<std::int64_t>("--particle-cache-mb", &C::particleCacheMb,
                          "Host RAM for each session's cached particle sets, MiB");
  flags.add<std::int64_t>("--brick-cache-mb", &C::brickCacheMb,
                          "Host RAM for each open dataset's brick cache, shared by its sessions, MiB");
  flags.add<double>("--dataset-rescan-s", &C::datasetRescanSeconds,
                    "Scan the data roots again when asked after this many seconds (0: never)");
  flags.add<std::int64_t>("--max-message-bytes", &C::maxMessageBytes, "Largest client message");
  flags.add<int>("--max-unacked-frames", &C::maxUnackedFrames, "Frames in flight per session");
  flags.add<int>("--max-messages-per-second", &C::maxMessagesPerSecond, "Messages a session may send in any second");
  flags.add<int>("--max-image-size", &C::maxImageSize, "Largest frame width or height, pixels");
  flags.add<int>("--max-sessions-per-address", &C::maxSessionsPerAddress,
                 "WebSocket connections at once per client address (0: half the sessions the budgets admit)");
  flags.add<bool>("--trust-forwarded-for", &C::trustForwardedFor,
                  "true: the client address is X-Forwarded-For's first (only behind a proxy that sets it)");
  flags.addList("--allowed-origin", &C::allowedOrigins,
                "Origin whose pages may connect, e.g. https://viz.example.org, or * (repeatable)");
  flags.add<std::string>("--auth-token-file", &C::authTokenFile,
                         "File holding the token clients must present (or APBR_AUTH_TOKEN)");
  flags.add<std::string>("--tls-cert-file", &C::tlsCertFile,
                         "PEM certificate chain: serve HTTPS and WSS only (with --tls-key-file)");
  flags.add<std::string>("--tls-key-file", &C::tlsKeyFile, "PEM private key of --tls-cert-file");
  flags.add<std::string>("--static-root", &C::staticRoot, "Folder of the web client's files");
  flags.add<std::string>("--log-level", &C::logLevel, "trace, debug, info, warn, err, critical, off");
  flags.add<std::string>("--backend", &C::backend,
                         "Render back end: auto (GL on a hardware GPU, else cpu), gpu (GL) or cpu");
  flags.add<std::string>("--gpu", &C::gpu, "GL device: any, hardware or software (llvmpipe; asked for by name)");
  flags.add<bool>("--lod", &C::lod, "Levels of detail: true (the level the view needs) or false (level 0 always)");
  flags.add<int>("--render-workers", &C::renderWorkers,
                 "Sessions rendering at once, 0..64 (0: one per session up to 8; GL: taking turns on one context)");
  flags.add<double>("--slice-deadline-ms", &C::sliceDeadlineMs,
                    "GL: how long a frame holds the shared context before handing it over, ms (1..10000)");
  flags.add<bool>("--cpu-turn", &C::cpuTurn,
                  "CPU: true (frames take turns on the thread pool, slice by slice, by share) or false (at once)");
  flags.addShares("--render-share", "ADDRESS=SHARE: render time share of sessions from ADDRESS (default 1; repeatable)");
}

} // namespace

int main(int argc, char** argv) {
  CLI::App app{"APBR remote volume-rendering server"};
  std::string configFile;
  int threads = 2;
  app.add_option("--config", configFile, "Config file (JSON, see config/server.json)")->check(CLI::ExistingFile);
  ConfigFlags flags(app);
  addConfigFlags(flags);
  app.add_option("--threads", threads, "Network threads")->check(CLI::Range(1, 64));
  CLI11_PARSE(app, argc, argv);
  // Logs go to stderr: stdout carries only the "listening on" line that tools and tests read.
  spdlog::set_default_logger(spdlog::stderr_color_mt("apbr-server"));

  try {
    apbr::server::ServerConfig config;
    if (!configFile.empty()) apbr::server::applyConfigFile(configFile, config);
    flags.applyTo(config);
    apbr::server::loadAuthToken(config);
    config.validate();
    spdlog::set_level(spdlog::level::from_str(config.logLevel));
    if (config.dataRoots.empty()) config.dataRoots.push_back(ensureSample());

    // Block the stop signals before any thread starts, so that every thread inherits the mask
    // and sigwait below is the one place they arrive.
    sigset_t signals;
    sigemptyset(&signals);
    sigaddset(&signals, SIGINT);
    sigaddset(&signals, SIGTERM);
    pthread_sigmask(SIG_BLOCK, &signals, nullptr);

    apbr::server::Server server(config);
    server.start(threads);
    std::cout << "listening on " << (config.tlsCertFile.empty() ? "http" : "https") << "://" << server.address() << ":"
              << server.port() << "/" << std::endl;
    int signal = 0;
    sigwait(&signals, &signal);
    spdlog::info("signal {}: stopping", signal);
    server.stop();
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "apbr-server: %s\n", e.what());
    return 1;
  }
}
