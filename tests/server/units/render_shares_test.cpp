// The slice_deadline_ms and render_shares keys (server/README.md): read from the JSON, checked
// against their ranges, and the share of an address not listed is 1; and their figures in
// /metrics (the sessions' shares and time served, the GL turn's slices).
#include "apbr/server/config.hpp"
#include "metrics.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

namespace apbr::server::test {
namespace {

TEST(RenderSharesConfig, SharesAreReadByAddressAndAnAddressNotListedHasShareOne) {
  ServerConfig config;
  EXPECT_EQ(config.sliceDeadlineMs, 50.0);
  EXPECT_EQ(config.renderShare("10.0.0.3"), 1.0);
  applyConfigJson(nlohmann::json::parse(R"({"render_shares": {"10.0.0.3": 3, "::1": 0.5}, "slice_deadline_ms": 20})"),
                  "/etc/apbr", config);
  EXPECT_NO_THROW(config.validate());
  EXPECT_EQ(config.renderShare("10.0.0.3"), 3.0);
  EXPECT_EQ(config.renderShare("::1"), 0.5);
  EXPECT_EQ(config.renderShare("10.0.0.4"), 1.0);
  EXPECT_EQ(config.sliceDeadlineMs, 20.0);
}

TEST(RenderSharesConfig, SharesAndDeadlinesOutOfRangeOrOfTheWrongTypeAreErrors) {
  for (const double share : {0.0, -1.0, 0.001, 101.0}) {
    ServerConfig config;
    config.renderShares = {{"10.0.0.3", share}};
    EXPECT_THROW(config.validate(), ConfigError) << share;
  }
  for (const double deadline : {0.0, 0.5, 10001.0}) {
    ServerConfig config;
    config.sliceDeadlineMs = deadline;
    EXPECT_THROW(config.validate(), ConfigError) << deadline;
  }
  ServerConfig config;
  EXPECT_THROW(applyConfigJson(nlohmann::json::parse(R"({"render_shares": [3]})"), "/etc/apbr", config), ConfigError);
  EXPECT_THROW(applyConfigJson(nlohmann::json::parse(R"({"render_shares": {"10.0.0.3": "3"}})"), "/etc/apbr", config),
               ConfigError);
  config.renderShares = {{"", 2.0}};
  EXPECT_THROW(config.validate(), ConfigError) << "a share names an address";
}

TEST(RenderSharesMetrics, SharesTimeServedAndTheSliceHistogramAreShown) {
  MetricsGauges gauges;
  SessionRecord session;
  session.id = 3;
  session.address = "10.0.0.3";
  session.renderShare = 3.0;
  session.renderSeconds = 1.5;
  gauges.sessionList = {session};
  gauges.sliceDeadlineSeconds = 0.05;
  gauges.slices = 3;
  gauges.sliceSecondsSum = 0.3;
  gauges.sliceSecondsLongest = 0.2;
  gauges.sliceBuckets = {{0.05, 1}, {0.1, 2}, {0.25, 3}};
  const auto text = metricsText(Metrics{}, gauges);
  auto has = [&](const std::string& line) { return text.find("\n" + line + "\n") != std::string::npos; };
  EXPECT_TRUE(has("apbr_session_render_share{session=\"3\",address=\"10.0.0.3\"} 3")) << text;
  EXPECT_TRUE(has("apbr_session_render_seconds_total{session=\"3\",address=\"10.0.0.3\"} 1.5"));
  EXPECT_TRUE(has("apbr_render_slice_deadline_seconds 0.05"));
  EXPECT_TRUE(has("# TYPE apbr_render_slice_seconds histogram"));
  EXPECT_TRUE(has("apbr_render_slice_seconds_bucket{le=\"0.1\"} 2"));
  EXPECT_TRUE(has("apbr_render_slice_seconds_bucket{le=\"+Inf\"} 3"));
  EXPECT_TRUE(has("apbr_render_slice_seconds_count 3"));
  EXPECT_TRUE(has("apbr_render_slice_seconds_max 0.2"));
}

} // namespace
} // namespace apbr::server::test
