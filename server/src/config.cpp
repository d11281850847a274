#include "apbr/server/config.hpp"

#include "apbr/protocol/limits.hpp"
#include "apbr/renderer/backend_choice.hpp"

#include <nlohmann/json.hpp>

#include <cctype>
#include <cstdlib>
#include <fstream>
#include <set>

namespace apbr::server {

namespace {

template <typename T>
T number(const nlohmann::json& j, const std::string& key) {
  const auto& v = j.at(key);
  if constexpr (std::is_integral_v<T>) {
    if (!v.is_number_integer()) throw ConfigError("config key '" + key + "': expected an integer");
  } else {
    if (!v.is_number()) throw ConfigError("config key '" + key + "': expected a number");
  }
  return v.get<T>();
}

std::string text(const nlohmann::json& j, const std::string& key) {
  if (!j.at(key).is_string()) throw ConfigError("config key '" + key + "': expected a string");
  return j.at(key).get<std::string>();
}

void requireRange(bool inside, const std::string& what) {
  if (!inside) throw ConfigError(what);
}

} // namespace

void ServerConfig::validate() const {
  requireRange(port >= 0 && port <= 65535, "port must be in 0..65535");
  requireRange(!bind.empty(), "bind must name an address");
  // 1 TiB: a bound far above any GPU, so that the byte counts cannot overflow.
  requireRange(gpuBudgetMb >= 1 && gpuBudgetMb <= (1 << 20), "gpu_budget_mb must be in 1..1048576");
  requireRange(sessionBudgetMb >= 1 && sessionBudgetMb <= gpuBudgetMb, "session_budget_mb must be in 1..gpu_budget_mb");
  requireRange(maxSessions >= 1 && maxSessions <= 1024, "max_sessions must be in 1..1024");
  requireRange(idleTimeoutSeconds > 0.0 && idleTimeoutSeconds <= 86400.0, "idle_timeout_s must be in (0, 86400]");
  requireRange(jpegQualityMoving >= 1 && jpegQualityMoving <= 100, "jpeg_quality_moving must be in 1..100");
  requireRange(jpegQualityStill >= 1 && jpegQualityStill <= 100, "jpeg_quality_still must be in 1..100");
  requireRange(resolutionScaleMoving >= 0.1 && resolutionScaleMoving <= 1.0, "resolution_scale_moving must be in [0.1, 1]");
  requireRange(particleCacheMb >= 0 && particleCacheMb <= (1 << 20), "particle_cache_mb must be in 0..1048576");
  requireRange(brickCacheMb >= 0 && brickCacheMb <= (1 << 20), "brick_cache_mb must be in 0..1048576");
  requireRange(datasetRescanSeconds >= 0.0 && datasetRescanSeconds <= 86400.0, "dataset_rescan_s must be in [0, 86400]");
  requireRange(maxMessageBytes >= 1024 && maxMessageBytes <= 67108864, "max_message_bytes must be in 1024..67108864");
  requireRange(maxUnackedFrames >= 1 && maxUnackedFrames <= 64, "max_unacked_frames must be in 1..64");
  requireRange(maxMessagesPerSecond >= 1 && maxMessagesPerSecond <= 1000000, "max_messages_per_second must be in 1..1000000");
  requireRange(maxImageSize >= 1 && maxImageSize <= protocol::kMaxImageSide, "max_image_size must be in 1..16384");
  requireRange(maxSessionsPerAddress >= 0 && maxSessionsPerAddress <= 1024,
               "max_sessions_per_address must be in 0..1024 (0: half the sessions the budgets admit)");
  requireRange(helloTimeoutSeconds > 0.0 && helloTimeoutSeconds <= 3600.0, "hello_timeout_s must be in (0, 3600]");
  requireRange(tlsCertFile.empty() == tlsKeyFile.empty(), "tls_cert_file and tls_key_file go together: give both or neither");
  for (const auto& origin : allowedOrigins)
    requireRange(origin == "*" || (origin.find("://") != std::string::npos && origin.back() != '/'),
                 "allowed_origins: '" + origin + "' is not an origin like https://host[:port] (no path) or *");
  requireRange(authToken.empty() || authToken.size() >= kMinAuthTokenLength,
               "the auth token is shorter than " + std::to_string(kMinAuthTokenLength) + " characters");
  static const std::set<std::string> levels{"trace", "debug", "info", "warn", "err", "critical", "off"};
  requireRange(levels.count(logLevel) == 1, "log_level must be one of trace, debug, info, warn, err, critical, off");
  requireRange(renderer::parseBackendChoice(backend).has_value(),
               "backend must be one of auto, gpu, cpu (got '" + backend + "')");
  requireRange(renderWorkers >= 0 && renderWorkers <= 64, "render_workers must be in 0..64 (0: one per session up to 8)");
  requireRange(sliceDeadlineMs >= 1.0 && sliceDeadlineMs <= 10000.0, "slice_deadline_ms must be in [1, 10000]");
  for (const auto& [address, share] : renderShares)
    requireRange(!address.empty() && share >= 0.01 && share <= 100.0,
                 "render_shares: '" + address + "' must be an address with a share in [0.01, 100]");
  requireRange(renderer::parseGpuPreference(gpu).has_value(),
               "gpu must be one of any, hardware, software (got '" + gpu + "')");
}

void applyConfigJson(const nlohmann::json& j, const std::filesystem::path& baseDir, ServerConfig& config) {
  if (!j.is_object()) throw ConfigError("the configuration must be a JSON object");
  auto resolve = [&](const std::string& p) {
    const std::filesystem::path path(p);
    return path.is_relative() ? baseDir / path : path;
  };
  for (const auto& [key, value] : j.items()) {
    if (key == "bind") config.bind = text(j, key);
    else if (key == "port") config.port = number<int>(j, key);
    else if (key == "data_roots") {
      if (!value.is_array()) throw ConfigError("config key 'data_roots': expected an array of strings");
      config.dataRoots.clear();
      for (const auto& root : value) {
        if (!root.is_string()) throw ConfigError("config key 'data_roots': expected an array of strings");
        config.dataRoots.push_back(resolve(root.get<std::string>()));
      }
    } else if (key == "gpu_budget_mb") config.gpuBudgetMb = number<std::int64_t>(j, key);
    else if (key == "session_budget_mb") config.sessionBudgetMb = number<std::int64_t>(j, key);
    else if (key == "max_sessions") config.maxSessions = number<int>(j, key);
    else if (key == "idle_timeout_s") config.idleTimeoutSeconds = number<double>(j, key);
    else if (key == "hello_timeout_s") config.helloTimeoutSeconds = number<double>(j, key);
    else if (key == "jpeg_quality_moving") config.jpegQualityMoving = number<int>(j, key);
    else if (key == "jpeg_quality_still") config.jpegQualityStill = number<int>(j, key);
    else if (key == "resolution_scale_moving") config.resolutionScaleMoving = number<double>(j, key);
    else if (key == "particle_cache_mb") config.particleCacheMb = number<std::int64_t>(j, key);
    else if (key == "brick_cache_mb") config.brickCacheMb = number<std::int64_t>(j, key);
    else if (key == "dataset_rescan_s") config.datasetRescanSeconds = number<double>(j, key);
    else if (key == "max_message_bytes") config.maxMessageBytes = number<std::int64_t>(j, key);
    else if (key == "max_unacked_frames") config.maxUnackedFrames = number<int>(j, key);
    else if (key == "static_root") {
      const auto root = text(j, key);
      config.staticRoot = root.empty() ? std::filesystem::path() : resolve(root);
    } else if (key == "log_level") config.logLevel = text(j, key);
    else if (key == "backend") config.backend = text(j, key);
    else if (key == "gpu") config.gpu = text(j, key);
    else if (key == "render_workers") config.renderWorkers = number<int>(j, key);
    else if (key == "slice_deadline_ms") config.sliceDeadlineMs = number<double>(j, key);
    else if (key == "render_shares") {
      if (!value.is_object()) throw ConfigError("config key 'render_shares': expected an object of address: share");
      config.renderShares.clear();
      for (const auto& [address, share] : value.items()) {
        if (!share.is_number()) throw ConfigError("config key 'render_shares': the share of '" + address + "' is not a number");
        config.renderShares[address] = share.get<double>();
      }
    }
    else if (key == "max_messages_per_second") config.maxMessagesPerSecond = number<int>(j, key);
    else if (key == "max_image_size") config.maxImageSize = number<int>(j, key);
    else if (key == "max_sessions_per_address") config.maxSessionsPerAddress = number<int>(j, key);
    else if (key == "lod") {
      if (!value.is_boolean()) throw ConfigError("config key 'lod': expected true or false");
      config.lod = value.get<bool>();
    } else if (key == "cpu_turn") {
      if (!value.is_boolean()) throw ConfigError("config key 'cpu_turn': expected true or false");
      config.cpuTurn = value.get<bool>();
    } else if (key == "trust_forwarded_for") {
      if (!value.is_boolean()) throw ConfigError("config key 'trust_forwarded_for': expected true or false");
      config.trustForwardedFor = value.get<bool>();
    } else if (key == "allowed_origins") {
      if (!value.is_array()) throw ConfigError("config key 'allowed_origins': expected an array of strings");
      config.allowedOrigins.clear();
      for (const auto& origin : value) {
        if (!origin.is_string()) throw ConfigError("config key 'allowed_origins': expected an array of strings");
        config.allowedOrigins.push_back(origin.get<std::string>());
      }
    } else if (key == "auth_token_file" || key == "tls_cert_file" || key == "tls_key_file") {
      const auto name = text(j, key);
      const auto path = name.empty() ? std::filesystem::path() : resolve(name);
      (key == "auth_token_file" ? config.authTokenFile : key == "tls_cert_file" ? config.tlsCertFile : config.tlsKeyFile) = path;
    }
    else throw ConfigError("unknown config key '" + key + "'");
  }
}

void loadAuthToken(ServerConfig& config) {
  auto trim = [](std::string s) {
    const auto space = [](unsigned char c) { return std::isspace(c) != 0; };
    while (!s.empty() && space(static_cast<unsigned char>(s.back()))) s.pop_back();
    std::size_t start = 0;
    while (start < s.size() && space(static_cast<unsigned char>(s[start]))) ++start;
    return s.substr(start);
  };
  std::string token;
  std::string source;
  if (const char* env = std::getenv("APBR_AUTH_TOKEN"); env && *env) {
    token = trim(env);
    source = "APBR_AUTH_TOKEN";
  } else if (!config.authTokenFile.empty()) {
    std::ifstream in(config.authTokenFile, std::ios::binary);
    if (!in) throw ConfigError("auth_token_file: cannot read '" + config.authTokenFile.string() + "'");
    // A token file is one line; the bound keeps a wrong path (a large file) from being read whole.
    constexpr std::size_t kMaxTokenFileBytes = 4096;
    std::string content(kMaxTokenFileBytes + 1, '\0');
    in.read(content.data(), static_cast<std::streamsize>(content.size()));
    content.resize(static_cast<std::size_t>(in.gcount()));
    if (content.size() > kMaxTokenFileBytes)
      throw ConfigError("auth_token_file: '" + config.authTokenFile.string() + "' is over 4096 bytes: not a token file");
    token = trim(content);
    source = "auth_token_file '" + config.authTokenFile.string() + "'";
  } else {
    config.authToken.clear();
    return;
  }
  if (token.size() < kMinAuthTokenLength)
    throw ConfigError(source + ": the token has " + std::to_string(token.size()) + " characters, fewer than " +
                      std::to_string(kMinAuthTokenLength));
  for (const unsigned char c : token)
    if (c < 0x21 || c > 0x7e)
      throw ConfigError(source + ": the token must be printable ASCII without spaces (it travels in a header and a URL)");
  config.authToken = std::move(token);
}

void applyConfigFile(const std::filesystem::path& file, ServerConfig& config) {
  std::ifstream in(file);
  if (!in) throw ConfigError("cannot read config file '" + file.string() + "'");
  nlohmann::json j;
  try {
    j = nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    throw ConfigError("config file '" + file.string() + "' is not valid JSON: " + e.what());
  }
  try {
    applyConfigJson(j, file.parent_path(), config);
  } catch (const ConfigError& e) {
    throw ConfigError(file.string() + ": " + e.what());
  }
}

} // namespace apbr::server
