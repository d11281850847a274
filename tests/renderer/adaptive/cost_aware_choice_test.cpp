// The cost-aware APBR choice: the running cost model (method_cost.hpp), the policy's use of its
// predictions (switch_policy.hpp), and the controller driving both over a fake back end whose
// ensembles cost known times on an injected clock.
#include "adaptive/progressive_backend.hpp"
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/memory_dataset.hpp"

#include <gtest/gtest.h>

#include <memory>

using namespace apbr::renderer;

namespace {

SwitchPolicySettings noDwell() {
  SwitchPolicySettings s;
  s.minDwellSeconds = 0.0;
  s.minDwellFrames = 0;
  return s;
}

constexpr std::int64_t kGpu = 1000;
constexpr std::int64_t kFits = 100; // S_D well inside S_GPU

PredictedTimes times(double opbr, double ipbr) { return PredictedTimes{opbr, ipbr}; }

} // namespace

// ----- the model

TEST(MethodCostModel, PredictsNothingBeforeItsMinimumFrames) {
  CostModelSettings settings;
  settings.minFrames = 3;
  settings.warmupFrames = 0; // MethodCostModel.WarmUpFramesAreNotAveraged
  MethodCostModel model(settings);
  const QualityTarget target{8, 0.0, 4096};
  model.recordFrame(Method::Ipbr, 64, 64, 2, 0.02);
  model.recordFrame(Method::Ipbr, 64, 64, 2, 0.02);
  EXPECT_FALSE(model.predictSeconds(Method::Ipbr, 64, 64, target, 4096));
  model.recordFrame(Method::Ipbr, 64, 64, 4, 0.04);
  ASSERT_TRUE(model.predictSeconds(Method::Ipbr, 64, 64, target, 4096));
  EXPECT_DOUBLE_EQ(*model.predictSeconds(Method::Ipbr, 64, 64, target, 4096), 8 * 0.01);
  EXPECT_FALSE(model.predictSeconds(Method::Ipbr, 32, 32, target, 4096)) << "another image size is another model";
  EXPECT_FALSE(model.predictSeconds(Method::Opbr, 64, 64, target, 4096)) << "and another method";
}

TEST(MethodCostModel, AnRmseTargetNeedsTheEnsemblesOfTheInverseSquareRootLaw) {
  MethodCostModel model;
  const QualityTarget target{0, 0.01, 4096};
  EXPECT_FALSE(model.ensemblesToTarget(Method::Ipbr, 8, 8, target, 4096)) << "no error measured yet";
  // c = RMSE sqrt(N) = 0.05 sqrt(4) = 0.1: N = (0.1 / 0.01)^2 = 100.
  model.recordRmse(Method::Ipbr, 8, 8, 0.05, 4);
  EXPECT_EQ(model.ensemblesToTarget(Method::Ipbr, 8, 8, target, 4096), 100);
  // A count target that comes first ends the refinement there.
  EXPECT_EQ(model.ensemblesToTarget(Method::Ipbr, 8, 8, QualityTarget{64, 0.01, 4096}, 4096), 64);
  // O-PBR stops at its Lr sets: 100 are more than 16, so it never reaches the target.
  model.recordRmse(Method::Opbr, 8, 8, 0.05, 4);
  EXPECT_FALSE(model.ensemblesToTarget(Method::Opbr, 8, 8, target, 16));
  EXPECT_EQ(model.ensemblesToTarget(Method::Opbr, 8, 8, target, 128), 100);
}

TEST(MethodCostModel, TheExpectedEstimatorReachesAnRmseTargetInOneEnsemble) {
  MethodCostModel model;
  model.recordRmse(Method::Ipbr, 8, 8, 0.0, 1); // no variance: the refinement reports 0
  EXPECT_EQ(model.ensemblesToTarget(Method::Ipbr, 8, 8, QualityTarget{256, 1e-4, 4096}, 4096), 1);
}

