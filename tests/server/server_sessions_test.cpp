// What a session does beyond frames: histograms, playback, scripts, the I-PBR budget falling back
// to O-PBR, and the GPU memory a session holds given back when it ends.
#include "server_fixture.hpp"

namespace {

using namespace apbr::test; // the harness and the fixture: ServerFixture, WsClient, decode, ...

TEST_P(ServerFixture, OpenSendsOneHistogramPerFieldCountingEveryVoxel) {
  WsClient client(port());
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  const auto datasets = client.readText("datasets");
  ASSERT_TRUE(datasets);
  nlohmann::json tiny;
  for (const auto& d : datasets->at("list"))
    if (d.at("name") == "tiny") tiny = d;
  client.send(kOpen);
  ASSERT_TRUE(client.readText("opened"));
  const std::int64_t voxels = 48 * 24 * 24; // the synthetic scene has no missing voxels
  for (const auto& field : tiny.at("fields")) {
    const auto histogram = client.readText("histogram");
    ASSERT_TRUE(histogram);
    EXPECT_EQ(histogram->at("field"), field.at("name"));
    EXPECT_EQ(histogram->at("request_id"), 2);
    EXPECT_EQ(histogram->at("step"), 0);
    EXPECT_EQ(histogram->at("bins").size(), 256u);
    EXPECT_EQ(histogram->at("range"), field.at("range"));
    std::int64_t sum = 0;
    for (const auto& n : histogram->at("bins")) sum += n.get<std::int64_t>();
    EXPECT_EQ(sum, voxels) << field.at("name");
  }
}

TEST_P(ServerFixture, HistogramRequestBinsNestInTheFinerOnes) {
  WsClient client(port());
  startSession(client);
  client.send(R"({"type":"histogram_request","id":"h","field":"no-such-field","bins":16})");
  const auto unknown = client.readText("error");
  ASSERT_TRUE(unknown);
  EXPECT_EQ(unknown->at("code"), "bad_value");
  EXPECT_EQ(unknown->at("request_id"), "h");
  // The field names of the store, in order.
  const apbr::renderer::ZarrStore store(*dir_ / "data" / "tiny.zarr");
  const std::string name = store.info().fields[0].name;
  client.send(R"({"type":"histogram_request","id":"fine","field":")" + name + R"(","bins":256})");
  client.send(R"({"type":"histogram_request","id":"coarse","field":")" + name + R"(","step":0,"bins":16})");
  std::optional<nlohmann::json> fine, coarse;
  for (int i = 0; i < 8 && !(fine && coarse); ++i) {
    auto h = client.readText("histogram");
    ASSERT_TRUE(h);
    if (h->at("request_id") == "fine") fine = h;
    if (h->at("request_id") == "coarse") coarse = h;
  }
  ASSERT_TRUE(fine && coarse);
  ASSERT_EQ(coarse->at("bins").size(), 16u);
  // Equal-width bins over one range: each coarse bin holds exactly 16 fine ones.
  for (std::size_t b = 0; b < 16; ++b) {
    std::int64_t sum = 0;
    for (std::size_t k = 0; k < 16; ++k) sum += fine->at("bins")[16 * b + k].get<std::int64_t>();
    EXPECT_EQ(coarse->at("bins")[b].get<std::int64_t>(), sum) << "bin " << b;
  }
  client.send(R"({"type":"histogram_request","id":"late","field":")" + name + R"(","step":3})");
  const auto late = client.readText("error");
  ASSERT_TRUE(late);
  EXPECT_EQ(late->at("code"), "out_of_range");
}

/// Opens the four-step store, sends `render` (none when empty), plays the steps once at 8 steps/s
/// and reads frames up to the still frame of the last step: the playing frames (those answering
/// the play request) into `playing`. Each shows a step no earlier than the one before (no loop).
void playStepsOnce(WsClient& client, const std::string& render, std::vector<DecodedImage>& playing) {
  client.send(kHello);
  ASSERT_TRUE(client.readText("welcome"));
  client.send(R"({"type":"open","id":2,"dataset":"steps"})");
  ASSERT_TRUE(client.readText("opened"));
  if (!render.empty()) client.send(render);
  client.send(R"({"type":"time","id":"play","play":true,"rate":8,"loop":false})");
  std::vector<DecodedImage> seen;
  const auto last = readFramesUntil(
      client, [](const DecodedImage& f) { return f.header.still && f.header.step == 3; }, 64, &seen);
  ASSERT_TRUE(last) << seen.size() << " frames, none still at step 3";
  std::int64_t previous = 0;
  for (auto& frame : seen) {
    if (!isRequest(frame.header.requestId, std::string("play"))) continue;
    EXPECT_GE(frame.header.step, previous) << "frame " << frame.header.frame; // no loop: never back
    previous = frame.header.step;
    playing.push_back(std::move(frame));
  }
}

TEST_P(ServerFixture, PlaybackAdvancesTheStepsAndStopsOnTheLast) {
  WsClient client(port());
  std::vector<DecodedImage> playing;
  playStepsOnce(client, R"({"type":"render","mode":"opbr","target_quality":{"ensembles":2}})", playing);
  EXPECT_GE(playing.size(), 2u);
  client.send(R"({"type":"stats_request","id":"s"})");
  const auto stats = client.readText("stats");
  ASSERT_TRUE(stats);
  EXPECT_EQ(stats->at("step"), 3);
  EXPECT_GE(stats->at("steps_skipped").get<std::int64_t>(), 0);
}

TEST_P(ServerFixture, PlaybackOfStepsWhoseBricksFitDrawsIpbrInPlayOrder) {
  // Mode auto: a step of this store fits the session's budget many times over, so playback draws
  // I-PBR from the bricks (read ahead into the host cache), not O-PBR from particle sets.
  WsClient client(port());
  std::vector<DecodedImage> playing;
  playStepsOnce(client, "", playing);
  for (const auto& frame : playing)
    EXPECT_EQ(frame.header.renderer, apbr::protocol::RenderMethod::Ipbr) << "frame " << frame.header.frame;
  EXPECT_GE(playing.size(), 2u);
}

TEST_P(ServerFixture, ScriptRunsItsCommandsInOrder) {
  WsClient client(port());
  startSession(client);
  client.send(R"({"type":"script","id":"s1","commands":[
      {"type":"render","target_quality":{"ensembles":2}},
      {"type":"camera","eye":[40,-30,30],"target":[12,6,6],"up":[0,0,1]},
      {"type":"wait_until_still","timeout_seconds":60},
      {"type":"camera","eye":[44,-30,30],"target":[12,6,6],"up":[0,0,1]}]})");
  std::optional<nlohmann::json> done;
  std::vector<std::int64_t> commands;
  for (int i = 0; i < 128 && !done; ++i) {
    const auto message = client.read();
    ASSERT_TRUE(message);
    if (message->binary) {
      const auto frame = decode(message->data);
      client.send(R"({"type":"ack","frame":)" + std::to_string(frame.header.frame) + "}");
      if (frame.header.scriptCommand) {
        EXPECT_TRUE(isRequest(frame.header.requestId, std::string("s1")));
        commands.push_back(*frame.header.scriptCommand);
      }
      continue;
    }
    const auto j = nlohmann::json::parse(message->data);
    if (j.at("type") == "script_done") done = j;
  }
  ASSERT_TRUE(done);
  EXPECT_EQ(done->at("status"), "completed");
  EXPECT_EQ(done->at("commands_run"), 4);
  EXPECT_EQ(done->at("frames").get<std::size_t>(), commands.size());
  ASSERT_FALSE(commands.empty());
  EXPECT_TRUE(std::is_sorted(commands.begin(), commands.end()));
  // The render command's frame may come first; the first camera's frames must be there, and the
  // last camera's first frame ends the script.
  EXPECT_NE(std::find(commands.begin(), commands.end(), 1), commands.end());
  EXPECT_EQ(commands.back(), 3);
}

