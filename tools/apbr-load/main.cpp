// apbr-load --url ws://HOST:PORT/ws --sessions N --duration SECONDS [--script S.json]... [--json OUT]
//           [--malformed-rate R --seed S]
// N concurrent scripted sessions (one io_context, a few threads), each repeating a script of the
// mix (config/scripts/load-*.json unless --script names others) until the duration ends, while
// /metrics is sampled at 10 Hz. With --malformed-rate each session also sends bad messages
// (apbr/client/malformed.hpp) and checks every answer. Prints a summary per session and in total;
// --json writes it all.
#include "default_scripts.hpp"

#include "apbr/client/malformed.hpp"
#include "apbr/client/script.hpp"
#include "apbr/client/session.hpp"
#include "apbr/client/statistics.hpp"

#include "apbr/protocol/json_codec.hpp"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <thread>

namespace {

using nlohmann::json;

// Written bounds: the server's own max_sessions ceiling is far below the first; an hour covers
// every soak test we run.
constexpr int kMaxSessions = 1024;
constexpr double kMaxDurationSeconds = 3600.0;

json number(double v) { return std::isfinite(v) ? json(v) : json(nullptr); }

json latencyJson(std::span<const double> latencies) {
  return {{"samples", latencies.size()},
          {"p50_ms", number(apbr::client::percentile(latencies, 50))},
          {"p95_ms", number(apbr::client::percentile(latencies, 95))},
          {"p99_ms", number(apbr::client::percentile(latencies, 99))}};
}

std::string ms(double v) {
  char text[32];
  if (!std::isfinite(v)) return "-";
  std::snprintf(text, sizeof text, "%.1f", v);
  return text;
}

/// The first dataset the server lists, for runs that name none.
std::string firstDataset(const apbr::client::Endpoint& ws) {
  apbr::client::Endpoint api = ws;
  api.target = "/api/datasets";
  const auto message = apbr::protocol::parseServerMessage(apbr::client::httpGet(api, 10.0));
  const auto* list = std::get_if<apbr::protocol::DatasetList>(&message.payload);
  if (!list || list->list.empty()) throw std::runtime_error("the server lists no dataset");
  return list->list.front().name;
}

} // namespace

