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
#include <map>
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

struct LoadOptions {
  std::string url, jsonPath, dataset, token;
  std::vector<std::string> scriptPaths;
  int sessions = 16;
  int threads = 0;
  double duration = 10.0;
  double metricsInterval = 0.1;
  double malformedRate = 0.0;
  std::uint64_t seed = 1;
};

void addOptions(CLI::App& app, LoadOptions& o) {
  app.add_option("--url", o.url, "Server WebSocket URL, ws://HOST:PORT/ws")->required();
  app.add_option("--sessions", o.sessions, "Concurrent sessions")->check(CLI::Range(1, kMaxSessions));
  app.add_option("--duration", o.duration, "Seconds each session runs")->check(CLI::Range(0.1, kMaxDurationSeconds));
  app.add_option("--script", o.scriptPaths, "Client script (repeatable); session i runs script i mod count. "
                                            "Default: the built-in mix (config/scripts/load-*.json)");
  app.add_option("--json", o.jsonPath, "Write the report as JSON here");
  app.add_option("--dataset", o.dataset, "Dataset to open (default: the first the server lists)");
  app.add_option("--threads", o.threads, "Network threads (0: min(4, cores))")->check(CLI::Range(0, 64));
  app.add_option("--metrics-interval", o.metricsInterval, "Seconds between /metrics samples")->check(CLI::Range(0.01, 60.0));
  app.add_option("--malformed-rate", o.malformedRate,
                 "Bad messages per second per session (a Poisson process), each of a kind drawn at random "
                 "from apbr/client/malformed.hpp, its answer checked (0: none)")
      ->check(CLI::Range(0.0, apbr::client::kMaxMalformedRate));
  app.add_option("--seed", o.seed, "Seed of the bad messages' kinds and times (session i uses seed + i)");
  app.add_option("--token", o.token, "The server's access token, for /ws, /api and /metrics (default: $APBR_AUTH_TOKEN)");
}

/// A script and the name the report gives it (its path, or the built-in script's name).
using NamedScript = std::pair<std::string, std::shared_ptr<const apbr::client::Script>>;

std::vector<NamedScript> loadScripts(const std::vector<std::string>& paths) {
  std::vector<NamedScript> scripts;
  if (paths.empty()) {
    for (const auto& [name, text] : apbr::load::defaultScripts())
      scripts.emplace_back(name, std::make_shared<const apbr::client::Script>(apbr::client::parseScript(text, name)));
  } else {
    for (const auto& path : paths)
      scripts.emplace_back(path, std::make_shared<const apbr::client::Script>(apbr::client::loadScript(path)));
  }
  if (scripts.empty()) throw std::runtime_error("no scripts");
  return scripts;
}

/// Session i runs script i mod count in a loop until the duration ends, while /metrics is sampled.
void runSessions(const LoadOptions& o, const apbr::client::Endpoint& endpoint, const std::string& dataset,
                 const std::vector<NamedScript>& scripts, int threads, std::vector<apbr::client::SessionResult>& results,
                 apbr::client::MetricsResult& metrics) {
  apbr::client::SessionRunner runner(threads);
  for (int i = 0; i < o.sessions; ++i) {
    apbr::client::SessionOptions options;
    options.endpoint = endpoint;
    options.dataset = dataset;
    options.script = scripts[std::size_t(i) % scripts.size()].second;
    options.clientName = "apbr-load " + std::to_string(i);
    options.loop = true;
    options.durationSeconds = o.duration;
    options.malformedRate = o.malformedRate;
    options.malformedSeed = o.seed + std::uint64_t(i);
    runner.addSession(std::move(options), results[std::size_t(i)]);
  }
  auto metricsEndpoint = endpoint;
  metricsEndpoint.target = "/metrics";
  runner.sampleMetrics(metricsEndpoint, o.metricsInterval, metrics);
  runner.run();
}

double sessionFps(const apbr::client::SessionResult& r) {
  return r.runSeconds > 0.0 ? double(r.frames) / r.runSeconds : 0.0;
}

// ------------------------------------------------------------------ per session

void printSessionHeader() {
  std::printf("%-4s %-14s %7s %7s %8s %8s %8s %8s %9s %6s %s\n", "id", "script", "frames", "fps", "p50 ms",
              "p95 ms", "p99 ms", "gap s", "kB", "errors", "notes");
}

