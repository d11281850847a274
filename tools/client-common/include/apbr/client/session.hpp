#pragma once
// Scripted WebSocket sessions against apbr-server (protocol/README.md), for apbr-client (one
// session) and apbr-load (many on one io_context). The Beast code stays in src/session.cpp.
#include "apbr/client/script.hpp"
#include "apbr/protocol/messages.hpp"

#include <cstddef>
#include <cstdint>
#include <functional>
#include <map>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <vector>

namespace apbr::client {

/// ws://HOST:PORT/PATH (or http://, for /metrics). Throws std::invalid_argument naming the problem.
struct Endpoint {
  std::string host;
  std::string port;
  std::string target; // "/ws"
  std::string token;  // sent as "Authorization: Bearer TOKEN" on every request; empty: none
};
Endpoint parseUrl(const std::string& url);
/// The token a tool sends: `option` if given, else the APBR_AUTH_TOKEN environment variable
/// (the server's own, so that one secret serves both), else none.
std::string authToken(const std::string& option);

/// One received frame, as a session saw it.
struct FrameRecord {
  std::int64_t index = 0;         // 1, 2, ... in the order received, per session
  protocol::FrameHeader header;
  std::int64_t messageBytes = 0;  // the whole binary message
  std::int64_t command = -1;      // the script command whose message the frame shows; -1: none
  std::int64_t pathFrame = -1;    // within a path, orbit or zoom: the camera's index; else -1
  std::int64_t loop = 0;          // apbr-load repeats scripts: the repetition
  double seconds = 0.0;           // received, since the session connected
  std::optional<double> latencyMs; // the first frame showing a message: from its sending to now
};

/// Called on the session's strand for every frame, before it is acknowledged.
using FrameSink = std::function<void(const FrameRecord& frame, std::span<const std::byte> image)>;

struct SessionOptions {
  Endpoint endpoint;
  std::string dataset;
  std::shared_ptr<const Script> script;
  std::string clientName = "apbr-client";
  /// apbr-load: repeat the script until the duration ends, count errors and go on.
  /// apbr-client: run it once, and stop at the first server error.
  bool loop = false;
  std::optional<double> durationSeconds;
  double connectTimeoutSeconds = 10.0;
  FrameSink onFrame;
  /// Bad messages (malformed.hpp) mixed in once the dataset is open, at this mean rate per
  /// second (a Poisson process), one awaiting its answer at a time; 0: none. At most
  /// kMaxMalformedRate: beyond it the server's rate limit, not the parser, would answer.
  double malformedRate = 0.0;
  std::uint64_t malformedSeed = 0; // picks the kinds and the gaps: runs with one seed repeat
};

inline constexpr double kMaxMalformedRate = 100.0;
/// A bad message unanswered this long counts as unanswered (an unexpected error).
inline constexpr double kMalformedAnswerTimeoutSeconds = 30.0;

/// Bad messages of one kind, as a session sent them and the server answered.
struct MalformedCount {
  std::int64_t sent = 0;
  std::int64_t answered = 0; // with the expected code and request id
};

/// At most this many latencies are kept per session (a uniform sample of them all beyond it),
/// and this many error texts.
inline constexpr std::size_t kMaxLatencySamples = 65536;
inline constexpr std::size_t kMaxErrorTexts = 32;

struct SessionResult {
  bool connected = false;  // the WebSocket handshake succeeded
  bool refused = false;    // server_full at hello
  bool completed = false;  // the script ran to its end (or, looping, until the duration ended)
  std::string failure;     // the first thing that stopped the session early; empty: none
  std::int64_t errorCount = 0;
  std::map<std::string, std::int64_t> errorsByCode;
  std::vector<std::string> errors;   // "code: message", the first kMaxErrorTexts
  std::int64_t frames = 0;
  std::int64_t bytes = 0;
  std::int64_t opbrFrames = 0;
  std::int64_t ipbrFrames = 0;
  std::int64_t rendererChanges = 0;  // consecutive frames rendered by different methods
  std::int64_t stillFrames = 0;
  std::int64_t stillTimeouts = 0;    // wait_until_still that ran into its timeout
  std::int64_t loops = 0;            // complete runs of the script
  std::vector<double> latenciesMs;   // see kMaxLatencySamples
  std::int64_t latencyCount = 0;     // all latencies measured
  double longestGapSeconds = 0.0;    // between consecutive frames; looping, also last frame to the end
  double firstFrameSeconds = -1.0;   // since connected
  double runSeconds = 0.0;           // connected to closed
  std::optional<protocol::Stats> lastStats;
  std::string sessionId;             // welcome.session
  std::int64_t budgetBytes = 0;      // welcome.budget_bytes

  // With SessionOptions::malformedRate. errorCount above counts every error but the expected
  // answers to bad messages.
  std::map<std::string, MalformedCount> malformed; // by malformedKindName
  std::int64_t malformedFollowedByFrame = 0; // bad messages after which a frame still came
  std::int64_t malformedUnansweredAtEnd = 0; // sent within the answer timeout of the session's end
  /// Errors answering well-formed messages, answers with the wrong code, bad messages left
  /// unanswered past kMalformedAnswerTimeoutSeconds; not rate_limited nor server_full.
  std::int64_t unexpectedErrors = 0;
  std::vector<std::string> unexpectedTexts;  // the first kMaxErrorTexts
  std::int64_t rateLimited = 0;              // rate_limited errors
};

struct MetricsSample {
  double seconds = 0.0;  // since the sampler started
  double sessions = 0.0;
  double budgetUsedBytes = 0.0;
  double budgetBytes = 0.0;
};

/// At most this many /metrics samples are kept (about 28 hours at 10 Hz).
inline constexpr std::size_t kMaxMetricsSamples = 1'000'000;

struct MetricsResult {
  std::vector<MetricsSample> samples;
  std::int64_t failures = 0;  // requests that failed or timed out, or answers without the gauges
  std::string lastFailure;
};

/// A synchronous GET (for the dataset list before a run): the body of a 200 answer, at most
/// 64 MiB; throws std::runtime_error naming the URL and the problem, after timeoutSeconds at most.
std::string httpGet(const Endpoint& endpoint, double timeoutSeconds);

/// Prometheus text exposition: "name value" lines (labels and comments skipped).
std::map<std::string, double> parsePrometheus(std::string_view text);

/// Runs sessions (and an optional /metrics sampler) on one io_context with `threads` threads,
/// each session on its own strand.
class SessionRunner {
public:
  explicit SessionRunner(int threads);
  ~SessionRunner();
  SessionRunner(const SessionRunner&) = delete;
  SessionRunner& operator=(const SessionRunner&) = delete;

  /// `result` must outlive run().
  void addSession(SessionOptions options, SessionResult& result);
  /// GET endpoint.target every interval until the last session ends.
  void sampleMetrics(Endpoint endpoint, double intervalSeconds, MetricsResult& result);
  /// Starts everything added and returns when every session has ended.
  void run();

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::client
