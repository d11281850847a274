// Faults (issue 9): a brick file truncated or corrupted under open sessions, a render that fails,
// clients that vanish mid-frame or stop reading, a data root that goes away or was never there,
// budgets too small for what a session asks. Each test runs apbr-server as a child process (a
// fault must not take the test down with it) with several sessions, hits one of them, and checks
// that it gets a clear error or recovers, that the others keep receiving frames during and after
// the fault, and that nothing leaks: once every session has closed, /metrics shows no session and
// no GPU memory charged, the server still answers /healthz and exits cleanly, and the data on disk
// is as the test left it.
#include "server_harness.hpp"
#include "server_process.hpp"

#include "apbr/protocol/frame.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <array>
#include <chrono>
#include <cmath>
#include <csignal>
#include <fcntl.h>
#include <fstream>
#include <map>
#include <memory>
#include <optional>
#include <poll.h>
#include <sstream>
#include <sys/wait.h>
#include <thread>
#include <unistd.h>

namespace {

using json = nlohmann::json;
using namespace std::chrono_literals;

// Frames here are 64x64 on llvmpipe: well under a second each. The bounds are for a loaded CI
// machine; a test that reaches one fails instead of hanging.
constexpr auto kReplyTimeout = 60s;
constexpr auto kSettleTimeout = 60s; // for the server to notice a closed socket and free a session
constexpr int kMovesPerCheck = 3;    // frames a healthy session must get in each phase of a fault

std::string testName() { return ::testing::UnitTest::GetInstance()->current_test_info()->name(); }

/// apbr-server as a child process (tests/support/server_process.hpp), its log under the test
/// output folder named after the test.
class ServerProcess : public apbr::test::ServerProcess {
public:
  explicit ServerProcess(const std::vector<std::string>& args)
      : apbr::test::ServerProcess(APBR_TOOL_SERVER, args,
                                  apbr::test::testOutputDir() / ("faults_test." + testName() + ".server.log")) {}
};

/// Stops the server and expects a clean exit: no crash, no hang (and under the sanitizers no
/// leak report, which turns the exit status non-zero).
void expectCleanExit(ServerProcess& server) {
  ASSERT_TRUE(server.running()) << "the server died; its log: " << server.logPath();
  const int status = server.stop();
  EXPECT_TRUE(WIFEXITED(status) && WEXITSTATUS(status) == 0)
      << "exit status " << status << "; the server's log: " << server.logPath();
}

using apbr::test::httpGet;
using apbr::test::metric;

struct Metrics {
  double sessions = -1;
  double usedBytes = -1;
  double budgetBytes = -1;
};

Metrics sampleMetrics(unsigned short port) {
  const auto body = httpGet(port, "/metrics").body;
  return {metric(body, "apbr_sessions"), metric(body, "apbr_gpu_budget_used_bytes"), metric(body, "apbr_gpu_budget_bytes")};
}

/// Waits (bounded) until /metrics shows `sessions` sessions and, with `sessions` 0, no GPU
/// memory charged; returns the last sample.
Metrics settle(unsigned short port, int sessions) {
  const auto deadline = std::chrono::steady_clock::now() + kSettleTimeout;
  Metrics m = sampleMetrics(port);
  while ((m.sessions != sessions || (sessions == 0 && m.usedBytes != 0)) && std::chrono::steady_clock::now() < deadline) {
    std::this_thread::sleep_for(20ms);
    m = sampleMetrics(port);
  }
  return m;
}

/// Nothing leaks: with every session closed, no session is counted and no GPU memory charged,
/// and the server still answers.
void expectNothingLeaked(unsigned short port) {
  const Metrics m = settle(port, 0);
  EXPECT_EQ(m.sessions, 0);
  EXPECT_EQ(m.usedBytes, 0);
  const auto health = httpGet(port, "/healthz");
  EXPECT_EQ(health.status, 200);
  EXPECT_EQ(health.body, "ok\n");
}

/// Every regular file under `root` with its bytes, and every folder: what the server must
/// never change.
std::map<std::string, std::string> snapshot(const std::filesystem::path& root) {
  std::map<std::string, std::string> files;
  for (const auto& entry : std::filesystem::recursive_directory_iterator(root)) {
    const auto relative = std::filesystem::relative(entry.path(), root).string();
    if (entry.is_directory()) {
      files[relative + "/"] = "";
    } else {
      std::ifstream in(entry.path(), std::ios::binary);
      files[relative] = std::string(std::istreambuf_iterator<char>(in), {});
    }
  }
  return files;
}

std::string readBytes(const std::filesystem::path& file) {
  std::ifstream in(file, std::ios::binary);
  return std::string(std::istreambuf_iterator<char>(in), {});
}

void writeBytes(const std::filesystem::path& file, const std::string& bytes) {
  std::ofstream(file, std::ios::binary | std::ios::trunc).write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

bool isRequest(const apbr::protocol::RequestId& id, const std::string& expected) {
  return id && std::holds_alternative<std::string>(*id) && std::get<std::string>(*id) == expected;
}

using apbr::test::WsClient;

/// What answered a request: the first frame showing it, or the error about it.
struct Outcome {
  std::optional<apbr::protocol::FrameHeader> frame;
  std::optional<json> error;
  std::optional<json> reply; // another message answering the request (a histogram)
};

/// One client session: hello, open, then requests each waited for until its frame or its error.
/// Every frame is acknowledged at once, so flow control never stalls it; frames and errors are
/// counted.
class Session {
public:
  Session(unsigned short port, std::string name) : client(port), name_(std::move(name)) {}

  /// hello (64x64 pixels), then a small refinement target (few frames per view). Returns the
  /// hello reply: `welcome`, or the error that refused the session.
  json hello() {
    client.send(R"({"type":"hello","id":"hello","protocol":1,"viewport":{"width":64,"height":64}})");
    auto reply = nextText([](const json& j) { return j.at("type") == "welcome" || j.at("type") == "error"; });
    if (!reply) return json{{"type", "timeout"}};
    if (reply->at("type") == "welcome") {
      budgetBytes = reply->at("budget_bytes").get<std::int64_t>();
      client.send(R"({"type":"render","id":"settings","target_quality":{"ensembles":4}})");
    }
    return *reply;
  }

  /// The `opened` reply, or the error that refused the open.
  json open(const std::string& dataset) {
    const std::string id = "open-" + std::to_string(++serial_);
    client.send(json{{"type", "open"}, {"id", id}, {"dataset", dataset}}.dump());
    auto reply = nextText([&](const json& j) {
      return (j.at("type") == "opened" || j.at("type") == "error") && j.value("request_id", json()) == id;
    });
    if (!reply) return json{{"type", "timeout"}};
    if (reply->at("type") == "opened") {
      const auto& camera = reply->at("camera");
      eye_ = camera.at("eye").get<std::array<double, 3>>();
      target_ = camera.at("target").get<std::array<double, 3>>();
      up_ = camera.at("up").get<std::array<double, 3>>();
      // Then one histogram per field, read from the disk on the server's histogram thread: a
      // fault made after open() returns does not race with them.
      const std::size_t fields = reply->at("transfer_functions").size();
      for (std::size_t f = 0; f < fields; ++f)
        if (!nextText([&](const json& j) { return j.at("type") == "histogram" && j.value("request_id", json()) == id; }))
          ADD_FAILURE() << name_ << ": no histogram " << f << " after open";
    }
    return *reply;
  }

  /// Starts the session on `dataset`; false (with the reason in the test log) when refused.
  bool start(const std::string& dataset) {
    const auto welcome = hello();
    if (welcome.at("type") != "welcome") {
      ADD_FAILURE() << name_ << ": hello refused: " << welcome.dump();
      return false;
    }
    const auto opened = open(dataset);
    if (opened.at("type") != "opened") {
      ADD_FAILURE() << name_ << ": open refused: " << opened.dump();
      return false;
    }
    return true;
  }

  /// Sends one request and waits for the frame answering it or the error about it.
  Outcome request(json message) { return waitFor(send(std::move(message))); }

  /// Sends one request and waits for its view's final frame (`still`) or the error about it:
  /// a cold view may first be sent at a coarser level of detail, whose bricks are others than
  /// the final level's (renderer/README.md, coarse first).
  Outcome requestFinal(json message) {
    const std::string id = send(std::move(message));
    for (int i = 0; i < kMessageBound; ++i) {
      Outcome outcome = waitFor(id);
      if (!outcome.frame || outcome.frame->still) return outcome;
    }
    ADD_FAILURE() << name_ << ": no final frame and no error for request " << id;
    return {};
  }

  /// The camera orbited about the opened camera's up axis by `degrees`, as a camera message.
  json orbit(double degrees) const {
    const double a = degrees * M_PI / 180.0;
    std::array<double, 3> k = up_, v{eye_[0] - target_[0], eye_[1] - target_[1], eye_[2] - target_[2]};
    const double n = std::sqrt(k[0] * k[0] + k[1] * k[1] + k[2] * k[2]);
    for (auto& c : k) c /= n;
    // Rodrigues: v cos a + (k x v) sin a + k (k . v)(1 - cos a).
    const std::array<double, 3> cross{k[1] * v[2] - k[2] * v[1], k[2] * v[0] - k[0] * v[2], k[0] * v[1] - k[1] * v[0]};
    const double dot = k[0] * v[0] + k[1] * v[1] + k[2] * v[2];
    std::array<double, 3> eye{};
    for (int i = 0; i < 3; ++i)
      eye[i] = target_[i] + v[i] * std::cos(a) + cross[i] * std::sin(a) + k[i] * dot * (1.0 - std::cos(a));
    return json{{"type", "camera"}, {"eye", eye}, {"target", target_}, {"up", up_}};
  }

  /// A new view (the next orbit position) and its first frame; nothing on an error or timeout.
  std::optional<apbr::protocol::FrameHeader> move() {
    auto outcome = request(orbit(17.0 * double(++moves_)));
    if (outcome.error) ADD_FAILURE() << name_ << ": a camera move got an error: " << outcome.error->dump();
    return outcome.frame;
  }

  /// `n` moves, each with its frame; the frames received.
  int moves(int n) {
    int answered = 0;
    for (int i = 0; i < n; ++i) answered += move() ? 1 : 0;
    return answered;
  }

  /// Sends `message` with a new id, which it returns.
  std::string send(json message) {
    const std::string id = name_ + "-" + std::to_string(++serial_);
    message["id"] = id;
    client.send(message.dump());
    return id;
  }

  /// Reads until a frame answering `id` or an error carrying it; other frames are counted and
  /// acknowledged, other messages skipped.
  Outcome waitFor(const std::string& id) {
    for (int i = 0; i < kMessageBound; ++i) {
      auto message = client.read();
      if (!message) break;
      if (message->binary) {
        const auto header = frame(*message);
        if (isRequest(header.requestId, id)) return {header, std::nullopt};
        continue;
      }
      auto j = json::parse(message->data);
      if (j.at("type") == "error") {
        ++errors;
        if (j.value("request_id", json()) == id) return {std::nullopt, j};
      } else if (j.value("request_id", json()) == id && j.at("type") != "stats") {
        return {std::nullopt, std::nullopt, j};
      }
    }
    ADD_FAILURE() << name_ << ": no frame, reply or error for request " << id;
    return {};
  }

  WsClient client;
  std::int64_t frames = 0; // received over the session's life
  std::int64_t errors = 0;
  std::int64_t budgetBytes = 0;

private:
  // Messages read while waiting for one reply: far more than any exchange here sends in
  // between (a view's refinement frames, stats, histograms).
  static constexpr int kMessageBound = 256;

  apbr::protocol::FrameHeader frame(const apbr::test::Message& message) {
    const auto decoded = apbr::protocol::decodeFrame(
        std::span(reinterpret_cast<const std::byte*>(message.data.data()), message.data.size()));
    ++frames;
    client.send(R"({"type":"ack","frame":)" + std::to_string(decoded.header.frame) + "}");
    return decoded.header;
  }

  std::optional<json> nextText(const std::function<bool(const json&)>& wanted) {
    for (int i = 0; i < kMessageBound; ++i) {
      auto message = client.read();
      if (!message) return std::nullopt;
      if (message->binary) {
        frame(*message);
        continue;
      }
      auto j = json::parse(message->data);
      if (wanted(j)) return j;
      if (j.at("type") == "error") ++errors;
    }
    return std::nullopt;
  }

  std::string name_;
  int serial_ = 0;
  int moves_ = 0;
  std::array<double, 3> eye_{}, target_{}, up_{0, 0, 1};
};

json timeStep(std::int64_t step) { return json{{"type", "time"}, {"step", step}}; }

/// The synthetic scene as a store under `root`/NAME.zarr: small bricks, so that a view reads
/// several and one of them can be broken alone.
std::filesystem::path writeStore(const std::filesystem::path& root, const std::string& name, apbr::renderer::Index3 dims,
                                 std::int64_t steps, std::int64_t brickSize) {
  apbr::renderer::SynthOptions options;
  options.dims = dims;
  options.steps = steps;
  options.brickSize = brickSize;
  options.threads = 2;
  apbr::renderer::StoreWriteOptions storeOptions;
  storeOptions.threads = 2;
  std::filesystem::create_directories(root);
  const auto path = root / (name + ".zarr");
  apbr::renderer::writeSyntheticScene(path, options, storeOptions);
  return path;
}

/// The chunk file of the red-cell brick with the largest value at `step`: occupied under any
/// TF that shows the cells, so every view of the whole volume reads it (the I-PBR upload and the
/// O-PBR particle generation alike).
std::filesystem::path fullestBrick(const std::filesystem::path& store, std::int64_t step) {
  const apbr::renderer::ZarrStore zarr(store);
  const auto grid = zarr.info().brickGrid();
  const auto field = zarr.info().fields.at(0).name;
  apbr::renderer::Index3 best{0, 0, 0};
  double bestMax = -1.0;
  for (std::int64_t b = 0; b < grid.count(); ++b) {
    const auto brick = grid.fromLinear(b);
    const double max = zarr.brickRange(0, step, brick).max;
    if (max > bestMax) {
      bestMax = max;
      best = brick;
    }
  }
  // Level 0 (full resolution) of the field's multiscale image: the level these views read.
  return store / field / "0" /
         (std::to_string(step) + "." + std::to_string(best[2]) + "." + std::to_string(best[1]) + "." + std::to_string(best[0]));
}

std::vector<std::string> serverArgs(const std::filesystem::path& root, std::vector<std::string> extra) {
  // Every session of these tests comes from 127.0.0.1: the per-address limit is not what they test.
  std::vector<std::string> args{"--port", "0", "--data-root", root.string(), "--log-level", "warn", "--threads", "2",
                                "--max-sessions-per-address", "64"};
  args.insert(args.end(), extra.begin(), extra.end());
  return args;
}

/// The message names the broken file (its path relative to the data root, which holds the
/// store's folder, the field and the chunk's step and brick index).
void expectNames(const json& error, const std::filesystem::path& file, const std::filesystem::path& root) {
  const auto relative = std::filesystem::relative(file, root).string();
  EXPECT_NE(error.at("message").get<std::string>().find(relative), std::string::npos)
      << "the message should name " << relative << ": " << error.dump();
}

// ---------------------------------------------------------------------------------------------
// 1. Broken brick files.

TEST(Faults, TruncatedOrCorruptBrickIsADataErrorForItsSessionAndTheOthersGoOn) {
  REQUIRE_GPU();
  apbr::test::TempDir dir;
  const auto root = dir / "data";
  const auto store = writeStore(root, "flow", {48, 32, 32}, 6, 16);
  const auto before = snapshot(root);
  ServerProcess server(serverArgs(root, {"--gpu-budget-mb", "256", "--session-budget-mb", "64"}));

  // The three sessions share one open dataset and its host brick cache. `cached` views step 1,
  // `other` stays on step 0. Nobody has read steps 2..5: each step `hit` asks for after its brick
  // broke must be read from the disk.
  Session cached(server.port(), "cached"), other(server.port(), "other"), hit(server.port(), "hit");
  ASSERT_TRUE(cached.start("flow") && other.start("flow") && hit.start("flow"));
  ASSERT_TRUE(cached.request(timeStep(1)).frame);

  struct Fault {
    std::int64_t step;
    const char* what;
    std::function<std::string(const std::string&)> damage; // the broken file's bytes from the good ones
  };
  const std::vector<Fault> faults{
      {2, "truncated to half its length", [](const std::string& good) { return good.substr(0, good.size() / 2); }},
      // Blosc's 16-byte header kept, the block offsets and compressed blocks garbage.
      {3, "garbage after an intact header",
       [](const std::string& good) { return good.substr(0, 16) + std::string(good.size() - 16, '\xff'); }},
      {4, "longer than its header says", [](const std::string& good) { return good + std::string(100, '\0'); }},
      // LZ4 ends in literals: the file still decompresses, to other voxels. The brick's CRC-32
      // is what finds it.
      {5, "its last byte flipped", [](std::string bytes) {
         bytes.back() = static_cast<char>(bytes.back() ^ 0x01);
         return bytes;
       }},
  };
  for (const auto& fault : faults) {
    SCOPED_TRACE(fault.what);
    const auto file = fullestBrick(store, fault.step);
    const std::string good = readBytes(file);
    writeBytes(file, fault.damage(good));

    const auto failed = hit.requestFinal(timeStep(fault.step));
    ASSERT_TRUE(failed.error) << "a frame of a step whose brick is " << fault.what;
    EXPECT_EQ(failed.error->at("code"), "data_error");
    EXPECT_EQ(failed.error->at("fatal"), false);
    expectNames(*failed.error, file, root);
    // The histogram of the step comes from the store's value counts, not from the broken brick:
    // it is answered whole.
    const auto histogram =
        hit.request(json{{"type", "histogram_request"}, {"field", "rbc"}, {"step", fault.step}, {"bins", 16}});
    ASSERT_TRUE(histogram.reply) << (histogram.error ? histogram.error->dump() : "no reply");
    EXPECT_EQ(histogram.reply->at("type"), "histogram");

    // The others render on while the file is broken ...
    EXPECT_EQ(cached.moves(kMovesPerCheck), kMovesPerCheck);
    EXPECT_EQ(other.moves(kMovesPerCheck), kMovesPerCheck);
    writeBytes(file, good);
    // ... and after; the session that hit it recovers once the file is whole again.
    const auto recovered = hit.move();
    ASSERT_TRUE(recovered) << "no frame after the brick was restored";
    EXPECT_EQ(recovered->step, fault.step);
    EXPECT_EQ(cached.moves(kMovesPerCheck), kMovesPerCheck);
    EXPECT_EQ(other.moves(kMovesPerCheck), kMovesPerCheck);
  }
  EXPECT_EQ(cached.errors, 0);
  EXPECT_EQ(other.errors, 0);

  cached.client.close();
  other.client.close();
  hit.client.close();
  expectNothingLeaked(server.port());
  expectCleanExit(server);
  EXPECT_EQ(snapshot(root), before) << "the server changed the data on disk";
}

// ---------------------------------------------------------------------------------------------
// 2. A render that fails.

TEST(Faults, CameraTheRendererCannotProjectIsABadValueAndTheSessionRecovers) {
  REQUIRE_GPU();
  apbr::test::TempDir dir;
  const auto root = dir / "data";
  writeStore(root, "flow", {48, 32, 32}, 1, 16);
  ServerProcess server(serverArgs(root, {"--gpu-budget-mb", "256", "--session-budget-mb", "64"}));
  Session a(server.port(), "a"), b(server.port(), "b"), hit(server.port(), "hit");
  ASSERT_TRUE(a.start("flow") && b.start("flow") && hit.start("flow"));

  // Every number is one the protocol accepts (finite, positive): the camera passes the parser
  // and the camera checks, but its view volume is too thin for the renderer's double-precision
  // projection of the grid. Each render mode meets it on its own path.
  for (const char* mode : {"auto", "opbr", "ipbr"}) {
    SCOPED_TRACE(mode);
    // Not waited for: a mode already in force changes nothing and gets no reply.
    hit.client.send(json{{"type", "render"}, {"mode", mode}}.dump());
    auto camera = hit.orbit(40.0);
    camera["projection"] = "orthographic";
    camera["ortho_height"] = 1e-300;
    const auto failed = hit.request(camera);
    ASSERT_TRUE(failed.error) << "a frame of a camera the renderer cannot project";
    EXPECT_EQ(failed.error->at("code"), "bad_value") << "a request the renderer cannot honour, not a server defect";
    EXPECT_EQ(failed.error->at("fatal"), false);
    EXPECT_NE(failed.error->at("message").get<std::string>().find("camera"), std::string::npos) << failed.error->dump();

    EXPECT_EQ(a.moves(kMovesPerCheck), kMovesPerCheck);
    EXPECT_EQ(b.moves(kMovesPerCheck), kMovesPerCheck);
    ASSERT_TRUE(hit.move()) << "no frame after the failed one";
  }
  EXPECT_EQ(a.errors, 0);
  EXPECT_EQ(b.errors, 0);

  a.client.close();
  b.client.close();
  hit.client.close();
  expectNothingLeaked(server.port());
  expectCleanExit(server);
}

// ---------------------------------------------------------------------------------------------
// 3. Clients that vanish or stop reading.

TEST(Faults, ClientsVanishingMidFrameGiveBackTheirSlotAndBudget) {
  REQUIRE_GPU();
  apbr::test::TempDir dir;
  const auto root = dir / "data";
  writeStore(root, "flow", {48, 32, 32}, 1, 16);
  // Three sessions fill both the slots and the total budget: a vanished session that kept
  // either would make the next one server_full.
  ServerProcess server(serverArgs(root, {"--gpu-budget-mb", "96", "--session-budget-mb", "32", "--max-sessions", "3"}));
  Session a(server.port(), "a"), b(server.port(), "b");
  ASSERT_TRUE(a.start("flow") && b.start("flow"));

  constexpr int kVanishings = 4;
  for (int i = 0; i < kVanishings; ++i) {
    SCOPED_TRACE("vanishing client " + std::to_string(i));
    {
      Session gone(server.port(), "gone");
      ASSERT_TRUE(gone.start("flow")) << "the vanished sessions before this one still hold a slot or budget";
      ASSERT_TRUE(gone.move());
      // A new view and its refinement are being rendered or sent when the connection drops.
      for (int k = 0; k < 4; ++k) gone.client.send(gone.orbit(90.0 + 7.0 * k).dump());
      gone.client.vanish();
    }
    EXPECT_EQ(a.moves(kMovesPerCheck), kMovesPerCheck);
    EXPECT_EQ(b.moves(kMovesPerCheck), kMovesPerCheck);
    const Metrics m = settle(server.port(), 2);
    EXPECT_EQ(m.sessions, 2) << "the vanished session is still counted";
    EXPECT_LE(m.usedBytes, 2.0 * 32 * 1024 * 1024) << "more charged than the two live sessions may hold";
  }
  EXPECT_EQ(a.errors, 0);
  EXPECT_EQ(b.errors, 0);

  a.client.close();
  b.client.close();
  expectNothingLeaked(server.port());
  expectCleanExit(server);
}

TEST(Faults, ClientThatStopsReadingIsHeldByFlowControlAndBlocksNoOne) {
  REQUIRE_GPU();
  apbr::test::TempDir dir;
  const auto root = dir / "data";
  writeStore(root, "flow", {48, 32, 32}, 1, 16);
  ServerProcess server(serverArgs(root, {"--gpu-budget-mb", "256", "--session-budget-mb", "64", "--max-unacked-frames", "2"}));
  Session a(server.port(), "a"), b(server.port(), "b"), stalled(server.port(), "stalled");
  ASSERT_TRUE(a.start("flow") && b.start("flow") && stalled.start("flow"));
  // Everything `stalled` was sent so far has been read; from here it only sends: new views,
  // never an ack, never a read.
  for (int k = 0; k < 24; ++k) stalled.client.send(stalled.orbit(5.0 * k).dump());

  EXPECT_EQ(a.moves(2 * kMovesPerCheck), 2 * kMovesPerCheck);
  EXPECT_EQ(b.moves(2 * kMovesPerCheck), 2 * kMovesPerCheck);
  // What the server sent meanwhile: the frames flow control allows, then nothing. Each stats
  // reply comes after everything queued before it, so polling stats and counting the frames read
  // on the way says what was sent. The stalled session's own renders may still be running when
  // the others are done (they share the cores), so poll until its first frame arrived, then go on
  // for a settling time in which a third frame would arrive if flow control let it.
  const std::int64_t framesBefore = stalled.frames;
  std::int64_t framesQueued = 0, lastFrame = 0, sentByStats = 0;
  constexpr int kMaxPolls = 240;                // 240 x 250 ms: a minute at most for the first frame
  constexpr auto kPollPause = 250ms;
  constexpr auto kSettle = 2s;                  // kept polling after the first frame
  std::optional<std::chrono::steady_clock::time_point> firstSeen;
  for (int poll = 0; poll < kMaxPolls; ++poll) {
    const std::string id = "count" + std::to_string(poll);
    stalled.client.send(R"({"type":"stats_request","id":")" + id + R"("})");
    std::optional<json> stats;
    for (int i = 0; i < 256 && !stats; ++i) {
      auto message = stalled.client.read();
      ASSERT_TRUE(message);
      if (message->binary) {
        // Not acknowledged yet: the server must send no more than flow control allows.
        ++framesQueued;
        lastFrame = apbr::protocol::decodeFrame(
                        std::span(reinterpret_cast<const std::byte*>(message->data.data()), message->data.size()))
                        .header.frame;
        continue;
      }
      auto j = json::parse(message->data);
      if (j.at("type") == "stats" && j.value("request_id", json()) == id) stats = j;
    }
    ASSERT_TRUE(stats);
    sentByStats = stats->at("frames_sent").get<std::int64_t>() - framesBefore;
    ASSERT_LE(framesQueued, 2) << "more unacknowledged frames than max_unacked_frames";
    if (framesQueued >= 1 && !firstSeen) firstSeen = std::chrono::steady_clock::now();
    if (firstSeen && std::chrono::steady_clock::now() - *firstSeen >= kSettle) break;
    std::this_thread::sleep_for(kPollPause);
  }
  // The newest view's frame at least was sent, and no more than flow control allows.
  EXPECT_GE(framesQueued, 1);
  EXPECT_LE(framesQueued, 2) << "more unacknowledged frames than max_unacked_frames";
  EXPECT_EQ(sentByStats, framesQueued);
  EXPECT_TRUE(server.running());
  // Acknowledged, it renders again.
  stalled.client.send(R"({"type":"ack","frame":)" + std::to_string(lastFrame) + "}");
  ASSERT_TRUE(stalled.move());

  a.client.close();
  b.client.close();
  stalled.client.close();
  expectNothingLeaked(server.port());
  expectCleanExit(server);
}

// ---------------------------------------------------------------------------------------------
// 4. The data directory changes under the server, or is not there.

TEST(Faults, StoreMovedAwayOrBrickReplacedByAFolderIsADataErrorUntilRestored) {
  REQUIRE_GPU();
  apbr::test::TempDir dir;
  const auto root = dir / "data";
  const auto store = writeStore(root, "flow", {48, 32, 32}, 3, 16);
  const auto before = snapshot(root);
  // No rescans: a rescan while the store is away would drop it from the list, and a late open
  // would get unknown_dataset instead of reaching the missing files (datasets_test.cpp tests
  // rescans).
  ServerProcess server(serverArgs(root, {"--gpu-budget-mb", "256", "--session-budget-mb", "64", "--dataset-rescan-s", "0"}));
  Session a(server.port(), "a"), hit(server.port(), "hit");
  ASSERT_TRUE(a.start("flow") && hit.start("flow"));
  // `a` has rendered step 0 before the store goes: its bricks are in memory (host cache, GPU).
  ASSERT_TRUE(a.move());

  {
    // The whole store goes away (renamed out of the data root) while both sessions have it open.
    const auto away = dir / "elsewhere.zarr";
    std::filesystem::rename(store, away);
    const auto failed = hit.requestFinal(timeStep(1));
    ASSERT_TRUE(failed.error);
    EXPECT_EQ(failed.error->at("code"), "data_error");
    // Whichever brick of step 1 is read first: its chunk file is missing.
    const auto message = failed.error->at("message").get<std::string>();
    EXPECT_NE(message.find("flow.zarr/"), std::string::npos) << message;
    EXPECT_NE(message.find("/1."), std::string::npos) << message;
    EXPECT_NE(message.find("missing"), std::string::npos) << message;
    // A new session cannot open it: the name is listed, the folder is gone.
    Session late(server.port(), "late");
    ASSERT_EQ(late.hello().at("type"), "welcome");
    const auto refused = late.open("flow");
    ASSERT_EQ(refused.at("type"), "error") << refused.dump();
    EXPECT_EQ(refused.at("code"), "data_error");
    EXPECT_NE(refused.at("message").get<std::string>().find("flow.zarr"), std::string::npos) << refused.dump();
    // The session viewing step 0 renders on from its bricks in memory.
    EXPECT_EQ(a.moves(kMovesPerCheck), kMovesPerCheck);

    std::filesystem::rename(away, store);
    const auto recovered = hit.move();
    ASSERT_TRUE(recovered);
    EXPECT_EQ(recovered->step, 1);
    EXPECT_EQ(late.open("flow").at("type"), "opened");
    ASSERT_TRUE(late.move());
    EXPECT_EQ(a.moves(kMovesPerCheck), kMovesPerCheck);
  }
  {
    // One brick file replaced by a folder of the same name.
    const auto file = fullestBrick(store, 2);
    const std::string good = readBytes(file);
    std::filesystem::remove(file);
    std::filesystem::create_directory(file);
    const auto failed = hit.requestFinal(timeStep(2));
    ASSERT_TRUE(failed.error);
    EXPECT_EQ(failed.error->at("code"), "data_error");
    expectNames(*failed.error, file, root);
    EXPECT_EQ(a.moves(kMovesPerCheck), kMovesPerCheck);

    std::filesystem::remove(file);
    writeBytes(file, good);
    const auto recovered = hit.move();
    ASSERT_TRUE(recovered);
    EXPECT_EQ(recovered->step, 2);
    EXPECT_EQ(a.moves(kMovesPerCheck), kMovesPerCheck);
  }
  EXPECT_EQ(a.errors, 0);

  a.client.close();
  hit.client.close();
  expectNothingLeaked(server.port());
  expectCleanExit(server);
  EXPECT_EQ(snapshot(root), before) << "the server changed the data on disk";
}

TEST(Faults, DataRootsThatAreMissingOrAFileAreLoggedAndTheServerRuns) {
  REQUIRE_GPU();
  apbr::test::TempDir dir;
  const auto missing = dir / "no-such-folder";
  const auto file = dir / "a-file";
  writeBytes(file, "not a folder\n");
  const auto root = dir / "data";
  writeStore(root, "flow", {48, 32, 32}, 1, 16);
  ServerProcess server({"--port", "0", "--data-root", missing.string(), "--data-root", file.string(), "--data-root",
                        root.string(), "--log-level", "warn"});
  // One line for each root it cannot list, naming it and why.
  const auto log = server.log();
  EXPECT_NE(log.find("data root '" + missing.string() + "': No such file or directory"), std::string::npos) << log;
  EXPECT_NE(log.find("data root '" + file.string() + "': Not a directory"), std::string::npos) << log;

  EXPECT_EQ(httpGet(server.port(), "/healthz").status, 200);
  const auto list = json::parse(httpGet(server.port(), "/api/datasets").body).at("list");
  ASSERT_EQ(list.size(), 1u) << list.dump();
  EXPECT_EQ(list[0].at("name"), "flow");
  Session s(server.port(), "s");
  ASSERT_EQ(s.hello().at("type"), "welcome");
  const auto refused = s.open("no-such-folder");
  ASSERT_EQ(refused.at("type"), "error");
  EXPECT_EQ(refused.at("code"), "unknown_dataset");
  EXPECT_NE(refused.at("message").get<std::string>().find("'no-such-folder'"), std::string::npos) << refused.dump();
  ASSERT_EQ(s.open("flow").at("type"), "opened");
  ASSERT_TRUE(s.move());

  s.client.close();
  expectNothingLeaked(server.port());
  expectCleanExit(server);
}

// ---------------------------------------------------------------------------------------------
// 5. Budgets too small for what a session asks.

TEST(Faults, BudgetsTooSmallAreRefusedOrFallBackAndTheTotalHolds) {
  REQUIRE_GPU();
  apbr::test::TempDir dir;
  const auto root = dir / "data";
  writeStore(root, "flow", {48, 32, 32}, 1, 16);
  // Bricks of 8 voxels, about 4 MB of them for both fields: more than the last session's 1 MiB.
  writeStore(root, "big", {160, 64, 64}, 1, 8);
  // 2 + 2 + 1 MiB: the third session gets what is left of the total, the fourth nothing. The
  // sizes are the GL back end's (3-D textures with aprons); the CPU back end holds the same view
  // in less (tests/server/server_test.cpp's budget tests cover it), so GL is asked for. Level 0
  // always: a coarse level of "big" would fit the 1 MiB, and bricks over the budget are the point.
  ServerProcess server(serverArgs(root, {"--gpu-budget-mb", "5", "--session-budget-mb", "2", "--max-sessions", "8",
                                         "--backend", "gpu", "--gpu", "software", "--lod", "false"}));
  std::vector<Metrics> samples;
  auto sample = [&] { samples.push_back(sampleMetrics(server.port())); };

  Session a(server.port(), "a"), b(server.port(), "b"), small(server.port(), "small");
  ASSERT_TRUE(a.start("flow") && b.start("flow"));
  ASSERT_TRUE(small.start("big"));
  EXPECT_EQ(a.budgetBytes, 2 << 20);
  EXPECT_EQ(small.budgetBytes, 1 << 20) << "the rest of the total";
  {
    Session refused(server.port(), "refused");
    const auto reply = refused.hello();
    ASSERT_EQ(reply.at("type"), "error") << reply.dump();
    EXPECT_EQ(reply.at("code"), "server_full");
    EXPECT_EQ(reply.at("fatal"), true);
  }
  sample();

  // Forced I-PBR of bricks that cannot fit: answered once with budget_exceeded, O-PBR instead.
  const auto forced = small.request(json{{"type", "render"}, {"mode", "ipbr"}});
  std::optional<json> budgetError = forced.error;
  for (int i = 0; i < 8 && !budgetError; ++i) {
    auto outcome = small.request(small.orbit(11.0 * (i + 1)));
    budgetError = outcome.error;
  }
  ASSERT_TRUE(budgetError) << "no budget_exceeded for I-PBR bricks over the session's budget";
  EXPECT_EQ(budgetError->at("code"), "budget_exceeded");
  EXPECT_EQ(budgetError->at("fatal"), false);
  sample();
  for (int i = 0; i < kMovesPerCheck; ++i) {
    const auto frame = small.move();
    ASSERT_TRUE(frame) << "the session over its budget renders O-PBR meanwhile";
    EXPECT_EQ(frame->renderer, apbr::protocol::RenderMethod::Opbr);
    sample();
    EXPECT_EQ(a.moves(1), 1);
    EXPECT_EQ(b.moves(1), 1);
    sample();
  }
  // A frame too large for anything to fit (its render targets alone need the whole 1 MiB): an
  // error, not the previous image passed off as the answer; a size that fits renders again.
  const auto tooLarge = small.request(json{{"type", "resize"}, {"viewport", {{"width", 512}, {"height", 512}}}});
  ASSERT_TRUE(tooLarge.error) << "a frame that fits nothing was answered with an image of "
                              << (tooLarge.frame ? std::to_string(tooLarge.frame->width) : "no") << " pixels";
  EXPECT_EQ(tooLarge.error->at("code"), "budget_exceeded");
  EXPECT_EQ(tooLarge.error->at("fatal"), false);
  EXPECT_NE(tooLarge.error->at("message").get<std::string>().find("budget"), std::string::npos) << tooLarge.error->dump();
  sample();
  EXPECT_EQ(a.moves(1), 1);
  const auto fits = small.request(json{{"type", "resize"}, {"viewport", {{"width", 64}, {"height", 64}}}});
  ASSERT_TRUE(fits.frame) << (fits.error ? fits.error->dump() : "no reply");
  EXPECT_LE(fits.frame->width, 64);
  sample();
  for (const auto& m : samples) {
    EXPECT_EQ(m.budgetBytes, 5 << 20);
    EXPECT_LE(m.usedBytes, m.budgetBytes) << "the total budget was exceeded";
  }
  EXPECT_EQ(a.errors, 0);
  EXPECT_EQ(b.errors, 0);

  a.client.close();
  b.client.close();
  small.client.close();
  expectNothingLeaked(server.port());
  expectCleanExit(server);
}

} // namespace
