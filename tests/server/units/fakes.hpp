#pragma once
// What the server's socket-free unit tests share: a transport that records what a session
// controller sends and runs its strand's tasks when the test says, a render service whose jobs
// the test completes by hand, and a small synthetic store.
#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/json_codec.hpp"
#include "apbr/renderer/synthetic_scene.hpp"
#include "apbr/server/frame_encoding.hpp"
#include "render_service.hpp"
#include "session_controller.hpp"
#include "session_transport.hpp"
#include "shared_state.hpp"
#include "test_support.hpp"

#include <chrono>
#include <condition_variable>
#include <deque>
#include <filesystem>
#include <gtest/gtest.h>
#include <map>
#include <mutex>
#include <optional>
#include <span>
#include <string>
#include <vector>

namespace apbr::server::test {

class FakeTransport final : public SessionTransport {
public:
  struct Sent {
    bool binary = false;
    std::string bytes;
  };

  void send(bool binary, std::string bytes) override { sent.push_back({binary, std::move(bytes)}); }
  void closeAfterWrites(protocol::ErrorCode why) override {
    closedWith = why;
    closing_ = true;
    timers.clear();
  }
  bool closing() const override { return closing_; }
  Post post() override {
    return [this](Task task) {
      {
        std::lock_guard lock(mutex_);
        posted_.push_back(std::move(task));
      }
      wake_.notify_all();
    };
  }
  void startTimer(SessionTimer timer, double seconds, Task fire) override {
    timers[timer] = {seconds, std::move(fire)};
  }
  void cancelTimer(SessionTimer timer) override { timers.erase(timer); }

  std::optional<protocol::ErrorCode> closedWith; // the fatal error closeAfterWrites was given

  /// Runs the tasks posted so far (on the test's thread: the session's strand in these tests).
  int runPosted() {
    std::deque<Task> tasks;
    {
      std::lock_guard lock(mutex_);
      tasks.swap(posted_);
    }
    for (auto& task : tasks) task();
    return static_cast<int>(tasks.size());
  }
  /// Waits for `count` tasks from another thread (the histogram thread) and runs them; false
  /// when they do not come within a bound meant for a loaded machine, not a timing claim.
  bool runPostedFromOtherThreads(int count) {
    for (int run = 0; run < count;) {
      {
        std::unique_lock lock(mutex_);
        if (!wake_.wait_for(lock, std::chrono::seconds(60), [&] { return !posted_.empty(); })) return false;
      }
      run += runPosted();
    }
    return true;
  }
  /// Fires a pending timer as if its time had come.
  bool fire(SessionTimer timer) {
    const auto it = timers.find(timer);
    if (it == timers.end()) return false;
    auto task = std::move(it->second.fire);
    timers.erase(it);
    task();
    return true;
  }

  /// The text messages sent so far, parsed; binary frames decoded into `frames`.
  std::vector<protocol::ServerMessage> messages() const {
    std::vector<protocol::ServerMessage> out;
    for (const auto& s : sent)
      if (!s.binary) out.push_back(protocol::parseServerMessage(s.bytes));
    return out;
  }
  std::vector<protocol::FrameHeader> frames() const {
    std::vector<protocol::FrameHeader> out;
    for (const auto& s : sent)
      if (s.binary)
        out.push_back(
            protocol::decodeFrame(std::span(reinterpret_cast<const std::byte*>(s.bytes.data()), s.bytes.size()))
                .header);
    return out;
  }
  template <typename T> std::vector<T> payloads(std::vector<protocol::RequestId>* ids = nullptr) const {
    std::vector<T> out;
    for (const auto& m : messages())
      if (const auto* p = std::get_if<T>(&m.payload)) {
        out.push_back(*p);
        if (ids) ids->push_back(m.requestId);
      }
    return out;
  }

  struct Timer {
    double seconds = 0.0;
    Task fire;
  };
  std::vector<Sent> sent;
  std::map<SessionTimer, Timer> timers;

private:
  bool closing_ = false;
  std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<Task> posted_;
};

/// Jobs wait here until the test completes them; the callback posts to the session's strand.
class FakeRenderService final : public RenderService {
public:
  bool addSession(std::uint64_t session, std::int64_t budgetBytes, double share) override {
    budgets[session] = budgetBytes;
    shares[session] = share;
    return true;
  }
  void removeSession(std::uint64_t session) override {
    budgets.erase(session);
    shares.erase(session);
  }
  void submit(std::uint64_t, RenderJob job, RenderCallback done) override {
    jobs.push_back(std::move(job));
    done_ = std::move(done);
  }
  void cancel(std::uint64_t) override { ++cancels; }
  std::int64_t usedBytes() const override { return 5; }
  std::int64_t limitBytes() const override { return 1000; }
  std::optional<bridge::BackEnd> backEnd() const override { return backEndInUse; }

  bool pending() const { return static_cast<bool>(done_); }
  /// Completes the newest job with `result` (the callback posts its handling to the strand).
  void complete(RenderResult result) {
    auto done = std::move(done_);
    done_ = nullptr;
    done(std::move(result));
  }

  std::vector<RenderJob> jobs;
  std::map<std::uint64_t, std::int64_t> budgets;
  std::map<std::uint64_t, double> shares;
  int cancels = 0; // cancel() calls
  std::optional<bridge::BackEnd> backEndInUse; // none: not resolved yet

private:
  RenderCallback done_;
};

/// A rendered frame of `job`: a real JPEG (the frame codec checks its signature).
inline RenderResult frameResult(const RenderJob& job, bool refined) {
  RenderResult result;
  result.ok = true;
  Rgb8Image rgb;
  rgb.width = job.width;
  rgb.height = job.height;
  rgb.pixels.assign(std::size_t(job.width) * std::size_t(job.height) * 3, 128);
  result.image = encodeJpeg(rgb, 50);
  result.codec = protocol::Codec::Jpeg;
  result.width = job.width;
  result.height = job.height;
  result.method = protocol::RenderMethod::Opbr;
  result.stats.method = renderer::Method::Opbr;
  result.stats.ensembles = refined ? 256 : 2;
  result.stats.refined = refined;
  result.stats.step = job.step;
  result.renderMs = 3.0;
  result.encodeMs = 1.0;
  return result;
}

/// A small synthetic store (one brick of 16^3 per step): quick to write and to read.
inline void writeTinyStore(const std::filesystem::path& store, int steps = 2) {
  renderer::SynthOptions options;
  options.dims = {16, 16, 16};
  options.steps = steps;
  options.brickSize = 16;
  options.threads = 1;
  renderer::StoreWriteOptions storeOptions;
  storeOptions.threads = 1;
  renderer::writeSyntheticScene(store, options, storeOptions);
}

/// One session controller over a fake transport and a fake renderer, on a tiny two-field store
/// in a folder of its own (the data root): what the controller's test suites start from.
class ControllerFixture : public ::testing::Test {
protected:
  void SetUp() override {
    writeTinyStore(dir.path() / "tiny.zarr");
    config.dataRoots = {dir.path()};
    config.datasetRescanSeconds = 0.0;
    config.staticRoot = dir.path();
    start();
  }
  /// A new shared state and controller with the config as it is now.
  void start() {
    controller.reset();
    state.emplace(config, render);
    controller.emplace(*state, transport, 1);
  }
  void TearDown() override {
    controller.reset();
    state.reset();
  }

  ::apbr::test::TempDir dir;
  FakeTransport transport;
  FakeRenderService render;
  ServerConfig config;
  std::optional<SharedState> state;
  std::optional<SessionController> controller;
};

} // namespace apbr::server::test