TEST_P(ServerFixture, ScriptCommandThatFailsEndsTheScript) {
  WsClient client(port());
  startSession(client);
  client.send(R"({"type":"script","id":"bad","commands":[{"type":"render","lr":3},{"type":"time","step":5}]})");
  const auto error = client.readText("error");
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "out_of_range");
  EXPECT_EQ(error->at("request_id"), "bad");
  EXPECT_EQ(error->at("message").get<std::string>().rfind("script.commands[1]: ", 0), 0u) << error->at("message");
  const auto done = client.readText("script_done");
  ASSERT_TRUE(done);
  EXPECT_EQ(done->at("status"), "failed");
  EXPECT_EQ(done->at("commands_run"), 1);
}

TEST_P(ServerFixture, NewMessageCancelsARunningScript) {
  WsClient client(port());
  startSession(client);
  client.send(R"({"type":"script","id":"long","commands":[{"type":"wait","seconds":600}]})");
  client.send(R"({"type":"render","id":"me","lr":3})");
  const auto done = client.readText("script_done");
  ASSERT_TRUE(done);
  EXPECT_EQ(done->at("request_id"), "long");
  EXPECT_EQ(done->at("status"), "cancelled");
}

/// A server with a 1 MiB session budget (the smallest the configuration takes) over "big":
/// bricks of 8 voxels, many small (field, brick) slots, about 4 MB in all for both fields at
/// level 0. Started with levels of detail on or off.
struct BigDatasetServer {
  BigDatasetServer(const ServerBackend& backend, bool lod, int maxUnackedFrames = 2) {
    apbr::renderer::SynthOptions options;
    options.dims = {160, 64, 64};
    options.steps = 1;
    options.brickSize = 8;
    options.threads = 2;
    apbr::renderer::StoreWriteOptions storeOptions;
    storeOptions.threads = 2;
    std::filesystem::create_directories(dir / "data");
    apbr::renderer::writeSyntheticScene(dir / "data" / "big.zarr", options, storeOptions);
    apbr::server::ServerConfig config;
    config.port = 0;
    config.dataRoots = {dir / "data"};
    config.gpuBudgetMb = 1;
    config.sessionBudgetMb = 1;
    config.logLevel = "err";
    config.backend = backend.backend;
    config.gpu = backend.gpu;
    config.lod = lod;
    config.maxUnackedFrames = maxUnackedFrames;
    server.emplace(config);
    server->start(1);
  }
  /// A session at a 32 x 24 viewport with "big" open, forced to I-PBR.
  void openForcedIpbr(WsClient& client) {
    client.send(R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":32,"height":24}})");
    ASSERT_TRUE(client.readText("welcome"));
    client.send(R"({"type":"open","id":2,"dataset":"big"})");
    ASSERT_TRUE(client.readText("opened"));
    client.send(R"({"type":"render","id":"force","mode":"ipbr","target_quality":{"ensembles":2}})");
  }
  apbr::test::TempDir dir;
  std::optional<apbr::server::Server> server;
};

