// The method of a playing frame (adaptive/playback_method.hpp): the pure choice, and the
// controller playing a small series over a fake back end: steps whose bricks the host cache
// holds play with I-PBR where its bricks fit, each frame showing the step asked for; a step whose
// bricks are still being read shows the newest ready one, never one older than the last shown
// nor one ahead of the request; a view whose bricks do not fit, or a forced O-PBR, plays O-PBR.
#include "adaptive/playback_method.hpp"
#include "adaptive/progressive_backend.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/memory_dataset.hpp"

#include <chrono>
#include <condition_variable>
#include <gtest/gtest.h>
#include <memory>
#include <mutex>
#include <thread>

using namespace apbr::renderer;

// ----- the choice

namespace {

PlaybackChoiceInput fitting() {
  PlaybackChoiceInput in;
  in.dataBytes = 100;
  in.gpuBytes = 1000;
  return in;
}

PlaybackCandidate ready(double seconds) { return PlaybackCandidate{true, seconds}; }

} // namespace

TEST(PlaybackMethod, IpbrWhereItsBricksFitAndNothingIsMeasured) {
  const PlaybackChoice choice = choosePlaybackMethod(fitting());
  EXPECT_EQ(choice.method, Method::Ipbr);
  EXPECT_EQ(choice.reason, SwitchReason::Fits);
}

TEST(PlaybackMethod, OpbrWhereTheBricksDoNotFitWithTheEntryMarginAndIpbrUntilTheyPassTheBudget) {
  PlaybackChoiceInput in = fitting();
  in.dataBytes = 950; // inside the budget, but not below (1 - 0.1) of it
  EXPECT_EQ(choosePlaybackMethod(in).method, Method::Opbr);
  EXPECT_EQ(choosePlaybackMethod(in).reason, SwitchReason::DoesNotFit);
  in.current = Method::Ipbr; // playing I-PBR: it stays until S_D reaches S_GPU
  EXPECT_EQ(choosePlaybackMethod(in).method, Method::Ipbr);
  in.dataBytes = 1000;
  EXPECT_EQ(choosePlaybackMethod(in).method, Method::Opbr);
  in.mode = ModeRequest::Ipbr; // a forced I-PBR that does not fit plays O-PBR as a paused view falls back
  EXPECT_EQ(choosePlaybackMethod(in).method, Method::Opbr);
}

TEST(PlaybackMethod, AForcedModeIsTheChoiceWhateverTheTimes) {
  PlaybackChoiceInput in = fitting();
  in.ipbr = ready(0.001);
  in.opbr = ready(1.0);
  in.mode = ModeRequest::Opbr;
  EXPECT_EQ(choosePlaybackMethod(in).method, Method::Opbr);
  EXPECT_EQ(choosePlaybackMethod(in).reason, SwitchReason::Forced);
  in.ipbr = ready(1.0);
  in.opbr = ready(0.001);
  in.mode = ModeRequest::Ipbr;
  EXPECT_EQ(choosePlaybackMethod(in).method, Method::Ipbr);
  EXPECT_EQ(choosePlaybackMethod(in).reason, SwitchReason::Forced);
}

TEST(PlaybackMethod, BothReadyAndMeasuredTheClearlyFasterOneWithHysteresis) {
  PlaybackChoiceInput in = fitting();
  in.ipbr = ready(0.100);
  in.opbr = ready(0.085); // faster, but not by the cost margin (0.2)
  in.current = Method::Ipbr;
  EXPECT_EQ(choosePlaybackMethod(in).method, Method::Ipbr);
  in.opbr = ready(0.070);
  EXPECT_EQ(choosePlaybackMethod(in).method, Method::Opbr);
  EXPECT_EQ(choosePlaybackMethod(in).reason, SwitchReason::Faster);
  in.current = Method::Opbr; // playing O-PBR: it stays until I-PBR's time is at most its own
  in.opbr = ready(0.090);
  EXPECT_EQ(choosePlaybackMethod(in).method, Method::Opbr);
  in.opbr = ready(0.100);
  EXPECT_EQ(choosePlaybackMethod(in).method, Method::Ipbr);
}