void printSessionRow(std::size_t i, const std::string& name, const apbr::client::SessionResult& r) {
  std::string notes = r.refused ? "refused" : r.failure;
  if (r.rendererChanges > 0) notes += (notes.empty() ? "" : "; ") + std::to_string(r.rendererChanges) + " switches";
  std::printf("%-4zu %-14s %7lld %7.2f %8s %8s %8s %8.3f %9.1f %6lld %s\n", i, name.c_str(),
              static_cast<long long>(r.frames), sessionFps(r), ms(apbr::client::percentile(r.latenciesMs, 50)).c_str(),
              ms(apbr::client::percentile(r.latenciesMs, 95)).c_str(),
              ms(apbr::client::percentile(r.latenciesMs, 99)).c_str(), r.longestGapSeconds, double(r.bytes) / 1e3,
              static_cast<long long>(r.errorCount), notes.c_str());
}

json sessionJson(std::size_t i, const std::string& name, const apbr::client::SessionResult& r) {
  json malformedJson = json::object();
  std::int64_t malformedSent = 0;
  for (const auto& [kind, count] : r.malformed) {
    malformedSent += count.sent;
    malformedJson[kind] = {{"sent", count.sent}, {"answered", count.answered}};
  }
  json s = {{"index", i},
            {"script", name},
            {"session", r.sessionId},
            {"connected", r.connected},
            {"refused", r.refused},
            {"completed", r.completed},
            {"failure", r.failure},
            {"frames", r.frames},
            {"fps", sessionFps(r)},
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
  return s;
}

/// Prints the table of sessions and returns the report's "per_session".
json reportSessions(const std::vector<apbr::client::SessionResult>& results, const std::vector<NamedScript>& scripts) {
  json perSession = json::array();
  printSessionHeader();
  for (std::size_t i = 0; i < results.size(); ++i) {
    const auto& name = scripts[i % scripts.size()].first;
    printSessionRow(i, name, results[i]);
    perSession.push_back(sessionJson(i, name, results[i]));
  }
  return perSession;
}

// ------------------------------------------------------------------ totals

/// Sums over all sessions.
struct Totals {
  std::vector<double> latencies;
  std::vector<double> fps; // of the admitted sessions
  std::int64_t frames = 0, bytes = 0, errors = 0, refusals = 0, failures = 0, connected = 0, withFrames = 0;
  double longestGap = 0.0;
  std::map<std::string, std::int64_t> errorsByCode; // server_full left out: refusals count those
  std::map<std::string, apbr::client::MalformedCount> malformed; // every kind, sent or not
  std::int64_t unexpected = 0, rateLimited = 0, followedByFrame = 0, unansweredAtEnd = 0;
  std::vector<std::string> unexpectedTexts; // "session i: ...", the first kMaxErrorTexts
};

Totals sumSessions(const std::vector<apbr::client::SessionResult>& results) {
  Totals t;
  for (const auto kind : apbr::client::allMalformedKinds()) t.malformed[std::string(apbr::client::malformedKindName(kind))];
  for (std::size_t i = 0; i < results.size(); ++i) {
    const auto& r = results[i];
    t.frames += r.frames;
    t.bytes += r.bytes;
    t.errors += r.errorCount - (r.refused ? 1 : 0); // a refusal is counted as one, not twice
    t.refusals += r.refused ? 1 : 0;
    t.connected += r.connected ? 1 : 0;
    t.withFrames += r.frames > 0 ? 1 : 0;
    t.longestGap = std::max(t.longestGap, r.longestGapSeconds);
    for (const auto& [code, n] : r.errorsByCode)
      if (code != "server_full") t.errorsByCode[code] += n;
    if (!r.refused) t.fps.push_back(sessionFps(r));
    t.failures += !r.refused && !r.failure.empty() ? 1 : 0;
    t.latencies.insert(t.latencies.end(), r.latenciesMs.begin(), r.latenciesMs.end());
    for (const auto& [kind, count] : r.malformed) {
      t.malformed[kind].sent += count.sent;
      t.malformed[kind].answered += count.answered;
    }
    t.unexpected += r.unexpectedErrors;
    t.rateLimited += r.rateLimited;
    t.followedByFrame += r.malformedFollowedByFrame;
    t.unansweredAtEnd += r.malformedUnansweredAtEnd;
    for (const auto& text : r.unexpectedTexts)
      if (t.unexpectedTexts.size() < apbr::client::kMaxErrorTexts)
        t.unexpectedTexts.push_back("session " + std::to_string(i) + ": " + text);
  }
  return t;
}

/// How evenly the admitted sessions shared the server.
struct FpsSpread {
  double fairness = 0.0;
  double min = 0.0;
  double max = 0.0;
};

FpsSpread fpsSpread(const std::vector<double>& fpsList) {
  // Jain's fairness index over the admitted sessions' frame rates: 1 when all are equal, 1/K
  // when one session gets everything.
  double sum = 0.0, sumSquares = 0.0;
  for (double f : fpsList) {
    sum += f;
    sumSquares += f * f;
  }
  FpsSpread spread;
  spread.fairness = sumSquares > 0.0 ? sum * sum / (double(fpsList.size()) * sumSquares) : 0.0;
  spread.min = fpsList.empty() ? 0.0 : *std::min_element(fpsList.begin(), fpsList.end());
  spread.max = fpsList.empty() ? 0.0 : *std::max_element(fpsList.begin(), fpsList.end());
  return spread;
}

/// The GPU budget and session count over the /metrics samples.
struct BudgetUse {
  double maxUsed = 0.0, budget = 0.0, maxSessions = 0.0;
  std::int64_t overBudget = 0; // samples with more in use than the budget
};

BudgetUse budgetUse(const apbr::client::MetricsResult& metrics) {
  BudgetUse use;
  for (const auto& m : metrics.samples) {
    use.maxUsed = std::max(use.maxUsed, m.budgetUsedBytes);
    use.budget = std::max(use.budget, m.budgetBytes);
    use.maxSessions = std::max(use.maxSessions, m.sessions);
    use.overBudget += m.budgetUsedBytes > m.budgetBytes ? 1 : 0;
  }
  return use;
}

json totalJson(const Totals& t, const FpsSpread& spread, double aggregateFps) {
  return {{"frames", t.frames},
          {"aggregate_fps", aggregateFps},
          {"bytes", t.bytes},
          {"latency", latencyJson(t.latencies)},
          {"longest_gap_s", t.longestGap},
          {"errors", t.errors},
          {"errors_by_code", t.errorsByCode},
          {"refusals", t.refusals},
          {"failed_sessions", t.failures},
          {"connected_sessions", t.connected},
          {"sessions_with_frames", t.withFrames},
          {"fps_min", spread.min},
          {"fps_max", spread.max},
          {"fairness_jain", spread.fairness},
          {"unexpected_errors", t.unexpected},
          {"unexpected_texts", t.unexpectedTexts},
          {"rate_limited", t.rateLimited}};
}

json malformedTotalJson(const Totals& t) {
  std::int64_t sent = 0, answered = 0;
  json byKind = json::object();
  for (const auto& [kind, count] : t.malformed) {
    sent += count.sent;
    answered += count.answered;
    byKind[kind] = {{"sent", count.sent}, {"answered", count.answered}};
  }
  return {{"sent", sent},
          {"answered", answered},
          {"followed_by_frame", t.followedByFrame},
          {"unanswered_at_end", t.unansweredAtEnd},
          {"by_kind", std::move(byKind)}};
}

json metricsJson(const apbr::client::MetricsResult& metrics, const BudgetUse& use, double interval) {
  return {{"samples", metrics.samples.size()},
          {"interval_s", interval},
          {"failures", metrics.failures},
          {"last_failure", metrics.lastFailure},
          {"max_budget_used_bytes", use.maxUsed},
          {"budget_bytes", use.budget},
          {"max_budget_use", use.budget > 0.0 ? use.maxUsed / use.budget : 0.0},
          {"samples_over_budget", use.overBudget},
          {"max_sessions", use.maxSessions}};
}

void printSummary(const LoadOptions& o, const Totals& t, const FpsSpread& spread, double aggregateFps,
                  const apbr::client::MetricsResult& metrics, const BudgetUse& use) {
  std::printf("total: %lld sessions (%lld refused, %lld failed), %lld frames, %.2f fps aggregate "
              "(per session %.2f..%.2f, Jain fairness %.3f), latency p50 %s p95 %s p99 %s ms, longest gap %.3f s, "
              "%.1f MB, %lld errors\n",
              static_cast<long long>(o.sessions), static_cast<long long>(t.refusals), static_cast<long long>(t.failures),
              static_cast<long long>(t.frames), aggregateFps, spread.min, spread.max, spread.fairness,
              ms(apbr::client::percentile(t.latencies, 50)).c_str(), ms(apbr::client::percentile(t.latencies, 95)).c_str(),
              ms(apbr::client::percentile(t.latencies, 99)).c_str(), t.longestGap, double(t.bytes) / 1e6,
              static_cast<long long>(t.errors));
  std::printf("metrics: %zu samples (%lld failed), GPU budget use max %.1f of %.1f MiB (%.1f%%), %lld samples over "
              "budget, at most %.0f sessions\n",
              metrics.samples.size(), static_cast<long long>(metrics.failures), use.maxUsed / 1048576.0,
              use.budget / 1048576.0, use.budget > 0.0 ? 100.0 * use.maxUsed / use.budget : 0.0,
              static_cast<long long>(use.overBudget), use.maxSessions);
  if (o.malformedRate > 0.0) {
    std::int64_t sent = 0, answered = 0;
    for (const auto& [kind, count] : t.malformed) {
      sent += count.sent;
      answered += count.answered;
    }
    std::printf("malformed: %lld sent, %lld answered as expected, %lld followed by a frame, %lld unanswered at the "
                "end; %lld unexpected errors, %lld rate_limited\n",
                static_cast<long long>(sent), static_cast<long long>(answered),
                static_cast<long long>(t.followedByFrame), static_cast<long long>(t.unansweredAtEnd),
                static_cast<long long>(t.unexpected), static_cast<long long>(t.rateLimited));
    for (const auto& [kind, count] : t.malformed)
      std::printf("  %-24s %6lld sent %6lld answered\n", kind.c_str(), static_cast<long long>(count.sent),
                  static_cast<long long>(count.answered));
  } else {
    std::printf("unexpected errors: %lld, rate_limited: %lld\n", static_cast<long long>(t.unexpected),
                static_cast<long long>(t.rateLimited));
  }
  for (const auto& text : t.unexpectedTexts) std::printf("  unexpected: %s\n", text.c_str());
}

void writeReport(const std::string& path, const json& report) {
  std::ofstream out(path);
  out << report.dump(2) << "\n";
  if (!out) throw std::runtime_error("cannot write " + path);
}

// A run in which no session got a single frame measured nothing: a failure, with the reason
// the first failed session was given (a refusal, a token the server wants, ...).
void requireFrames(const Totals& t, const std::vector<apbr::client::SessionResult>& results) {
  if (t.withFrames > 0) return;
  std::string why = "no failure reported";
  for (const auto& result : results)
    if (!result.failure.empty()) {
      why = result.failure;
      break;
    }
  throw std::runtime_error(std::string(t.connected == 0 ? "no session connected" : "no session got a frame") + ": " + why);
}

} // namespace