void ipbrBeyondTheBudgetFallsBackToOpbr(const ServerBackend& backend) {
  // Level 0: a coarse level of "big" would fit the 1 MiB, and bricks over the budget are the point.
  BigDatasetServer big(backend, false);
  WsClient client(big.server->port());
  big.openForcedIpbr(client);
  if (::testing::Test::HasFatalFailure()) return;
  std::optional<nlohmann::json> error;
  std::vector<DecodedImage> frames;
  for (int i = 0; i < 64 && (!error || frames.empty()); ++i) {
    const auto message = client.read();
    ASSERT_TRUE(message);
    if (message->binary) {
      frames.push_back(decode(message->data));
      client.send(R"({"type":"ack","frame":)" + std::to_string(frames.back().header.frame) + "}");
      continue;
    }
    const auto j = nlohmann::json::parse(message->data);
    if (j.at("type") == "error") {
      EXPECT_FALSE(error) << "budget_exceeded is answered once: " << j.dump();
      error = j;
    }
  }
  ASSERT_TRUE(error);
  EXPECT_EQ(error->at("code"), "budget_exceeded");
  EXPECT_EQ(error->at("fatal"), false);
  // README 5.7: O-PBR renders meanwhile, and the session goes on.
  ASSERT_FALSE(frames.empty());
  EXPECT_EQ(frames.back().header.renderer, apbr::protocol::RenderMethod::Opbr);
  client.send(R"({"type":"stats_request","id":"s"})");
  const auto stats = client.readText("stats");
  ASSERT_TRUE(stats);
  EXPECT_GT(stats->at("s_d_bytes").get<std::int64_t>(), stats->at("budget_bytes").get<std::int64_t>())
      << "the dataset must not fit the budget for this test to mean anything";
  EXPECT_EQ(stats->at("renderer"), "opbr");
}