int main(int argc, char** argv) {
  CLI::App app{"Load test for apbr-server: many scripted sessions at once"};
  std::string url, jsonPath, dataset, token;
  std::vector<std::string> scriptPaths;
  int sessions = 16;
  int threads = 0;
  double duration = 10.0;
  double metricsInterval = 0.1;
  double malformedRate = 0.0;
  std::uint64_t seed = 1;
  app.add_option("--url", url, "Server WebSocket URL, ws://HOST:PORT/ws")->required();
  app.add_option("--sessions", sessions, "Concurrent sessions")->check(CLI::Range(1, kMaxSessions));
  app.add_option("--duration", duration, "Seconds each session runs")->check(CLI::Range(0.1, kMaxDurationSeconds));
  app.add_option("--script", scriptPaths, "Client script (repeatable); session i runs script i mod count. "
                                          "Default: the built-in mix (config/scripts/load-*.json)");
  app.add_option("--json", jsonPath, "Write the report as JSON here");
  app.add_option("--dataset", dataset, "Dataset to open (default: the first the server lists)");
  app.add_option("--threads", threads, "Network threads (0: min(4, cores))")->check(CLI::Range(0, 64));
  app.add_option("--metrics-interval", metricsInterval, "Seconds between /metrics samples")->check(CLI::Range(0.01, 60.0));
  app.add_option("--malformed-rate", malformedRate,
                 "Bad messages per second per session (a Poisson process), each of a kind drawn at random "
                 "from apbr/client/malformed.hpp, its answer checked (0: none)")
      ->check(CLI::Range(0.0, apbr::client::kMaxMalformedRate));
  app.add_option("--seed", seed, "Seed of the bad messages' kinds and times (session i uses seed + i)");
  app.add_option("--token", token, "The server's access token, for /ws, /api and /metrics (default: $APBR_AUTH_TOKEN)");
  CLI11_PARSE(app, argc, argv);

  try {
    std::vector<std::pair<std::string, std::shared_ptr<const apbr::client::Script>>> scripts;
    if (scriptPaths.empty()) {
      for (const auto& [name, text] : apbr::load::defaultScripts())
        scripts.emplace_back(name, std::make_shared<const apbr::client::Script>(apbr::client::parseScript(text, name)));
    } else {
      for (const auto& path : scriptPaths)
        scripts.emplace_back(path, std::make_shared<const apbr::client::Script>(apbr::client::loadScript(path)));
    }
    if (scripts.empty()) throw std::runtime_error("no scripts");
    auto endpoint = apbr::client::parseUrl(url);
    endpoint.token = apbr::client::authToken(token);
    if (dataset.empty()) dataset = firstDataset(endpoint);
    if (threads == 0) threads = static_cast<int>(std::clamp(std::thread::hardware_concurrency(), 1u, 4u));

    std::vector<apbr::client::SessionResult> results(static_cast<std::size_t>(sessions));
    apbr::client::MetricsResult metrics;
    apbr::client::SessionRunner runner(threads);
    for (int i = 0; i < sessions; ++i) {
      apbr::client::SessionOptions options;
      options.endpoint = endpoint;
      options.dataset = dataset;
      options.script = scripts[std::size_t(i) % scripts.size()].second;
      options.clientName = "apbr-load " + std::to_string(i);
      options.loop = true;
      options.durationSeconds = duration;
      options.malformedRate = malformedRate;
      options.malformedSeed = seed + std::uint64_t(i);
      runner.addSession(std::move(options), results[std::size_t(i)]);
    }
    auto metricsEndpoint = endpoint;
    metricsEndpoint.target = "/metrics";
    runner.sampleMetrics(metricsEndpoint, metricsInterval, metrics);
    runner.run();

    // ------------------------------------------------------------------ the report
    json report;
    report["url"] = url;
    report["dataset"] = dataset;
    report["sessions_requested"] = sessions;
    report["duration_s"] = duration;
    report["threads"] = threads;
    report["malformed_rate"] = malformedRate;
    report["seed"] = seed;
    json perSession = json::array();
    std::vector<double> allLatencies, fpsList;
    std::int64_t frames = 0, bytes = 0, errors = 0, refusals = 0, failures = 0, connected = 0, withFrames = 0;
    double longestGap = 0.0;
    std::map<std::string, std::int64_t> errorsByCode;
    std::map<std::string, apbr::client::MalformedCount> malformed;
    for (const auto kind : apbr::client::allMalformedKinds()) malformed[std::string(apbr::client::malformedKindName(kind))];
    std::int64_t unexpected = 0, rateLimited = 0, followedByFrame = 0, unansweredAtEnd = 0;
    std::vector<std::string> unexpectedTexts;
    std::printf("%-4s %-14s %7s %7s %8s %8s %8s %8s %9s %6s %s\n", "id", "script", "frames", "fps", "p50 ms",
                "p95 ms", "p99 ms", "gap s", "kB", "errors", "notes");
    for (std::size_t i = 0; i < results.size(); ++i) {
      const auto& r = results[i];
      const auto& name = scripts[i % scripts.size()].first;
      const double fps = r.runSeconds > 0.0 ? double(r.frames) / r.runSeconds : 0.0;
      frames += r.frames;
      bytes += r.bytes;
      errors += r.errorCount - (r.refused ? 1 : 0); // a refusal is counted as one, not twice
      refusals += r.refused ? 1 : 0;
      connected += r.connected ? 1 : 0;
      withFrames += r.frames > 0 ? 1 : 0;
      longestGap = std::max(longestGap, r.longestGapSeconds);
      for (const auto& [code, n] : r.errorsByCode)
        if (code != "server_full") errorsByCode[code] += n;
      if (!r.refused) fpsList.push_back(fps);
      const bool failed = !r.refused && !r.failure.empty();
      failures += failed ? 1 : 0;
      allLatencies.insert(allLatencies.end(), r.latenciesMs.begin(), r.latenciesMs.end());
      json malformedJson = json::object();
      std::int64_t malformedSent = 0;
      for (const auto& [kind, count] : r.malformed) {
        malformed[kind].sent += count.sent;
        malformed[kind].answered += count.answered;
        malformedSent += count.sent;
        malformedJson[kind] = {{"sent", count.sent}, {"answered", count.answered}};
      }
      unexpected += r.unexpectedErrors;
      rateLimited += r.rateLimited;
      followedByFrame += r.malformedFollowedByFrame;
      unansweredAtEnd += r.malformedUnansweredAtEnd;
      for (const auto& text : r.unexpectedTexts)
        if (unexpectedTexts.size() < apbr::client::kMaxErrorTexts) unexpectedTexts.push_back("session " + std::to_string(i) + ": " + text);
      std::string notes = r.refused ? "refused" : r.failure;
      if (r.rendererChanges > 0) notes += (notes.empty() ? "" : "; ") + std::to_string(r.rendererChanges) + " switches";
      std::printf("%-4zu %-14s %7lld %7.2f %8s %8s %8s %8.3f %9.1f %6lld %s\n", i, name.c_str(),
                  static_cast<long long>(r.frames), fps, ms(apbr::client::percentile(r.latenciesMs, 50)).c_str(),
                  ms(apbr::client::percentile(r.latenciesMs, 95)).c_str(),
                  ms(apbr::client::percentile(r.latenciesMs, 99)).c_str(), r.longestGapSeconds, double(r.bytes) / 1e3,
                  static_cast<long long>(r.errorCount), notes.c_str());
      json s = {{"index", i},
                {"script", name},
                {"session", r.sessionId},
                {"connected", r.connected},
                {"refused", r.refused},
                {"completed", r.completed},
                {"failure", r.failure},
                {"frames", r.frames},
                {"fps", fps},
                {"bytes", r.bytes},
                {"run_s", r.runSeconds},
                {"first_frame_s", number(r.firstFrameSeconds)},
                {"longest_gap_s", r.longestGapSeconds},
                {"latency", latencyJson(r.latenciesMs)},
                {"latencies_measured", r.latencyCount},
                {"errors", r.errorCount},
                {"errors_by_code", r.errorsByCode},
                {"error_texts", r.errors},
                {"opbr_frames", r.opbrFrames},
                {"ipbr_frames", r.ipbrFrames},
                {"renderer_changes", r.rendererChanges},
                {"still_frames", r.stillFrames},
                {"still_timeouts", r.stillTimeouts},
                {"script_loops", r.loops},
                {"budget_bytes", r.budgetBytes},
                {"malformed", std::move(malformedJson)},
                {"malformed_sent", malformedSent},
                {"malformed_followed_by_frame", r.malformedFollowedByFrame},
                {"malformed_unanswered_at_end", r.malformedUnansweredAtEnd},
                {"unexpected_errors", r.unexpectedErrors},
                {"unexpected_texts", r.unexpectedTexts},
                {"rate_limited", r.rateLimited}};
      if (r.lastStats)
        s["last_stats"] = json::parse(apbr::protocol::serialize(apbr::protocol::ServerMessage{{}, *r.lastStats}));
      perSession.push_back(std::move(s));
    }
    // Jain's fairness index over the admitted sessions' frame rates: 1 when all are equal, 1/K
    // when one session gets everything.
    double sum = 0.0, sumSquares = 0.0;
    for (double f : fpsList) {
      sum += f;
      sumSquares += f * f;
    }
    const double fairness = sumSquares > 0.0 ? sum * sum / (double(fpsList.size()) * sumSquares) : 0.0;
    const double minFps = fpsList.empty() ? 0.0 : *std::min_element(fpsList.begin(), fpsList.end());
    const double maxFps = fpsList.empty() ? 0.0 : *std::max_element(fpsList.begin(), fpsList.end());

    double maxUsed = 0.0, budget = 0.0, maxSessions = 0.0;
    std::int64_t overBudget = 0;
    for (const auto& m : metrics.samples) {
      maxUsed = std::max(maxUsed, m.budgetUsedBytes);
      budget = std::max(budget, m.budgetBytes);
      maxSessions = std::max(maxSessions, m.sessions);
      overBudget += m.budgetUsedBytes > m.budgetBytes ? 1 : 0;
    }
    const double aggregateFps = double(frames) / duration;
    report["per_session"] = std::move(perSession);
    report["total"] = {{"frames", frames},
                       {"aggregate_fps", aggregateFps},
                       {"bytes", bytes},
                       {"latency", latencyJson(allLatencies)},
                       {"longest_gap_s", longestGap},
                       {"errors", errors},
                       {"errors_by_code", errorsByCode},
                       {"refusals", refusals},
                       {"failed_sessions", failures},
                       {"connected_sessions", connected},
                       {"sessions_with_frames", withFrames},
                       {"fps_min", minFps},
                       {"fps_max", maxFps},
                       {"fairness_jain", fairness},
                       {"unexpected_errors", unexpected},
                       {"unexpected_texts", unexpectedTexts},
                       {"rate_limited", rateLimited}};
    std::int64_t malformedSent = 0, malformedAnswered = 0;
    json malformedJson = json::object();
    for (const auto& [kind, count] : malformed) {
      malformedSent += count.sent;
      malformedAnswered += count.answered;
      malformedJson[kind] = {{"sent", count.sent}, {"answered", count.answered}};
    }
    report["malformed"] = {{"sent", malformedSent},
                           {"answered", malformedAnswered},
                           {"followed_by_frame", followedByFrame},
                           {"unanswered_at_end", unansweredAtEnd},
                           {"by_kind", std::move(malformedJson)}};
    report["metrics"] = {{"samples", metrics.samples.size()},
                         {"interval_s", metricsInterval},
                         {"failures", metrics.failures},
                         {"last_failure", metrics.lastFailure},
                         {"max_budget_used_bytes", maxUsed},
                         {"budget_bytes", budget},
                         {"max_budget_use", budget > 0.0 ? maxUsed / budget : 0.0},
                         {"samples_over_budget", overBudget},
                         {"max_sessions", maxSessions}};

    const auto total = apbr::client::percentile(allLatencies, 50);
    std::printf("total: %lld sessions (%lld refused, %lld failed), %lld frames, %.2f fps aggregate "
                "(per session %.2f..%.2f, Jain fairness %.3f), latency p50 %s p95 %s p99 %s ms, longest gap %.3f s, "
                "%.1f MB, %lld errors\n",
                static_cast<long long>(sessions), static_cast<long long>(refusals), static_cast<long long>(failures),
                static_cast<long long>(frames), aggregateFps, minFps, maxFps, fairness, ms(total).c_str(),
                ms(apbr::client::percentile(allLatencies, 95)).c_str(),
                ms(apbr::client::percentile(allLatencies, 99)).c_str(), longestGap, double(bytes) / 1e6,
                static_cast<long long>(errors));
    std::printf("metrics: %zu samples (%lld failed), GPU budget use max %.1f of %.1f MiB (%.1f%%), %lld samples over "
                "budget, at most %.0f sessions\n",
                metrics.samples.size(), static_cast<long long>(metrics.failures), maxUsed / 1048576.0,
                budget / 1048576.0, budget > 0.0 ? 100.0 * maxUsed / budget : 0.0, static_cast<long long>(overBudget),
                maxSessions);
    if (malformedRate > 0.0) {
      std::printf("malformed: %lld sent, %lld answered as expected, %lld followed by a frame, %lld unanswered at the "
                  "end; %lld unexpected errors, %lld rate_limited\n",
                  static_cast<long long>(malformedSent), static_cast<long long>(malformedAnswered),
                  static_cast<long long>(followedByFrame), static_cast<long long>(unansweredAtEnd),
                  static_cast<long long>(unexpected), static_cast<long long>(rateLimited));
      for (const auto& [kind, count] : malformed)
        std::printf("  %-24s %6lld sent %6lld answered\n", kind.c_str(), static_cast<long long>(count.sent),
                    static_cast<long long>(count.answered));
    } else {
      std::printf("unexpected errors: %lld, rate_limited: %lld\n", static_cast<long long>(unexpected),
                  static_cast<long long>(rateLimited));
    }
    for (const auto& text : unexpectedTexts) std::printf("  unexpected: %s\n", text.c_str());
    if (!jsonPath.empty()) {
      std::ofstream out(jsonPath);
      out << report.dump(2) << "\n";
      if (!out) throw std::runtime_error("cannot write " + jsonPath);
    }
    // A run in which no session got a single frame measured nothing: a failure, with the reason
    // the first failed session was given (a refusal, a token the server wants, ...).
    if (withFrames == 0) {
      std::string why = "no failure reported";
      for (const auto& result : results)
        if (!result.failure.empty()) {
          why = result.failure;
          break;
        }
      throw std::runtime_error(std::string(connected == 0 ? "no session connected" : "no session got a frame") + ": " + why);
    }
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "apbr-load: %s\n", e.what());
    return 1;
  }
}
