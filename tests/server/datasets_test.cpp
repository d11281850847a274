// The server's datasets (server/README.md keys `brick_cache_mb`, `dataset_rescan_s`): sessions
// viewing the same store share one open dataset and its host brick cache, a store replaced on
// disk is opened afresh, and stores added to or removed from a data root while the server runs
// are seen after the rescan interval. Nothing here renders: histograms read the bricks.
#include "server_harness.hpp"
#include "test_support.hpp"

#include "apbr/server/config.hpp"
#include "apbr/server/server.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <chrono>
#include <functional>
#include <memory>
#include <string>
#include <thread>
#include <vector>

namespace {

using namespace apbr::test;
using json = nlohmann::json;

std::unique_ptr<apbr::server::Server> startServer(const std::filesystem::path& root, double rescanSeconds) {
  apbr::server::ServerConfig config;
  config.port = 0;
  config.dataRoots = {root};
  config.gpuBudgetMb = 256;
  config.sessionBudgetMb = 32;
  config.datasetRescanSeconds = rescanSeconds;
  config.logLevel = "warn";
  auto server = std::make_unique<apbr::server::Server>(config);
  server->start(2);
  return server;
}

double metricOf(unsigned short port, const std::string& name) { return metric(httpGet(port, "/metrics").body, name); }

/// Polls the metric until it equals `expected` or kReplyTimeout passes (sessions are freed on
/// the render thread after their socket closes).
double waitForMetric(unsigned short port, const std::string& name, double expected) {
  const auto deadline = std::chrono::steady_clock::now() + kReplyTimeout;
  double v = metricOf(port, name);
  while (v != expected && std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(std::chrono::milliseconds(20));
    v = metricOf(port, name);
  }
  return v;
}

std::vector<std::string> listedNames(unsigned short port) {
  std::vector<std::string> names;
  const auto reply = json::parse(httpGet(port, "/api/datasets").body);
  for (const auto& d : reply.at("list")) names.push_back(d.at("name").get<std::string>());
  return names;
}

bool listed(unsigned short port, const std::string& name) {
  const auto names = listedNames(port);
  return std::find(names.begin(), names.end(), name) != names.end();
}

/// A session that said hello and opened `dataset`; `reply` is the open's answer. The server
/// follows an open with one histogram of step 0 per field, on its histogram thread (from the
/// store's value counts, or where it has none by reading the bricks through the brick cache);
/// they are awaited here.
struct Viewer {
  Viewer(unsigned short port, const std::string& dataset) : client(port) {
    client.send(R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":32,"height":32}})");
    EXPECT_TRUE(client.readText("welcome"));
    client.send(json{{"type", "open"}, {"id", "open"}, {"dataset", dataset}}.dump());
    std::size_t fields = 0;
    for (int i = 0; i < 16; ++i) { // bound: far more than the replies to one open
      const auto message = client.read();
      if (!message) break;
      if (message->binary) continue;
      auto j = json::parse(message->data);
      if (j.at("type") == "error") {
        reply = j;
        break;
      }
      if (j.at("type") == "opened") {
        reply = j;
        fields = j.at("transfer_functions").size();
      }
      if (j.at("type") == "histogram") histograms.push_back(j.at("bins"));
      if (opened() && histograms.size() == fields) break;
    }
  }
  bool opened() const { return code() == "opened"; }
  /// The reply's type, or for an error its code; empty before any reply.
  std::string code() const {
    if (!reply.is_object()) return "";
    return reply.at("type") == "error" ? reply.at("code").get<std::string>() : reply.at("type").get<std::string>();
  }
  WsClient client;
  json reply;
  std::vector<json> histograms; // the bins of each, in the order received
};

TEST(Datasets, SessionsViewingOneStoreShareItsOpenDatasetAndBrickCache) {
  TempDir dir;
  // One level each and no value counts (stores written before them): the histograms then read
  // level 0 through the cache, and the frames read the same bricks, so the cache's bytes are the
  // same whichever comes first (a multiscale store's histograms keep nothing, and its frames
  // read coarse levels first: renderer/README.md).
  writeTestStore(dir / "tiny.zarr", {32, 16, 16}, 1, 1);
  writeTestStore(dir / "other.zarr", {16, 16, 16}, 1, 1);
  for (const char* store : {"tiny.zarr", "other.zarr"}) std::filesystem::remove_all(dir / store / "value_counts");
  auto server = startServer(dir.path(), 10.0);
  const auto port = server->port();
  EXPECT_EQ(metricOf(port, "apbr_open_datasets"), 0.0);
  EXPECT_EQ(metricOf(port, "apbr_brick_cache_bytes"), 0.0);
  {
    Viewer a(port, "tiny");
    ASSERT_TRUE(a.opened()) << a.reply.dump();
    EXPECT_EQ(metricOf(port, "apbr_open_datasets"), 1.0);
    const double one = metricOf(port, "apbr_brick_cache_bytes"); // step 0's bricks, read once
    EXPECT_GT(one, 0.0);
    const double fields = static_cast<double>(a.reply.at("transfer_functions").size());
    EXPECT_EQ(metricOf(port, "apbr_histograms_total{source=\"computed\"}"), fields);
    EXPECT_EQ(metricOf(port, "apbr_histograms_total{source=\"cached\"}"), 0.0);
    // The second session shares the open dataset: its brick cache holds no more than before,
    // and the histograms of the same step are the ones already computed.
    Viewer b(port, "tiny");
    ASSERT_TRUE(b.opened()) << b.reply.dump();
    EXPECT_EQ(metricOf(port, "apbr_open_datasets"), 1.0);
    EXPECT_EQ(metricOf(port, "apbr_brick_cache_bytes"), one);
    EXPECT_EQ(metricOf(port, "apbr_histograms_total{source=\"computed\"}"), fields);
    EXPECT_EQ(metricOf(port, "apbr_histograms_total{source=\"cached\"}"), fields);
    EXPECT_EQ(b.histograms, a.histograms);

    Viewer c(port, "other");
    ASSERT_TRUE(c.opened());
    EXPECT_EQ(metricOf(port, "apbr_open_datasets"), 2.0);
    EXPECT_GT(metricOf(port, "apbr_brick_cache_bytes"), one);
    a.client.close();
    // `b` still views tiny: it stays open.
    EXPECT_EQ(waitForMetric(port, "apbr_sessions", 2.0), 2.0);
    EXPECT_EQ(metricOf(port, "apbr_open_datasets"), 2.0);
  }
  // With every session gone nothing is held: the datasets and their caches are freed.
  EXPECT_EQ(waitForMetric(port, "apbr_sessions", 0.0), 0.0);
  EXPECT_EQ(waitForMetric(port, "apbr_open_datasets", 0.0), 0.0);
  EXPECT_EQ(metricOf(port, "apbr_brick_cache_bytes"), 0.0);
}

TEST(Datasets, AStoreReplacedOnDiskIsOpenedAfreshWhileTheOldOneServesItsSessions) {
  TempDir dir;
  writeTestStore(dir / "flow.zarr", {32, 16, 16}, 1);
  auto server = startServer(dir.path(), 0.0);
  const auto port = server->port();
  Viewer old(port, "flow");
  ASSERT_TRUE(old.opened());

  // Replaced as a writer commits a store: written beside it, then renamed over the old one.
  writeTestStore(dir / "flow.zarr.partial-1", {16, 16, 32}, 2);
  std::filesystem::remove_all(dir / "flow.zarr");
  std::filesystem::rename(dir / "flow.zarr.partial-1", dir / "flow.zarr");

  Viewer fresh(port, "flow");
  ASSERT_TRUE(fresh.opened()) << fresh.reply.dump();
  EXPECT_EQ(metricOf(port, "apbr_open_datasets"), 2.0);
  EXPECT_NE(fresh.reply.at("camera"), old.reply.at("camera")) << "the new store is framed by its own bounds";
  // A third session gets the new one, shared.
  Viewer third(port, "flow");
  ASSERT_TRUE(third.opened());
  EXPECT_EQ(third.reply.at("camera"), fresh.reply.at("camera"));
  EXPECT_EQ(metricOf(port, "apbr_open_datasets"), 2.0);
  old.client.close();
  EXPECT_EQ(waitForMetric(port, "apbr_open_datasets", 1.0), 1.0);
}

TEST(Datasets, StoresAddedOrRemovedWhileRunningAreSeenAfterTheRescanInterval) {
  TempDir dir;
  writeTestStore(dir / "first.zarr", {16, 16, 16}, 1);
  constexpr double kRescan = 0.2;
  auto server = startServer(dir.path(), kRescan);
  const auto port = server->port();
  EXPECT_EQ(listedNames(port), std::vector<std::string>{"first"});

  writeTestStore(dir / "added.zarr", {16, 16, 16}, 1);
  std::this_thread::sleep_for(std::chrono::duration<double>(2 * kRescan));
  // Opening a name the last scan did not have scans again (one is due): no wait for a listing.
  Viewer viewer(port, "added");
  EXPECT_TRUE(viewer.opened()) << viewer.reply.dump();
  EXPECT_TRUE(listed(port, "added"));

  std::filesystem::remove_all(dir / "added.zarr");
  std::this_thread::sleep_for(std::chrono::duration<double>(2 * kRescan));
  EXPECT_FALSE(listed(port, "added"));
  Viewer late(port, "added");
  EXPECT_EQ(late.code(), "unknown_dataset") << late.reply.dump();
  EXPECT_EQ(listedNames(port), std::vector<std::string>{"first"});
}

TEST(Datasets, TheListingNamesEachStoresLevelsOfDetail) {
  TempDir dir;
  writeTestStore(dir / "pyramid.zarr", {40, 20, 16}, 1); // bricks of 16: 40 -> 20 -> 10 fits one
  auto server = startServer(dir.path(), 0.0);
  const auto list = json::parse(httpGet(server->port(), "/api/datasets").body).at("list");
  ASSERT_EQ(list.size(), 1u);
  const auto& levels = list[0].at("levels");
  ASSERT_EQ(levels.size(), 3u) << list[0].dump();
  EXPECT_EQ(levels[0].at("dims"), list[0].at("dims"));
  EXPECT_EQ(levels[1].at("dims"), json::array({20, 10, 8}));
  EXPECT_EQ(levels[2].at("dims"), json::array({10, 5, 4}));
  EXPECT_EQ(levels[2].at("spacing")[0].get<double>(), 4.0 * list[0].at("spacing")[0].get<double>());
}

TEST(Datasets, WithRescansOffTheListIsTheOneFromTheStart) {
  TempDir dir;
  writeTestStore(dir / "first.zarr", {16, 16, 16}, 1);
  auto server = startServer(dir.path(), 0.0);
  const auto port = server->port();
  writeTestStore(dir / "added.zarr", {16, 16, 16}, 1);
  std::this_thread::sleep_for(std::chrono::milliseconds(100));
  EXPECT_EQ(listedNames(port), std::vector<std::string>{"first"});
  Viewer viewer(port, "added");
  EXPECT_EQ(viewer.code(), "unknown_dataset") << viewer.reply.dump();
}

TEST(DatasetsConfig, KeysReadFromJsonAndOutOfRangeAreErrors) {
  apbr::server::ServerConfig config;
  apbr::server::applyConfigJson(json{{"brick_cache_mb", 1024}, {"dataset_rescan_s", 2.5}}, ".", config);
  EXPECT_EQ(config.brickCacheMb, 1024);
  EXPECT_EQ(config.datasetRescanSeconds, 2.5);
  EXPECT_NO_THROW(config.validate());
  EXPECT_THROW(apbr::server::applyConfigJson(json{{"brick_cache_mb", 1.5}}, ".", config), apbr::server::ConfigError);
  const auto invalid = [](const std::function<void(apbr::server::ServerConfig&)>& change) {
    apbr::server::ServerConfig c;
    change(c);
    EXPECT_THROW(c.validate(), apbr::server::ConfigError);
  };
  invalid([](auto& c) { c.brickCacheMb = -1; });
  invalid([](auto& c) { c.brickCacheMb = (1 << 20) + 1; });
  invalid([](auto& c) { c.datasetRescanSeconds = -0.1; });
  invalid([](auto& c) { c.datasetRescanSeconds = 86401.0; });
}

} // namespace