TEST(PlaybackMethod, AMethodWhoseDataIsNotReadyHasNoTimeAndIpbrDecides) {
  // O-PBR measured faster, but the step's sets are not made: generating them is what the frame
  // would wait for, so its time is not the one measured with ready sets.
  PlaybackChoiceInput in = fitting();
  in.current = Method::Opbr;
  in.ipbr = ready(0.100);
  in.opbr = PlaybackCandidate{false, 0.010};
  EXPECT_EQ(choosePlaybackMethod(in).method, Method::Ipbr);
  in.opbr = ready(0.010);
  EXPECT_EQ(choosePlaybackMethod(in).method, Method::Opbr);
}

TEST(PlaybackMethod, FrameTimesAreARunningMeanPerMethod) {
  PlaybackFrameTimes times(0.5);
  EXPECT_FALSE(times.of(Method::Ipbr));
  times.record(Method::Ipbr, 0.2);
  times.record(Method::Ipbr, 0.4);
  ASSERT_TRUE(times.of(Method::Ipbr));
  EXPECT_DOUBLE_EQ(*times.of(Method::Ipbr), 0.3);
  EXPECT_FALSE(times.of(Method::Opbr));
}

// ----- the controller over a fake back end

namespace {

constexpr std::int64_t kSteps = 4;
constexpr int kDims = 16;

/// A MemoryDataset whose bricks of one step are read only once the test opens its gate, so a
/// step "still being read" stays so for as long as the test needs; and whose bricks of another
/// step fail to read while the test says so.
class GatedSource final : public BrickSource {
public:
  explicit GatedSource(const MemoryDataset& data) : data_(data) {}
  const DatasetInfo& info() const override { return data_.info(); }
  BrickData readBrick(std::size_t field, std::int64_t step, const Index3& brick) const override {
    std::unique_lock lock(mutex_);
    opened_.wait(lock, [&] { return step != gatedStep_ || open_; });
    if (step == failingStep_) throw DataError("brick of step " + std::to_string(step) + " missing");
    return data_.readBrick(field, step, brick);
  }
  BrickRange brickRange(std::size_t field, std::int64_t step, const Index3& brick) const override {
    return data_.brickRange(field, step, brick);
  }
  void gate(std::int64_t step) {
    std::lock_guard lock(mutex_);
    gatedStep_ = step;
    open_ = false;
  }
  void fail(std::int64_t step) {
    std::lock_guard lock(mutex_);
    failingStep_ = step;
  }
  void open() {
    {
      std::lock_guard lock(mutex_);
      open_ = true;
    }
    opened_.notify_all();
  }

private:
  const MemoryDataset& data_;
  mutable std::mutex mutex_;
  mutable std::condition_variable opened_;
  std::int64_t gatedStep_ = -1;
  bool open_ = true;
  std::int64_t failingStep_ = -1;
};

/// Holds nothing; records the method and step of each accumulate. Its brick preparation reads
/// the visible bricks through the cache, as a back end's does, and is chunked (the first
/// `streamingFrames` chunked calls report slots missing).
class RecordingBackend final : public ProgressiveBackend {
public:
  RecordingBackend(std::int64_t budget, ParticleGenerator generator, std::int64_t streamingFrames)
      : account_("playback", budget), generator_(generator), streaming_(streamingFrames) {}
  Backend backend() const override { return Backend::Cpu; }
  GpuMemoryAccount& account() override { return account_; }
  std::int64_t deviceFreeBytes() const override { return -1; }
  ParticleGenerator automaticGenerator() const override { return generator_; }
  std::int64_t maxParticlesPerSet() const override { return std::int64_t{1} << 20; }
  std::int64_t bytesToHoldParticle() const override { return 16; }
  std::int64_t prepareBricks(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                             const BrickOccupancy&, const std::vector<std::int64_t>& visible, std::int64_t maxUploads,
                             FrameStats&) override {
    if (maxUploads >= 0 && streaming_ > 0) return streaming_--;
    const BrickGrid grid = bricks.source().info().brickGrid();
    for (const std::int64_t b : visible)
      for (const FieldLayer& layer : layers) bricks.get(BrickKey{layer.field, step, grid.fromLinear(b)});
    return 0;
  }
  void releaseBricks() override {}
  std::int64_t brickBytes() const override { return 0; }
  BrickLayout brickLayout() const override { return BrickLayout::gl(); }
  std::int64_t residentBricks() const override { return 0; }
  std::int64_t uploadedBricks() const override { return 0; }
  void prepareParticles(BrickCache&, std::int64_t, const std::vector<FieldLayer>&, const BrickOccupancy&,
                        const ParticleSettings&, double, int, std::uint32_t, FrameStats&) override {}
  void releaseParticles() override {}
  void setParticleProvider(ParticleSetProvider) override {}
  void setMeshes(const std::vector<TriangleMesh>&) override {}
  void accumulate(const EnsembleBatch& batch) override {
    if (batch.restart) count_ = 0;
    count_ += batch.count;
    drawn.push_back({batch.method, batch.step});
    width_ = batch.settings.base.width;
    height_ = batch.settings.base.height;
  }
  int accumulatedEnsembles() const override { return count_; }
  Image resolve() override { return Image(width_, height_); }

