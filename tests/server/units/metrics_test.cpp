// The /metrics text: every sample with its HELP and TYPE, the values as counted.
#include "metrics.hpp"

#include <gtest/gtest.h>

namespace apbr::server {
namespace {

bool hasLine(const std::string& text, const std::string& line) {
  return text.find("\n" + line + "\n") != std::string::npos || text.starts_with(line + "\n");
}

TEST(MetricsText, CountersGaugesAndSummariesAsCounted) {
  Metrics m;
  m.errors = 3;
  m.framesDropped = 4;
  m.framesUnchanged = 5;
  m.histogramsComputed = 6;
  m.histogramsCached = 7;
  m.refuse(Refusal::Origin);
  m.refuse(Refusal::Origin);
  m.refuse(Refusal::TlsHandshake);
  m.addFrame(1000, 0.5, 0.25, 0.75);
  m.addFrame(500, 0.5, 0.25, std::nullopt);
  MetricsGauges gauges{2, 100, 2000, 1, 4096};
  const auto text = metricsText(m, gauges);
  EXPECT_TRUE(hasLine(text, "# HELP apbr_sessions Admitted WebSocket sessions."));
  EXPECT_TRUE(hasLine(text, "# TYPE apbr_sessions gauge"));
  EXPECT_TRUE(hasLine(text, "apbr_sessions 2"));
  EXPECT_TRUE(hasLine(text, "# TYPE apbr_frames_sent_total counter"));
  EXPECT_TRUE(hasLine(text, "apbr_frames_sent_total 2"));
  EXPECT_TRUE(hasLine(text, "apbr_bytes_sent_total 1500"));
  EXPECT_TRUE(hasLine(text, "apbr_errors_total 3"));
  EXPECT_TRUE(hasLine(text, "apbr_frames_dropped_total 4"));
  EXPECT_TRUE(hasLine(text, "apbr_frames_unchanged_total 5"));
  EXPECT_TRUE(hasLine(text, "apbr_histograms_total{source=\"computed\"} 6"));
  EXPECT_TRUE(hasLine(text, "apbr_histograms_total{source=\"cached\"} 7"));
  EXPECT_TRUE(hasLine(text, "apbr_refusals_total{reason=\"origin\"} 2"));
  EXPECT_TRUE(hasLine(text, "apbr_refusals_total{reason=\"tls_handshake\"} 1"));
  EXPECT_TRUE(hasLine(text, "apbr_refusals_total{reason=\"unauthorized\"} 0"));
  EXPECT_TRUE(hasLine(text, "# TYPE apbr_render_seconds summary"));
  EXPECT_TRUE(hasLine(text, "apbr_render_seconds_sum 1"));
  EXPECT_TRUE(hasLine(text, "apbr_render_seconds_count 2"));
  EXPECT_TRUE(hasLine(text, "apbr_encode_seconds_sum 0.5"));
  EXPECT_TRUE(hasLine(text, "apbr_frame_latency_seconds_sum 0.75"));
  EXPECT_TRUE(hasLine(text, "apbr_frame_latency_seconds_count 1"));
  EXPECT_TRUE(hasLine(text, "apbr_gpu_budget_used_bytes 100"));
  EXPECT_TRUE(hasLine(text, "apbr_gpu_budget_bytes 2000"));
  EXPECT_TRUE(hasLine(text, "apbr_open_datasets 1"));
  EXPECT_TRUE(hasLine(text, "apbr_brick_cache_bytes 4096"));
  EXPECT_TRUE(text.ends_with("\n"));
}

TEST(MetricsText, TheSessionListHasOneLabelledSampleEachWithTheAddressEscaped) {
  MetricsGauges gauges;
  gauges.sessions = 2;
  gauges.sessionsAdmitted = 4;
  gauges.sessionsPerAddress = 2;
  SessionRecord first;
  first.id = 3;
  first.address = "10.0.0.1";
  first.budgetBytes = 512;
  first.latencySecondsSum = 0.5;
  first.latencyCount = 2;
  first.longestFrameWaitSeconds = 1.25;
  first.longestFrameGapSeconds = 2.5;
  SessionRecord forged;
  forged.id = 4;
  forged.address = "a\"}\nx";
  gauges.sessionList = {first, forged};
  const auto text = metricsText(Metrics{}, gauges);
  EXPECT_TRUE(hasLine(text, "apbr_sessions_admitted_max 4"));
  EXPECT_TRUE(hasLine(text, "apbr_sessions_per_address_max 2"));
  EXPECT_TRUE(hasLine(text, "apbr_session_budget_bytes{session=\"3\",address=\"10.0.0.1\"} 512"));
  EXPECT_TRUE(hasLine(text, "apbr_session_frame_latency_seconds_count{session=\"3\",address=\"10.0.0.1\"} 2"));
  EXPECT_TRUE(hasLine(text, "apbr_session_longest_frame_wait_seconds{session=\"3\",address=\"10.0.0.1\"} 1.25"));
  EXPECT_TRUE(hasLine(text, "apbr_session_longest_frame_gap_seconds{session=\"3\",address=\"10.0.0.1\"} 2.5"));
  // A quote and a newline in an address (X-Forwarded-For) cannot end the label or the line.
  EXPECT_TRUE(hasLine(text, "apbr_session_budget_bytes{session=\"4\",address=\"a\\\"}\\\\nx\"} 0")) << text;
}

TEST(MetricsText, TheRenderBackEndInUseIsOne) {
  MetricsGauges gauges;
  gauges.backend = "cpu";
  const auto text = metricsText(Metrics{}, gauges);
  EXPECT_TRUE(hasLine(text, "# TYPE apbr_render_backend gauge"));
  EXPECT_TRUE(hasLine(text, "apbr_render_backend{backend=\"cpu\"} 1"));
  EXPECT_TRUE(hasLine(text, "apbr_render_backend{backend=\"gl\"} 0"));
  const auto unknown = metricsText(Metrics{}, {});
  EXPECT_TRUE(hasLine(unknown, "apbr_render_backend{backend=\"cpu\"} 0")) << "none before the worker has resolved it";
  EXPECT_TRUE(hasLine(unknown, "apbr_render_backend{backend=\"gl\"} 0"));
}

TEST(MetricsText, EveryRefusalHasItsLabel) {
  const auto text = metricsText(Metrics{}, {});
  for (const auto name : kRefusalNames)
    EXPECT_TRUE(hasLine(text, "apbr_refusals_total{reason=\"" + std::string(name) + "\"} 0")) << name;
}

TEST(MetricsText, RefusalCodesAreTheAccessAndAdmissionOnes) {
  EXPECT_EQ(refusalOf(protocol::ErrorCode::Unauthorized), Refusal::Unauthorized);
  EXPECT_EQ(refusalOf(protocol::ErrorCode::OriginNotAllowed), Refusal::Origin);
  EXPECT_EQ(refusalOf(protocol::ErrorCode::RateLimited), Refusal::RateLimited);
  EXPECT_EQ(refusalOf(protocol::ErrorCode::TooLarge), Refusal::TooLarge);
  EXPECT_EQ(refusalOf(protocol::ErrorCode::ServerFull), Refusal::ServerFull);
  EXPECT_FALSE(refusalOf(protocol::ErrorCode::BadValue));
  EXPECT_FALSE(refusalOf(protocol::ErrorCode::IdleTimeout));
}

} // namespace
} // namespace apbr::server