TEST(MethodCostModel, AnEnsembleTargetBeyondLrIsOutOfOpbrsReach) {
  // The server's defaults (Lr 2, target 256) are this case: O-PBR stops at Lr sets, short of
  // the target, so it has no time to the target and the paper's rule decides.
  CostModelSettings settings;
  settings.warmupFrames = 0;
  MethodCostModel model(settings);
  for (int i = 0; i < 3; ++i) model.recordFrame(Method::Opbr, 8, 8, 2, 0.002);
  EXPECT_FALSE(model.predictSeconds(Method::Opbr, 8, 8, QualityTarget{256, 0.0, 4096}, 16));
  EXPECT_DOUBLE_EQ(*model.predictSeconds(Method::Opbr, 8, 8, QualityTarget{16, 0.0, 4096}, 16), 16 * 0.001);
}

TEST(MethodCostModel, RememberedSizesAreBounded) {
  CostModelSettings settings;
  settings.minFrames = 1;
  settings.warmupFrames = 0;
  settings.sizeLimit = 2;
  MethodCostModel model(settings);
  model.recordFrame(Method::Ipbr, 1, 1, 1, 1.0);
  model.recordFrame(Method::Ipbr, 2, 2, 1, 1.0);
  model.recordFrame(Method::Ipbr, 1, 1, 1, 1.0); // 1 x 1 used last: 2 x 2 is the one to go
  model.recordFrame(Method::Ipbr, 3, 3, 1, 1.0);
  EXPECT_TRUE(model.secondsPerEnsemble(Method::Ipbr, 1, 1));
  EXPECT_FALSE(model.secondsPerEnsemble(Method::Ipbr, 2, 2));
  EXPECT_TRUE(model.secondsPerEnsemble(Method::Ipbr, 3, 3));
}

TEST(MethodCostModel, WarmUpFramesAreNotAveraged) {
  CostModelSettings settings;
  settings.minFrames = 2;
  settings.warmupFrames = 1;
  MethodCostModel model(settings);
  const QualityTarget target{8, 0.0, 4096};
  model.recordFrame(Method::Opbr, 8, 8, 2, 2.0); // the first: the particle sets were made
  model.recordFrame(Method::Opbr, 8, 8, 2, 0.02);
  EXPECT_FALSE(model.predictSeconds(Method::Opbr, 8, 8, target, 16)) << "one measured frame of the two needed";
  model.recordFrame(Method::Opbr, 8, 8, 2, 0.02);
  ASSERT_TRUE(model.predictSeconds(Method::Opbr, 8, 8, target, 16));
  EXPECT_DOUBLE_EQ(*model.predictSeconds(Method::Opbr, 8, 8, target, 16), 8 * 0.01) << "the warm-up frame left out";
  // A switch back to it (or a scene change) warms up again: the next frame is skipped too.
  model.markChange(Method::Opbr);
  model.recordFrame(Method::Opbr, 8, 8, 2, 2.0);
  EXPECT_DOUBLE_EQ(*model.predictSeconds(Method::Opbr, 8, 8, target, 16), 8 * 0.01);
  model.recordFrame(Method::Opbr, 8, 8, 2, 0.04);
  EXPECT_GT(*model.predictSeconds(Method::Opbr, 8, 8, target, 16), 8 * 0.01) << "measured again after the warm-up";
  model.markChange(Method::Ipbr); // another method's change does not touch it
  model.recordFrame(Method::Opbr, 8, 8, 2, 0.04);
  EXPECT_GT(*model.predictSeconds(Method::Opbr, 8, 8, target, 16), 8 * 0.0125);
}