  struct Drawn {
    Method method;
    std::int64_t step;
  };
  std::vector<Drawn> drawn;

private:
  GpuMemoryAccount account_;
  ParticleGenerator generator_;
  std::int64_t streaming_;
  int count_ = 0, width_ = 1, height_ = 1;
};

struct Series {
  explicit Series(std::int64_t budget = std::int64_t{1} << 30, ParticleGenerator generator = ParticleGenerator::Cpu) {
    DatasetInfo info;
    info.name = "series";
    info.grid.dims = {kDims, kDims, kDims};
    info.brickSize = 8;
    info.timeValues = {0.0, 1.0, 2.0, 3.0};
    info.fields.push_back({"f", ScalarType::Float32, 0.0, 1.0, {}, ""});
    data = std::make_unique<MemoryDataset>(info);
    for (std::int64_t t = 0; t < kSteps; ++t)
      for (std::int64_t z = 0; z < kDims; ++z)
        for (std::int64_t y = 0; y < kDims; ++y)
          for (std::int64_t x = 0; x < kDims; ++x) data->set(0, t, {x, y, z}, 0.2 + 0.1 * double(t));
    source = std::make_unique<GatedSource>(*data);
    cache = std::make_unique<BrickCache>(*source, std::int64_t{1} << 24);
    AdaptiveRendererSettings settings;
    settings.refinement.movingEnsembles = 2;
    settings.refinement.targetEnsembles = 8;
    settings.prefetchSteps = 3;
    auto recording = std::make_unique<RecordingBackend>(budget, generator, 4);
    backend = recording.get();
    renderer = std::make_unique<AdaptiveRenderer>(std::move(recording), *cache, settings);
    request.layers.push_back({0, TransferFunction({{0.0, {1.0, 1.0, 1.0}}}, {{0.0, 0.2}}, 1.0)});
    request.render.base.width = request.render.base.height = 16;
    request.render.ensembles = 2;
    request.render.particles.radius = 2.0;
    request.camera.eye = {8.0, 8.0, 60.0};
    request.camera.target = {8.0, 8.0, 8.0};
  }
  ~Series() {
    source->open(); // a read-ahead waiting at the gate ends before the renderer's threads stop
    renderer.reset();
  }

  /// Every brick of `step` read into the host cache, as the first pass of a playback leaves it.
  void hold(std::int64_t step) {
    const Index3 counts = data->info().brickGrid().counts();
    for (std::int64_t z = 0; z < counts[2]; ++z)
      for (std::int64_t y = 0; y < counts[1]; ++y)
        for (std::int64_t x = 0; x < counts[0]; ++x) cache->get(BrickKey{0, step, {x, y, z}});
  }

