// apbr-server [--config FILE] [--port P] [--bind ADDR] [--data-root DIR]... [one flag per config key]
// With no data roots it serves the embedded sample, generated on first run into
// ${XDG_CACHE_HOME:-~/.cache}/apbr/sample.zarr.
#include "apbr/server/config.hpp"
#include "apbr/server/server.hpp"

#include "apbr/renderer/synthetic_scene.hpp"

#include <CLI/CLI.hpp>
#include <spdlog/sinks/stdout_color_sinks.h>
#include <spdlog/spdlog.h>

#include <csignal>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <iostream>
#include <optional>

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

} // namespace

int main(int argc, char** argv) {
  CLI::App app{"APBR remote volume-rendering server"};
  std::string configFile;
  std::optional<std::string> bind, staticRoot, logLevel, authTokenFile, tlsCertFile, tlsKeyFile;
  std::optional<int> port, maxSessions, jpegMoving, jpegStill, maxUnacked, maxMessagesPerSecond, maxImageSize,
      maxSessionsPerAddress;
  std::optional<bool> trustForwardedFor;
  std::vector<std::string> allowedOrigins;
  std::optional<std::int64_t> gpuBudget, sessionBudget, maxMessageBytes;
  std::optional<double> idleTimeout, resolutionScaleMoving, datasetRescan;
  std::optional<std::int64_t> particleCacheMb, brickCacheMb;
  std::vector<std::string> dataRoots;
  int threads = 2;
  app.add_option("--config", configFile, "Config file (JSON, see config/server.json)")->check(CLI::ExistingFile);
  app.add_option("--bind", bind, "Address to listen on");
  app.add_option("--port", port, "Port (0: pick a free one)");
  app.add_option("--data-root", dataRoots, "Folder whose stores are the datasets (repeatable)");
  app.add_option("--gpu-budget-mb", gpuBudget, "GPU memory for all sessions, MiB");
  app.add_option("--session-budget-mb", sessionBudget, "GPU memory per session, MiB");
  app.add_option("--max-sessions", maxSessions, "Most sessions at once");
  app.add_option("--idle-timeout-s", idleTimeout, "Close a session silent for this long");
  app.add_option("--jpeg-quality-moving", jpegMoving, "JPEG quality while the view moves");
  app.add_option("--jpeg-quality-still", jpegStill, "JPEG quality when still");
  app.add_option("--resolution-scale-moving", resolutionScaleMoving,
                 "Fraction of the width and height rendered while the view moves (0.1..1)");
  app.add_option("--particle-cache-mb", particleCacheMb, "Host RAM for each session's cached particle sets, MiB");
  app.add_option("--brick-cache-mb", brickCacheMb, "Host RAM for each open dataset's brick cache, shared by its sessions, MiB");
  app.add_option("--dataset-rescan-s", datasetRescan, "Scan the data roots again when asked after this many seconds (0: never)");
  app.add_option("--max-message-bytes", maxMessageBytes, "Largest client message");
  app.add_option("--max-unacked-frames", maxUnacked, "Frames in flight per session");
  app.add_option("--max-messages-per-second", maxMessagesPerSecond, "Messages a session may send in any second");
  app.add_option("--max-image-size", maxImageSize, "Largest frame width or height, pixels");
  app.add_option("--max-sessions-per-address", maxSessionsPerAddress, "WebSocket connections at once per client address");
  app.add_option("--trust-forwarded-for", trustForwardedFor,
                 "true: the client address is X-Forwarded-For's first (only behind a proxy that sets it)");
  app.add_option("--allowed-origin", allowedOrigins, "Origin whose pages may connect, e.g. https://viz.example.org, or * (repeatable)");
  app.add_option("--auth-token-file", authTokenFile, "File holding the token clients must present (or APBR_AUTH_TOKEN)");
  app.add_option("--tls-cert-file", tlsCertFile, "PEM certificate chain: serve HTTPS and WSS only (with --tls-key-file)");
  app.add_option("--tls-key-file", tlsKeyFile, "PEM private key of --tls-cert-file");
  app.add_option("--static-root", staticRoot, "Folder of the web client's files");
  app.add_option("--log-level", logLevel, "trace, debug, info, warn, err, critical, off");
  app.add_option("--threads", threads, "Network threads")->check(CLI::Range(1, 64));
  CLI11_PARSE(app, argc, argv);
  // Logs go to stderr: stdout carries only the "listening on" line that tools and tests read.
  spdlog::set_default_logger(spdlog::stderr_color_mt("apbr-server"));

  try {
    apbr::server::ServerConfig config;
    if (!configFile.empty()) apbr::server::applyConfigFile(configFile, config);
    if (bind) config.bind = *bind;
    if (port) config.port = *port;
    if (!dataRoots.empty()) config.dataRoots.assign(dataRoots.begin(), dataRoots.end());
    if (gpuBudget) config.gpuBudgetMb = *gpuBudget;
    if (sessionBudget) config.sessionBudgetMb = *sessionBudget;
    if (maxSessions) config.maxSessions = *maxSessions;
    if (idleTimeout) config.idleTimeoutSeconds = *idleTimeout;
    if (jpegMoving) config.jpegQualityMoving = *jpegMoving;
    if (jpegStill) config.jpegQualityStill = *jpegStill;
    if (resolutionScaleMoving) config.resolutionScaleMoving = *resolutionScaleMoving;
    if (particleCacheMb) config.particleCacheMb = *particleCacheMb;
    if (brickCacheMb) config.brickCacheMb = *brickCacheMb;
    if (datasetRescan) config.datasetRescanSeconds = *datasetRescan;
    if (maxMessageBytes) config.maxMessageBytes = *maxMessageBytes;
    if (maxUnacked) config.maxUnackedFrames = *maxUnacked;
    if (maxMessagesPerSecond) config.maxMessagesPerSecond = *maxMessagesPerSecond;
    if (maxImageSize) config.maxImageSize = *maxImageSize;
    if (maxSessionsPerAddress) config.maxSessionsPerAddress = *maxSessionsPerAddress;
    if (trustForwardedFor) config.trustForwardedFor = *trustForwardedFor;
    if (!allowedOrigins.empty()) config.allowedOrigins = allowedOrigins;
    if (authTokenFile) config.authTokenFile = *authTokenFile;
    if (tlsCertFile) config.tlsCertFile = *tlsCertFile;
    if (tlsKeyFile) config.tlsKeyFile = *tlsKeyFile;
    if (staticRoot) config.staticRoot = *staticRoot;
    if (logLevel) config.logLevel = *logLevel;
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
    std::cout << "listening on " << (config.tlsCertFile.empty() ? "http" : "https") << "://" << server.address() << ":" << server.port() << "/" << std::endl;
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