int main(int argc, char** argv) {
  CLI::App app{"Load test for apbr-server: many scripted sessions at once"};
  LoadOptions o;
  addOptions(app, o);
  CLI11_PARSE(app, argc, argv);

  try {
    const auto scripts = loadScripts(o.scriptPaths);
    auto endpoint = apbr::client::parseUrl(o.url);
    endpoint.token = apbr::client::authToken(o.token);
    const std::string dataset = o.dataset.empty() ? firstDataset(endpoint) : o.dataset;
    const int threads =
        o.threads == 0 ? static_cast<int>(std::clamp(std::thread::hardware_concurrency(), 1u, 4u)) : o.threads;

    std::vector<apbr::client::SessionResult> results(static_cast<std::size_t>(o.sessions));
    apbr::client::MetricsResult metrics;
    runSessions(o, endpoint, dataset, scripts, threads, results, metrics);

    json report;
    report["url"] = o.url;
    report["dataset"] = dataset;
    report["sessions_requested"] = o.sessions;
    report["duration_s"] = o.duration;
    report["threads"] = threads;
    report["malformed_rate"] = o.malformedRate;
    report["seed"] = o.seed;
    report["per_session"] = reportSessions(results, scripts);
    const Totals totals = sumSessions(results);
    const FpsSpread spread = fpsSpread(totals.fps);
    const BudgetUse use = budgetUse(metrics);
    const double aggregateFps = double(totals.frames) / o.duration;
    report["total"] = totalJson(totals, spread, aggregateFps);
    report["malformed"] = malformedTotalJson(totals);
    report["metrics"] = metricsJson(metrics, use, o.metricsInterval);

    printSummary(o, totals, spread, aggregateFps, metrics, use);
    if (!o.jsonPath.empty()) writeReport(o.jsonPath, report);
    requireFrames(totals, results);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "apbr-load: %s\n", e.what());
    return 1;
  }
}