  /// A playing frame of `step`, the steps after it named as coming next.
  AdaptiveFrameStats play(std::int64_t step, double now) {
    request.playing = true;
    request.step = step;
    request.upcomingSteps.clear();
    for (std::int64_t k = 1; k < kSteps; ++k) request.upcomingSteps.push_back((step + k) % kSteps);
    AdaptiveFrameStats stats;
    renderer->frame(request, now, &stats);
    return stats;
  }

  std::unique_ptr<MemoryDataset> data;
  std::unique_ptr<GatedSource> source;
  std::unique_ptr<BrickCache> cache;
  RecordingBackend* backend = nullptr;
  std::unique_ptr<AdaptiveRenderer> renderer;
  AdaptiveFrameRequest request;
};

/// Waits (at most 60 s: only so that a broken read-ahead cannot hang the suite) until the
/// renderer says `step` could be played now.
bool waitReady(const Series& series, std::int64_t step) {
  const auto end = std::chrono::steady_clock::now() + std::chrono::seconds(60);
  AdaptiveFrameRequest r = series.request;
  r.playing = true;
  while (!series.renderer->stepReady(r, step)) {
    if (std::chrono::steady_clock::now() > end) return false;
    std::this_thread::sleep_for(std::chrono::milliseconds(5));
  }
  return true;
}

} // namespace

TEST(PlaybackController, HostCachedStepsWhoseBricksFitPlayIpbrEachFrameTheStepAskedFor) {
  Series series;
  for (std::int64_t t = 0; t < kSteps; ++t) series.hold(t);
  for (int frame = 0; frame < 2 * int(kSteps); ++frame) {
    const std::int64_t step = frame % kSteps;
    const AdaptiveFrameStats stats = series.play(step, 0.1 * frame);
    EXPECT_EQ(stats.method, Method::Ipbr) << "frame " << frame << ": the step's bricks are in the host cache and fit";
    // The stats give the playback's choice and its reason, not the mode it forces on the policy.
    EXPECT_EQ(stats.choice.method, Method::Ipbr);
    EXPECT_EQ(stats.choice.reason, SwitchReason::Fits) << "frame " << frame;
    EXPECT_EQ(stats.step, step) << "frame " << frame;
    ASSERT_FALSE(series.backend->drawn.empty());
    EXPECT_EQ(series.backend->drawn.back().method, Method::Ipbr);
    EXPECT_EQ(series.backend->drawn.back().step, step) << "the image is of the step the frame says";
  }
  const AdaptiveFrameStats last = series.play(0, 1.0);
  EXPECT_EQ(last.stepsSkipped, 0);
  EXPECT_EQ(last.particleCacheMisses, 0) << "no particle set was generated for an I-PBR playback";
}

TEST(PlaybackController, AStepStillBeingReadShowsTheNewestReadyOneAmongTheLastTwoAsked) {
  Series series;
  series.hold(0);
  series.hold(1);
  series.hold(3);
  series.source->gate(2); // step 2's bricks come only once the gate opens
  std::int64_t lastShown = -1, previousAsked = -1;
  const auto play = [&](std::int64_t step, double now) {
    const AdaptiveFrameStats stats = series.play(step, now);
    EXPECT_EQ(stats.method, Method::Ipbr);
    EXPECT_TRUE(stats.step == step || stats.step == previousAsked)
        << "asked " << step << " after " << previousAsked << ", shown " << stats.step;
    EXPECT_GE(stats.step, lastShown) << "playback never goes back";
    EXPECT_LE(stats.step, step) << "nor ahead of the request";
    lastShown = stats.step;
    previousAsked = step;
    return stats;
  };
  EXPECT_EQ(play(0, 0.0).step, 0);
  EXPECT_EQ(play(1, 0.1).step, 1);
  const AdaptiveFrameStats behind = play(2, 0.2);
  EXPECT_EQ(behind.step, 1) << "step 2's bricks are not in the host cache: the frame does not wait for them";
  EXPECT_EQ(behind.stepsSkipped, 1);
  EXPECT_FALSE(series.renderer->stepReady(series.request, 2));
  series.source->open();
  ASSERT_TRUE(waitReady(series, 2)) << "the read-ahead brings the requested step";
  EXPECT_EQ(play(2, 0.3).step, 2);
  EXPECT_EQ(play(3, 0.4).step, 3);
}

