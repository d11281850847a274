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
  MethodCostModel model;
  for (int i = 0; i < 3; ++i) model.recordFrame(Method::Opbr, 8, 8, 2, 0.002);
  EXPECT_FALSE(model.predictSeconds(Method::Opbr, 8, 8, QualityTarget{256, 0.0, 4096}, 16));
  EXPECT_DOUBLE_EQ(*model.predictSeconds(Method::Opbr, 8, 8, QualityTarget{16, 0.0, 4096}, 16), 16 * 0.001);
}

TEST(MethodCostModel, RememberedSizesAreBounded) {
  CostModelSettings settings;
  settings.minFrames = 1;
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

TEST(MethodCostModel, BadSettingsAreRequestErrors) {
  CostModelSettings s;
  s.minFrames = 0;
  EXPECT_THROW(MethodCostModel{s}, RequestError);
  s = {};
  s.weight = 0.0;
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
  TimedBackend(double& clock, double opbrSeconds, double ipbrSeconds, std::int64_t streamingFrames)
      : clock_(clock), opbr_(opbrSeconds), ipbr_(ipbrSeconds), streaming_(streamingFrames) {}
  Backend backend() const override { return Backend::Cpu; }
  GpuMemoryAccount& account() override { return account_; }
  std::int64_t deviceFreeBytes() const override { return -1; }
  ParticleGenerator automaticGenerator() const override { return ParticleGenerator::Cpu; }
  std::int64_t maxParticlesPerSet() const override { return std::int64_t{1} << 20; }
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
    clock_ += batch.count * (batch.method == Method::Opbr ? opbr_ : ipbr_);
    width_ = batch.settings.base.width;
    height_ = batch.settings.base.height;
  }
  int accumulatedEnsembles() const override { return count_; }
  Image resolve() override { return Image(width_, height_); }

private:
  double& clock_;
  double opbr_, ipbr_;
  std::int64_t streaming_;
  GpuMemoryAccount account_{"timed", std::int64_t{1} << 30};
  int count_ = 0, width_ = 1, height_ = 1;
};

struct TimedSession {
  static constexpr int kEnsembles = 8; // the count target, and Lr: both methods can reach it

  TimedSession(double opbrSeconds, double ipbrSeconds) {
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
    renderer = std::make_unique<AdaptiveRenderer>(std::make_unique<TimedBackend>(clock, opbrSeconds, ipbrSeconds, 4),
                                                  *cache, settings);
    request.layers.push_back({0, TransferFunction({{0.0, {1.0, 1.0, 1.0}}}, {{0.0, 0.2}}, 1.0)});
    request.render.base.width = request.render.base.height = 16;
    request.render.ensembles = kEnsembles;
    request.camera.eye = {8.0, 8.0, 60.0};
    request.camera.target = {8.0, 8.0, 8.0};
  }

  /// One moving frame (the camera nudged, so every frame restarts and is measured) at `now`.
  AdaptiveFrameStats frame(double now) {
    request.camera.eye.x += 0.01;
    AdaptiveFrameStats stats;
    renderer->frame(request, now, &stats);
    return stats;
  }

  double clock = 0.0;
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