TEST(MethodCostModel, AnEstimateNotMeasuredForStaleFramesGoesBackToUnknown) {
  CostModelSettings settings;
  settings.minFrames = 1;
  settings.warmupFrames = 0;
  settings.staleFrames = 4;
  MethodCostModel model(settings);
  const QualityTarget target{8, 0.0, 4096};
  model.recordFrame(Method::Opbr, 8, 8, 8, 0.08);
  for (int i = 0; i < 3; ++i) model.recordFrame(Method::Ipbr, 8, 8, 8, 0.8);
  for (int i = 0; i < 10; ++i) model.recordFrame(Method::Ipbr, 4, 4, 8, 0.8); // another size: no ageing here
  EXPECT_TRUE(model.predictSeconds(Method::Opbr, 8, 8, target, 16)) << "3 frames of the other method: still known";
  model.recordFrame(Method::Ipbr, 8, 8, 8, 0.8);
  EXPECT_FALSE(model.predictSeconds(Method::Opbr, 8, 8, target, 16))
      << "4 frames of I-PBR without one of O-PBR: back to the prior, the paper's rule decides";
  EXPECT_TRUE(model.predictSeconds(Method::Ipbr, 8, 8, target, 4096)) << "the method in use stays measured";
  model.recordFrame(Method::Opbr, 8, 8, 8, 0.16);
  ASSERT_TRUE(model.predictSeconds(Method::Opbr, 8, 8, target, 16));
  EXPECT_DOUBLE_EQ(*model.predictSeconds(Method::Opbr, 8, 8, target, 16), 0.16)
      << "measured afresh, not averaged with the old";
}

TEST(MethodCostModel, TheTwoIpbrEstimatorsAreMeasuredApart) {
  CostModelSettings settings;
  settings.minFrames = 1;
  settings.warmupFrames = 0;
  MethodCostModel model(settings);
  const QualityTarget target{0, 0.01, 4096};
  model.recordFrame(Method::Ipbr, 8, 8, 4, 0.04, IpbrEstimator::Stochastic);
  model.recordRmse(Method::Ipbr, 8, 8, 0.05, 4, IpbrEstimator::Stochastic);
  model.recordFrame(Method::Ipbr, 8, 8, 1, 0.5, IpbrEstimator::Expected);
  model.recordRmse(Method::Ipbr, 8, 8, 0.0, 1, IpbrEstimator::Expected);
  EXPECT_DOUBLE_EQ(*model.predictSeconds(Method::Ipbr, 8, 8, target, 4096, IpbrEstimator::Stochastic), 100 * 0.01);
  EXPECT_DOUBLE_EQ(*model.predictSeconds(Method::Ipbr, 8, 8, target, 4096, IpbrEstimator::Expected), 0.5);
  EXPECT_DOUBLE_EQ(*model.predictSeconds(Method::Ipbr, 8, 8, target, 4096), 100 * 0.01) << "stochastic by default";
  EXPECT_TRUE(model.secondsPerEnsemble(Method::Opbr, 8, 8, IpbrEstimator::Expected) ==
              model.secondsPerEnsemble(Method::Opbr, 8, 8))
      << "O-PBR has no estimator";
}

TEST(MethodCostModel, BadSettingsAreRequestErrors) {
  CostModelSettings s;
  s.minFrames = 0;
  EXPECT_THROW(MethodCostModel{s}, RequestError);
  s = {};
  s.weight = 0.0;
  EXPECT_THROW(MethodCostModel{s}, RequestError);
  s = {};
  s.warmupFrames = -1;
  EXPECT_THROW(MethodCostModel{s}, RequestError);
  s = {};
  s.staleFrames = 0;
  EXPECT_THROW(MethodCostModel{s}, RequestError);
  SwitchPolicySettings p;
  p.costMargin = 1.0;
  EXPECT_THROW(SwitchPolicy{p}, RequestError);
}

// ----- the policy