TEST(PlaybackController, AStepWhoseBricksCannotBeReadReportsItOnceTheReadAheadEnded) {
  Series series;
  series.hold(0);
  series.hold(1);
  series.hold(3);
  series.source->fail(2);
  series.play(0, 0.0);
  series.play(1, 0.1); // asks the read-ahead for step 2, which fails in the background
  bool reported = false;
  for (int i = 0; i < 3000 && !reported; ++i) { // 60 s at most: only a broken read-ahead takes that long
    try {
      EXPECT_EQ(series.play(2, 0.2).step, 1) << "while the read-ahead goes on, the step before is shown";
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
    } catch (const DataError& e) {
      reported = true;
      EXPECT_NE(std::string(e.what()).find("step 2"), std::string::npos) << e.what();
    }
  }
  EXPECT_TRUE(reported) << "once the read-ahead ended without the step, the frame reads it and reports the failure";
  EXPECT_EQ(series.play(3, 0.3).step, 3) << "the other steps still play";
  series.source->fail(-1); // the file is back: step 2 is read again and plays
  series.play(2, 0.4);
  ASSERT_TRUE(waitReady(series, 2));
  EXPECT_EQ(series.play(2, 0.5).step, 2);
}

TEST(PlaybackController, AViewWhoseBricksDoNotFitPlaysOpbr) {
  Series series(1024); // 1 KB: not one brick's slot fits
  for (std::int64_t t = 0; t < kSteps; ++t) series.hold(t);
  const AdaptiveFrameStats stats = series.play(0, 0.0);
  EXPECT_EQ(stats.method, Method::Opbr);
  EXPECT_EQ(stats.choice.reason, SwitchReason::DoesNotFit);
  ASSERT_FALSE(series.backend->drawn.empty());
  EXPECT_EQ(series.backend->drawn.back().method, Method::Opbr);
}

TEST(PlaybackController, AForcedOpbrPlaysOpbr) {
  Series series;
  for (std::int64_t t = 0; t < kSteps; ++t) series.hold(t);
  series.request.mode = ModeRequest::Opbr;
  EXPECT_EQ(series.play(0, 0.0).choice.reason, SwitchReason::Forced);
  EXPECT_EQ(series.play(1, 0.1).method, Method::Opbr);
}

TEST(PlaybackController, APausedViewWhoseBricksAreHostCachedDrawsIpbrAtItsFirstFrame) {
  // A new session on a dataset another one left in the host cache: the switch to I-PBR makes the
  // bricks resident at once, rather than drawing its first frames with CPU-generated particle
  // sets while the bricks go up in chunks.
  Series series;
  series.hold(0);
  AdaptiveFrameStats stats;
  series.renderer->frame(series.request, 0.0, &stats);
  EXPECT_EQ(stats.method, Method::Ipbr);
  EXPECT_EQ(stats.switchCount, 1);
}

TEST(PlaybackController, OnAGpuThatMakesItsOwnSetsTheSwitchStillGoesUpInChunks) {
  // There the O-PBR frames in between cost a GPU generation, not a CPU one: the chunks keep
  // them short.
  Series series(std::int64_t{1} << 30, ParticleGenerator::Gpu);
  series.hold(0);
  AdaptiveFrameStats stats;
  series.renderer->frame(series.request, 0.0, &stats);
  EXPECT_EQ(stats.method, Method::Opbr);
  EXPECT_EQ(stats.preparing, Method::Ipbr);
}