TEST(ServerBudget, ACoarseLevelBringsTheSameViewInsideTheBudget) {
  // The dataset and budget of the test below with levels of detail on (the default): the view
  // draws a coarse level, whose bricks fit the 1 MiB, so forced I-PBR renders I-PBR.
  BigDatasetServer big(kCpuBackend, true);
  WsClient client(big.server->port());
  big.openForcedIpbr(client);
  if (HasFatalFailure()) return;
  std::optional<DecodedImage> last;
  for (int i = 0; i < 64; ++i) {
    const auto message = client.read();
    ASSERT_TRUE(message);
    if (message->binary) {
      last = decode(message->data);
      client.send(R"({"type":"ack","frame":)" + std::to_string(last->header.frame) + "}");
      // The final frame: before it, coarser levels may stand in while the view's are read.
      if (last->header.renderer == apbr::protocol::RenderMethod::Ipbr && last->header.still) break;
      continue;
    }
    const auto j = nlohmann::json::parse(message->data);
    ASSERT_NE(j.at("type"), "error") << j.dump();
  }
  ASSERT_TRUE(last);
  EXPECT_EQ(last->header.renderer, apbr::protocol::RenderMethod::Ipbr);
  client.send(R"({"type":"stats_request","id":"s"})");
  const auto stats = client.readText("stats");
  ASSERT_TRUE(stats);
  ASSERT_TRUE(stats->contains("lod")) << stats->dump();
  EXPECT_GT(stats->at("lod").at("level").get<int>(), 0) << stats->dump();
  EXPECT_EQ(stats->at("lod").at("level"), stats->at("lod").at("ipbr_level"));
  EXPECT_GT(stats->at("lod").at("levels").get<int>(), 2);
  EXPECT_LE(stats->at("s_d_bytes").get<std::int64_t>(), stats->at("budget_bytes").get<std::int64_t>());
  EXPECT_LE(stats->at("used_bytes").get<std::int64_t>(), stats->at("budget_bytes").get<std::int64_t>());
}