TEST(CostAwarePolicy, ThePapersCostRatioGivesThePapersChoice) {
  // On a GPU I-PBR reaches the target several times sooner (the paper's ratio): I-PBR whenever
  // the view fits, exactly as without predictions.
  SwitchPolicy policy(noDwell());
  const SwitchDecision d = policy.update(kFits, kGpu, 0.0, times(1.0, 0.2));
  ASSERT_EQ(d.prepare, Method::Ipbr);
  EXPECT_EQ(policy.history().back().reason, SwitchReason::Fits);
  ASSERT_TRUE(policy.reportReady(Method::Ipbr, 0.0));
  for (int i = 1; i < 20; ++i) EXPECT_FALSE(policy.update(kFits, kGpu, i, times(1.0, 0.2)).prepare);
  EXPECT_EQ(policy.choice().method, Method::Ipbr);
  EXPECT_EQ(policy.choice().reason, SwitchReason::Fits);
  EXPECT_EQ(policy.choice().predicted, times(1.0, 0.2));
  // Any ratio that favours I-PBR, however slightly, keeps it.
  EXPECT_FALSE(policy.update(kFits, kGpu, 30.0, times(1.0, 0.999)).prepare);
}

TEST(CostAwarePolicy, WithoutBothPredictionsThePapersRuleApplies) {
  SwitchPolicy policy(noDwell());
  ASSERT_EQ(policy.update(kFits, kGpu, 0.0, PredictedTimes{0.01, std::nullopt}).prepare, Method::Ipbr);
  ASSERT_TRUE(policy.reportReady(Method::Ipbr, 0.0));
  EXPECT_FALSE(policy.update(kFits, kGpu, 1.0, PredictedTimes{0.01, std::nullopt}).prepare);
  EXPECT_FALSE(policy.update(kFits, kGpu, 2.0, PredictedTimes{std::nullopt, 5.0}).prepare);
  EXPECT_EQ(policy.choice().reason, SwitchReason::Fits);
}

TEST(CostAwarePolicy, OpbrIsChosenWhenItsMeasuredTimeReachesTheTargetSooner) {
  SwitchPolicy policy(noDwell(), Method::Ipbr);
  const SwitchDecision d = policy.update(kFits, kGpu, 0.0, times(0.1, 1.0));
  ASSERT_EQ(d.prepare, Method::Opbr);
  EXPECT_TRUE(d.requested);
  EXPECT_EQ(policy.history().back().reason, SwitchReason::Faster);
  EXPECT_EQ(policy.choice().method, Method::Opbr);
  EXPECT_EQ(policy.choice().reason, SwitchReason::Faster);
  EXPECT_STREQ(switchReasonName(SwitchReason::Faster), "faster");
}

TEST(CostAwarePolicy, WhatDoesNotFitIsNotACandidateHoweverFast) {
  SwitchPolicy policy(noDwell());
  EXPECT_FALSE(policy.update(kGpu, kGpu, 0.0, times(10.0, 0.001)).prepare);
  EXPECT_EQ(policy.choice().method, Method::Opbr);
  EXPECT_EQ(policy.choice().reason, SwitchReason::DoesNotFit);
}

TEST(CostAwarePolicy, NoFlipWhileTheRatioJittersInsideTheCostBand) {
  // Leave I-PBR below 0.8 of its time, come back at 1.0: ratios in between change nothing.
  SwitchPolicySettings settings = noDwell();
  settings.costMargin = 0.2;
  SwitchPolicy policy(settings, Method::Ipbr);
  for (int i = 0; i < 50; ++i)
    EXPECT_FALSE(policy.update(kFits, kGpu, i, times(i % 2 ? 0.81 : 0.99, 1.0)).prepare) << i;
  ASSERT_EQ(policy.update(kFits, kGpu, 50.0, times(0.79, 1.0)).prepare, Method::Opbr);
  ASSERT_TRUE(policy.reportReady(Method::Opbr, 50.0));
  for (int i = 51; i < 100; ++i)
    EXPECT_FALSE(policy.update(kFits, kGpu, i, times(i % 2 ? 0.81 : 0.99, 1.0)).prepare) << i;
  EXPECT_EQ(policy.choice().reason, SwitchReason::Faster);
  ASSERT_EQ(policy.update(kFits, kGpu, 100.0, times(1.0, 1.0)).prepare, Method::Ipbr);
  EXPECT_EQ(policy.history().back().reason, SwitchReason::Fits);
  EXPECT_EQ(policy.switchCount(), 1);
}

