#include "metrics.hpp"

#include "apbr/protocol/client_text.hpp"

#include <cmath>
#include <sstream>

namespace apbr::server {

std::optional<Refusal> refusalOf(protocol::ErrorCode code) {
  switch (code) {
  case protocol::ErrorCode::Unauthorized:
    return Refusal::Unauthorized;
  case protocol::ErrorCode::OriginNotAllowed:
    return Refusal::Origin;
  case protocol::ErrorCode::RateLimited:
    return Refusal::RateLimited;
  case protocol::ErrorCode::TooLarge:
    return Refusal::TooLarge;
  case protocol::ErrorCode::ServerFull:
    return Refusal::ServerFull;
  default:
    return std::nullopt;
  }
}

void Metrics::addFrame(std::int64_t bytes, double renderSeconds, double encodeSeconds,
                       std::optional<double> latencySeconds) {
  framesSent.fetch_add(1);
  bytesSent.fetch_add(bytes);
  std::lock_guard lock(timesMutex);
  renderSecondsSum += renderSeconds;
  ++renderCount;
  encodeSecondsSum += encodeSeconds;
  if (latencySeconds) {
    latencySecondsSum += *latencySeconds;
    ++latencyCount;
  }
}

namespace {

/// One sample with its HELP and TYPE lines.
void sample(std::ostringstream& out, std::string_view name, std::string_view type, std::string_view help, auto value) {
  out << "# HELP " << name << ' ' << help << "\n# TYPE " << name << ' ' << type << '\n' << name << ' ' << value << '\n';
}

void summary(std::ostringstream& out, std::string_view name, std::string_view help, double sum, std::int64_t count) {
  out << "# HELP " << name << ' ' << help << "\n# TYPE " << name << " summary\n"
      << name << "_sum " << sum << '\n'
      << name << "_count " << count << '\n';
}

/// A label value in the text format's escaping (backslash, quote, newline); the address is the
/// client's own text when trust_forwarded_for is set, so it is made printable first.
std::string labelValue(std::string_view text) {
  std::string out;
  for (const char c : protocol::printable(text, 64)) {
    if (c == '\\' || c == '"') out += '\\';
    out += c;
  }
  return out;
}

/// The admitted sessions, one labelled sample per session and figure.
void sessionList(std::ostringstream& out, const std::vector<SessionRecord>& sessions) {
  struct Figure {
    std::string_view name, type, help;
    double (*value)(const SessionRecord&);
  };
  static constexpr Figure kFigures[] = {
      {"apbr_session_budget_bytes", "gauge", "An admitted session's GPU budget.",
       [](const SessionRecord& s) { return double(s.budgetBytes); }},
      {"apbr_session_age_seconds", "gauge", "Since the session was admitted.",
       [](const SessionRecord& s) { return s.ageSeconds; }},
      {"apbr_session_idle_seconds", "gauge", "Since the session's last message.",
       [](const SessionRecord& s) { return s.idleSeconds; }},
      {"apbr_session_frames_sent", "gauge", "Frames the session was sent.",
       [](const SessionRecord& s) { return double(s.framesSent); }},
      {"apbr_session_frame_latency_seconds_sum", "gauge",
       "Per session: from a view-changing message to the first frame showing it, summed.",
       [](const SessionRecord& s) { return s.latencySecondsSum; }},
      {"apbr_session_frame_latency_seconds_count", "gauge", "Per session: the latencies summed.",
       [](const SessionRecord& s) { return double(s.latencyCount); }},
      {"apbr_session_frame_latency_seconds_max", "gauge", "Per session: the longest latency.",
       [](const SessionRecord& s) { return s.latencySecondsMax; }},
      {"apbr_session_longest_frame_wait_seconds", "gauge",
       "Per session: the longest from submitting a frame's render to sending it (time behind other sessions "
       "included).",
       [](const SessionRecord& s) { return s.longestFrameWaitSeconds; }},
      {"apbr_session_longest_frame_gap_seconds", "gauge",
       "Per session: the longest from the first render asked after a frame to the next frame sent (cancelled "
       "renders and time behind other sessions included, waits for acks not).",
       [](const SessionRecord& s) { return s.longestFrameGapSeconds; }},
      {"apbr_session_render_share", "gauge",
       "Per session: its share of the render time (render_shares; sessions are served time in proportion).",
       [](const SessionRecord& s) { return s.renderShare; }},
      {"apbr_session_render_seconds_total", "counter",
       "Per session: render time served (where frames take turns, GL or the CPU turn, the time its frames held the turn).",
       [](const SessionRecord& s) { return s.renderSeconds; }},
  };
  for (const auto& figure : kFigures) {
    out << "# HELP " << figure.name << ' ' << figure.help << "\n# TYPE " << figure.name << ' ' << figure.type << '\n';
    for (const auto& s : sessions) {
      // Counts and bytes as integers: the stream's default 6 digits would round a budget.
      const double value = figure.value(s);
      out << figure.name << "{session=\"" << s.id << "\",address=\"" << labelValue(s.address) << "\"} ";
      if (value == std::trunc(value) && std::fabs(value) < 9007199254740992.0)
        out << static_cast<std::int64_t>(value) << '\n';
      else
        out << value << '\n';
    }
  }
}

} // namespace

std::string metricsText(const Metrics& m, const MetricsGauges& gauges) {
  std::ostringstream out;
  sample(out, "apbr_sessions", "gauge", "Admitted WebSocket sessions.", gauges.sessions);
  sample(out, "apbr_frames_sent_total", "counter", "Frames sent to clients.", m.framesSent.load());
  sample(out, "apbr_bytes_sent_total", "counter", "Bytes of frame messages sent.", m.bytesSent.load());
  sample(out, "apbr_errors_total", "counter", "Error replies sent.", m.errors.load());
  sample(out, "apbr_frames_dropped_total", "counter", "View states replaced by newer ones before being sent.",
         m.framesDropped.load());
  sample(out, "apbr_frames_unchanged_total", "counter",
         "Requests answered with nothing: the view was refined and unchanged.", m.framesUnchanged.load());
  out << "# HELP apbr_histograms_total Histograms answered, computed from the bricks or from the cache.\n"
      << "# TYPE apbr_histograms_total counter\napbr_histograms_total{source=\"computed\"} "
      << m.histogramsComputed.load() << "\napbr_histograms_total{source=\"cached\"} " << m.histogramsCached.load()
      << '\n'
      << "# HELP apbr_refusals_total Requests, connections and messages refused, by reason.\n"
      << "# TYPE apbr_refusals_total counter\n";
  for (std::size_t i = 0; i < kRefusalNames.size(); ++i)
    out << "apbr_refusals_total{reason=\"" << kRefusalNames[i] << "\"} " << m.refusals[i].load() << '\n';
  {
    std::lock_guard lock(m.timesMutex);
    summary(out, "apbr_render_seconds", "Render time per frame.", m.renderSecondsSum, m.renderCount);
    summary(out, "apbr_encode_seconds", "Image encoding time per frame.", m.encodeSecondsSum, m.renderCount);
    summary(out, "apbr_frame_latency_seconds", "From a view-changing message to the first frame showing it.",
            m.latencySecondsSum, m.latencyCount);
  }
  sample(out, "apbr_sessions_admitted_max", "gauge", "Sessions admitted at most: max_sessions or the budgets.",
         gauges.sessionsAdmitted);
  sample(out, "apbr_sessions_per_address_max", "gauge", "WebSocket connections at most per client address.",
         gauges.sessionsPerAddress);
  sample(out, "apbr_session_budget_bytes_default", "gauge", "The GPU budget a session is admitted with.",
         gauges.sessionBudgetBytes);
  sample(out, "apbr_gpu_budget_reserved_bytes", "gauge", "The admitted sessions' GPU budgets together.",
         gauges.reservedBytes);
  sessionList(out, gauges.sessionList);
  sample(out, "apbr_render_slice_deadline_seconds", "gauge",
         "The turn's slice deadline (slice_deadline_ms); 0: no turn (CPU back end without cpu_turn).",
         gauges.sliceDeadlineSeconds);
  out << "# HELP apbr_render_slice_seconds Slices held on the turn (GL, or the CPU turn), boundary to boundary.\n"
         "# TYPE apbr_render_slice_seconds histogram\n";
  for (const auto& [bound, count] : gauges.sliceBuckets)
    out << "apbr_render_slice_seconds_bucket{le=\"" << bound << "\"} " << count << '\n';
  out << "apbr_render_slice_seconds_bucket{le=\"+Inf\"} " << gauges.slices << '\n'
      << "apbr_render_slice_seconds_sum " << gauges.sliceSecondsSum << '\n'
      << "apbr_render_slice_seconds_count " << gauges.slices << '\n';
  sample(out, "apbr_render_slice_seconds_max", "gauge", "The longest slice held on the turn (GL, or the CPU turn).",
         gauges.sliceSecondsLongest);
  sample(out, "apbr_gpu_budget_used_bytes", "gauge", "GPU memory charged over all sessions.", gauges.gpuUsedBytes);
  sample(out, "apbr_gpu_budget_bytes", "gauge", "The server's total GPU budget.", gauges.gpuBudgetBytes);
  out << "# HELP apbr_render_backend The back end rendering the frames (1 for the one in use).\n"
      << "# TYPE apbr_render_backend gauge\n";
  for (const char* name : {"gl", "cpu"})
    out << "apbr_render_backend{backend=\"" << name << "\"} " << (gauges.backend == name ? 1 : 0) << '\n';
  sample(out, "apbr_open_datasets", "gauge", "Datasets open, each shared by the sessions viewing it.",
         gauges.openDatasets);
  sample(out, "apbr_brick_cache_bytes", "gauge", "Host RAM held by the open datasets' brick caches.",
         gauges.brickCacheBytes);
  return out.str();
}

} // namespace apbr::server