TEST(ServerLod, AColdViewIsSentCoarseFirstAndSharpensToItsLevelInTheFinalFrame) {
  // One unacknowledged frame at a time: while a frame is not acked nothing else renders, so
  // the stats after each frame are that frame's.
  BigDatasetServer big(kCpuBackend, true, 1);
  WsClient client(big.server->port());
  // I-PBR forced before the open, so that the open's first frame is already I-PBR from a cold
  // cache (an O-PBR frame before it would bring its own level into the cache).
  client.send(R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":32,"height":24}})");
  ASSERT_TRUE(client.readText("welcome"));
  client.send(R"({"type":"render","id":"force","mode":"ipbr","target_quality":{"ensembles":2}})");
  client.send(R"({"type":"open","id":2,"dataset":"big"})");
  ASSERT_TRUE(client.readText("opened"));
  std::vector<nlohmann::json> levels; // each I-PBR frame's lod stats
  bool final = false;
  for (int i = 0; i < 64 && !final; ++i) {
    const auto message = client.read();
    ASSERT_TRUE(message);
    if (!message->binary) {
      const auto j = nlohmann::json::parse(message->data);
      ASSERT_NE(j.at("type"), "error") << j.dump();
      continue;
    }
    const DecodedImage frame = decode(message->data);
    if (frame.header.renderer == apbr::protocol::RenderMethod::Ipbr) {
      client.send(R"({"type":"stats_request","id":"s"})");
      const auto stats = client.readText("stats");
      ASSERT_TRUE(stats);
      levels.push_back(stats->at("lod"));
      final = frame.header.still;
      // A frame of a coarser level than the view's is never its final one.
      EXPECT_EQ(final, stats->at("lod").at("level") == stats->at("lod").at("ipbr_level")) << stats->dump();
    }
    client.send(R"({"type":"ack","frame":)" + std::to_string(frame.header.frame) + "}");
  }
  ASSERT_TRUE(final);
  std::string sequence;
  for (const auto& l : levels) sequence += l.dump() + " ";
  SCOPED_TRACE("the I-PBR frames' lod stats: " + sequence);
  // A cold view shows a coarser level first. Which one the first frame sent draws depends on
  // how far the read-ahead got before it (a first render the session dropped or cut short is
  // rendered again): the coarsest when it is the first render, else a finer coarse one.
  ASSERT_GE(levels.size(), 2u) << "a cold view shows a coarser level first";
  EXPECT_GT(levels.front().at("level").get<int>(), levels.front().at("ipbr_level").get<int>());
  for (std::size_t i = 1; i < levels.size(); ++i)
    EXPECT_LE(levels[i].at("level").get<int>(), levels[i - 1].at("level").get<int>()) << "it only sharpens";
}

TEST(ServerBudget, IpbrBeyondTheSessionBudgetIsAnsweredOnceAndFallsBackToOpbrOnCpu) {
  ipbrBeyondTheBudgetFallsBackToOpbr(kCpuBackend);
}

TEST(ServerBudget, IpbrBeyondTheSessionBudgetIsAnsweredOnceAndFallsBackToOpbrOnGlSoftware) {
  REQUIRE_GPU();
  ipbrBeyondTheBudgetFallsBackToOpbr(kGlSoftwareBackend);
}

TEST_P(ServerFixture, DisconnectMidFrameLeavesNoGpuMemoryCharged) {
  {
    WsClient client(port());
    startSession(client);
    client.send(kCamera);
    client.drop(); // a render is in flight or queued
  }
  // The server notices the closed socket and frees the session's memory on the render thread.
  const auto deadline = std::chrono::steady_clock::now() + kReplyTimeout;
  while ((server()->sessionCount() != 0 || server()->gpuBytesUsed() != 0) && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(20ms);
  EXPECT_EQ(server()->sessionCount(), 0);
  EXPECT_EQ(server()->gpuBytesUsed(), 0);
}


TEST_P(ServerFixture, ClosedSessionReleasesTheGpuMemoryItHeld) {
  {
    WsClient client(port());
    startSession(client);
    ASSERT_TRUE(client.readFrame());
    // The session's renderer keeps its buffers between frames, charged to its account.
    EXPECT_GT(server()->gpuBytesUsed(), 0);
  }
  const auto deadline = std::chrono::steady_clock::now() + kReplyTimeout;
  while ((server()->sessionCount() != 0 || server()->gpuBytesUsed() != 0) && std::chrono::steady_clock::now() < deadline)
    std::this_thread::sleep_for(20ms);
  EXPECT_EQ(server()->gpuBytesUsed(), 0);
}


} // namespace