TEST(CostAwarePolicy, PredictionsSwingingAcrossTheBandSwitchAtMostOncePerDwell) {
  SwitchPolicySettings settings;
  settings.minDwellSeconds = 1.0;
  SwitchPolicy policy(settings, Method::Ipbr);
  // Every frame (0.1 s) the prediction swings from O-PBR clearly faster to I-PBR clearly faster.
  for (int i = 0; i < 100; ++i) {
    const double now = 0.1 * i;
    const SwitchDecision d = policy.update(kFits, kGpu, now, i % 2 ? times(0.1, 1.0) : times(1.0, 0.1));
    if (d.requested) {
      ASSERT_TRUE(policy.reportReady(*d.prepare, now));
    }
  }
  // 9.9 s with a dwell of 1 s: at most one switch per dwell, and a switch at most every other frame.
  EXPECT_LE(policy.switchCount(), 10);
  EXPECT_GE(policy.switchCount(), 1);
  const auto& history = policy.history();
  for (std::size_t i = 1; i < history.size(); ++i)
    if (history[i].outcome == SwitchOutcome::Completed && history[i - 1].outcome == SwitchOutcome::Completed) {
      EXPECT_GE(history[i].requestedAt - history[i - 1].endedAt, 1.0 - 1e-9);
    }
}

// ----- the controller over a fake back end

namespace {

/// A back end whose ensembles cost a fixed time per method on an injected clock, whose bricks
/// stream in over the first `streamingFrames` switch steps, and which holds nothing.
class TimedBackend final : public ProgressiveBackend {
public:
  TimedBackend(double& clock, double opbrSeconds, double ipbrSeconds, std::int64_t streamingFrames,
               double expectedSeconds)
      : clock_(clock), opbr_(opbrSeconds), ipbr_(ipbrSeconds), expected_(expectedSeconds), streaming_(streamingFrames) {
  }
  Backend backend() const override { return Backend::Cpu; }
  GpuMemoryAccount& account() override { return account_; }
  std::int64_t deviceFreeBytes() const override { return -1; }
  ParticleGenerator automaticGenerator() const override { return ParticleGenerator::Cpu; }
  std::int64_t maxParticlesPerSet() const override { return std::int64_t{1} << 20; }
  std::int64_t bytesToHoldParticle() const override { return 16; }
  std::int64_t prepareBricks(BrickCache&, std::int64_t, const std::vector<FieldLayer>&, const BrickOccupancy&,
                             const std::vector<std::int64_t>&, std::int64_t maxUploads, FrameStats&) override {
    if (maxUploads >= 0 && streaming_ > 0) return streaming_--;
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
    const bool expected = batch.settings.estimator == IpbrEstimator::Expected;
    clock_ += batch.count * (batch.method == Method::Opbr ? opbr_ : expected ? expected_ : ipbr_);
    estimators_.push_back(batch.method == Method::Ipbr ? std::optional(batch.settings.estimator) : std::nullopt);
    width_ = batch.settings.base.width;
    height_ = batch.settings.base.height;
  }
  int accumulatedEnsembles() const override { return count_; }
  Image resolve() override { return Image(width_, height_); }

private:
  double& clock_;
  double opbr_, ipbr_, expected_;
  std::int64_t streaming_;

public:
  std::vector<std::optional<IpbrEstimator>> estimators_; // per accumulate: I-PBR's estimator

private:
  GpuMemoryAccount account_{"timed", std::int64_t{1} << 30};
  int count_ = 0, width_ = 1, height_ = 1;
};

struct TimedSession {
  static constexpr int kEnsembles = 8; // the count target, and Lr: both methods can reach it

  TimedSession(double opbrSeconds, double ipbrSeconds, double expectedSeconds = -1.0) {
    DatasetInfo info;
    info.name = "timed";
    info.grid.dims = {16, 16, 16};
    info.brickSize = 8;
    info.fields.push_back({"f", ScalarType::Float32, 0.0, 1.0, {}, ""});
    data = std::make_unique<MemoryDataset>(info);
    for (std::int64_t z = 0; z < 16; ++z)
      for (std::int64_t y = 0; y < 16; ++y)
        for (std::int64_t x = 0; x < 16; ++x) data->set(0, 0, {x, y, z}, 0.5);
    cache = std::make_unique<BrickCache>(*data, std::int64_t{1} << 24);
    AdaptiveRendererSettings settings;
    settings.refinement.targetEnsembles = kEnsembles;
    settings.refinement.movingEnsembles = 2;
    settings.workClock = [this] { return clock; };
    auto timed = std::make_unique<TimedBackend>(clock, opbrSeconds, ipbrSeconds, 4,
                                                expectedSeconds < 0.0 ? ipbrSeconds : expectedSeconds);
    backend = timed.get();
    renderer = std::make_unique<AdaptiveRenderer>(std::move(timed), *cache, settings);
    request.layers.push_back({0, TransferFunction({{0.0, {1.0, 1.0, 1.0}}}, {{0.0, 0.2}}, 1.0)});
    request.render.base.width = request.render.base.height = 16;
    request.render.ensembles = kEnsembles;
    request.camera.eye = {8.0, 8.0, 60.0};
    request.camera.target = {8.0, 8.0, 8.0};
  }

  /// One moving frame (the camera nudged, so every frame restarts and is measured) at `now`.
  AdaptiveFrameStats frame(double now) {
    request.camera.eye.x += 0.01;
    return stillFrame(now);
  }
  /// A frame of the same camera as the one before: the view is still.
  AdaptiveFrameStats stillFrame(double now) {
    AdaptiveFrameStats stats;
    renderer->frame(request, now, &stats);
    return stats;
  }

  double clock = 0.0;
  TimedBackend* backend = nullptr;
  std::unique_ptr<MemoryDataset> data;
  std::unique_ptr<BrickCache> cache;
  std::unique_ptr<AdaptiveRenderer> renderer;
  AdaptiveFrameRequest request;
};

} // namespace

TEST(CostAwareController, ThePapersCostRatioKeepsIpbr) {
  // I-PBR 1 ms per ensemble, O-PBR 10 ms: the GPU's ratio.
  TimedSession session(0.010, 0.001);
  AdaptiveFrameStats stats;
  for (int i = 0; i < 40; ++i) stats = session.frame(0.1 * i);
  EXPECT_EQ(stats.method, Method::Ipbr);
  EXPECT_EQ(stats.switchCount, 1) << "the paper's switch to I-PBR once its bricks were in, and no other";
  EXPECT_EQ(stats.choice.method, Method::Ipbr);
  EXPECT_EQ(stats.choice.reason, SwitchReason::Fits);
  // Both measured (O-PBR while the bricks streamed in): 8 ensembles each.
  ASSERT_TRUE(stats.choice.predicted.ipbr && stats.choice.predicted.opbr);
  EXPECT_NEAR(*stats.choice.predicted.ipbr, TimedSession::kEnsembles * 0.001, 1e-12);
  EXPECT_NEAR(*stats.choice.predicted.opbr, TimedSession::kEnsembles * 0.010, 1e-12);
}

TEST(CostAwareController, MeasuredTimesChooseOpbrWhereItReachesTheTargetSooner) {
  // The CPU's ratio can be the other way round: O-PBR 1 ms per ensemble, I-PBR 10 ms.
  TimedSession session(0.001, 0.010);
  AdaptiveFrameStats stats;
  bool sawIpbr = false;
  for (int i = 0; i < 40; ++i) {
    stats = session.frame(0.1 * i);
    sawIpbr = sawIpbr || stats.method == Method::Ipbr;
  }
  EXPECT_TRUE(sawIpbr) << "before I-PBR was measured, the paper's rule took it";
  EXPECT_EQ(stats.method, Method::Opbr);
  EXPECT_EQ(stats.switchCount, 2) << "to I-PBR by the paper's rule, back to O-PBR by the times, then no flapping";
  EXPECT_EQ(stats.choice.method, Method::Opbr);
  EXPECT_EQ(stats.choice.reason, SwitchReason::Faster);
  ASSERT_TRUE(stats.lastSwitch);
  EXPECT_EQ(stats.lastSwitch->to, Method::Opbr);
  EXPECT_EQ(stats.lastSwitch->reason, SwitchReason::Faster);
  ASSERT_TRUE(stats.choice.predicted.ipbr && stats.choice.predicted.opbr);
  EXPECT_NEAR(*stats.choice.predicted.opbr, TimedSession::kEnsembles * 0.001, 1e-12);
  EXPECT_NEAR(*stats.choice.predicted.ipbr, TimedSession::kEnsembles * 0.010, 1e-12);
}

TEST(CostAwareController, AForcedModeIsTheChoiceWhateverTheTimes) {
  TimedSession session(0.001, 0.010);
  session.request.mode = ModeRequest::Ipbr;
  AdaptiveFrameStats stats;
  for (int i = 0; i < 20; ++i) stats = session.frame(0.1 * i);
  EXPECT_EQ(stats.method, Method::Ipbr);
  EXPECT_EQ(stats.choice.reason, SwitchReason::Forced);
}

// ----- the still refinement's I-PBR estimator

namespace {

TriangleMesh square(float opacity) {
  TriangleMesh mesh;
  mesh.positions = {{0.0f, 0.0f, 8.0f}, {16.0f, 0.0f, 8.0f}, {0.0f, 16.0f, 8.0f}};
  mesh.triangles = {{0, 1, 2}};
  mesh.opacity = opacity;
  return mesh;
}

/// Moving frames until I-PBR is in use and measured.
void moveUntilIpbr(TimedSession& session) {
  for (int i = 0; i < 20; ++i) session.frame(0.1 * i);
  ASSERT_EQ(session.frame(2.0).method, Method::Ipbr);
}

} // namespace

TEST(CostAwareEstimator, MovingFramesKeepTheStochasticEstimatorAStillViewTakesTheExactExpectedOne) {
  TimedSession session(0.010, 0.001, 0.002);
  moveUntilIpbr(session);
  const AdaptiveFrameStats moving = session.frame(2.1);
  EXPECT_EQ(moving.estimator.estimator, IpbrEstimator::Stochastic);
  EXPECT_EQ(moving.estimator.reason, EstimatorReason::Moving);
  EXPECT_FALSE(moving.refined);
  // The camera held: the expected estimator, not measured yet, and its one ensemble is final
  // although the target counts 8 ensembles (every ensemble would be the same image).
  const AdaptiveFrameStats still = session.stillFrame(2.2);
  EXPECT_EQ(still.estimator.estimator, IpbrEstimator::Expected);
  EXPECT_EQ(still.estimator.reason, EstimatorReason::ExpectedNotMeasured);
  EXPECT_EQ(still.ensemblesThisFrame, 1);
  EXPECT_TRUE(still.refined);
  EXPECT_EQ(session.backend->estimators_.back(), IpbrEstimator::Expected);
  EXPECT_TRUE(session.stillFrame(2.3).unchanged) << "refined: nothing more to render";
}

TEST(CostAwareEstimator, TheMeasuredTimesDecideBetweenTheEstimators) {
  // Stochastic 1 ms an ensemble (8 to the target: 8 ms); the expected frame 2 ms: it is sooner.
  {
    TimedSession session(0.010, 0.001, 0.002);
    moveUntilIpbr(session);
    AdaptiveFrameStats still;
    for (int view = 0; view < 6; ++view) {
      session.frame(3.0 + view);
      still = session.stillFrame(3.5 + view);
    }
    EXPECT_EQ(still.estimator.estimator, IpbrEstimator::Expected);
    EXPECT_EQ(still.estimator.reason, EstimatorReason::ExpectedSooner);
    ASSERT_TRUE(still.choice.predicted.ipbr);
    EXPECT_NEAR(*still.choice.predicted.ipbr, 0.002, 1e-12) << "I-PBR's time is its still estimator's";
  }
  // The expected frame 50 ms: once measured, the stochastic estimator's 8 ms win.
  {
    TimedSession session(0.010, 0.001, 0.050);
    moveUntilIpbr(session);
    AdaptiveFrameStats still;
    for (int view = 0; view < 6; ++view) {
      session.frame(3.0 + view);
      still = session.stillFrame(3.5 + view);
    }
    EXPECT_EQ(still.estimator.estimator, IpbrEstimator::Stochastic);
    EXPECT_EQ(still.estimator.reason, EstimatorReason::StochasticSooner);
    ASSERT_TRUE(still.choice.predicted.ipbr);
    EXPECT_NEAR(*still.choice.predicted.ipbr, TimedSession::kEnsembles * 0.001, 1e-12);
  }
}

TEST(CostAwareEstimator, SemiTransparentSurfacesKeepTheStochasticEstimatorOpaqueOnesAllowTheExpectedOne) {
  {
    TimedSession session(0.010, 0.001, 0.002);
    session.request.meshes = {square(1.0f), square(0.4f)};
    moveUntilIpbr(session);
    session.frame(2.1);
    const AdaptiveFrameStats still = session.stillFrame(2.2);
    EXPECT_EQ(still.estimator.estimator, IpbrEstimator::Stochastic);
    EXPECT_EQ(still.estimator.reason, EstimatorReason::SurfacesNotExact);
    EXPECT_FALSE(still.refined) << "the stochastic refinement goes on to its 8 ensembles";
  }
  {
    TimedSession session(0.010, 0.001, 0.002);
    session.request.meshes = {square(1.0f)};
    moveUntilIpbr(session);
    session.frame(2.1);
    const AdaptiveFrameStats still = session.stillFrame(2.2);
    EXPECT_EQ(still.estimator.estimator, IpbrEstimator::Expected);
    EXPECT_TRUE(still.refined) << "opaque surfaces are drawn the same in every ensemble: exact";
  }
}

TEST(CostAwareEstimator, AForcedModeOrAnAskedEstimatorIsKept) {
  TimedSession session(0.010, 0.001, 0.002);
  session.request.mode = ModeRequest::Ipbr;
  for (int i = 0; i < 5; ++i) session.frame(0.1 * i);
  AdaptiveFrameStats still = session.stillFrame(1.0);
  EXPECT_EQ(still.estimator.estimator, IpbrEstimator::Stochastic);
  EXPECT_EQ(still.estimator.reason, EstimatorReason::Requested);
  session.request.mode = ModeRequest::Auto;
  session.request.render.estimator = IpbrEstimator::Expected;
  still = session.stillFrame(1.1);
  EXPECT_EQ(still.estimator.estimator, IpbrEstimator::Expected);
  EXPECT_EQ(still.estimator.reason, EstimatorReason::Requested);
}

TEST(CostAwareController, WithTheServersDefaultsOpbrHasNoPredictionAndThePapersRuleDecides) {
  // Lr 2 and a target of 256 ensembles: O-PBR stops at 2 sets, short of the target.
  TimedSession session(0.001, 0.010);
  session.request.render.ensembles = 2;
  AdaptiveFrameStats stats;
  for (int i = 0; i < 40; ++i) stats = session.frame(0.1 * i);
  EXPECT_FALSE(stats.choice.predicted.opbr);
  EXPECT_EQ(stats.method, Method::Ipbr) << "although its ensembles cost 10x O-PBR's sets";
  EXPECT_EQ(stats.choice.reason, SwitchReason::Fits);
}
