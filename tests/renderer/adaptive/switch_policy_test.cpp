#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/errors.hpp"

#include <gtest/gtest.h>

#include <random>

using namespace apbr::renderer;

namespace {

SwitchPolicySettings noDwell(double margin) {
  SwitchPolicySettings s;
  s.margin = margin;
  s.minDwellSeconds = 0.0;
  s.minDwellFrames = 0;
  return s;
}

constexpr std::int64_t kGpu = 1000;

} // namespace

TEST(SwitchPolicy, MarginZeroIsThePaperRule) {
  SwitchPolicy policy(noDwell(0.0));
  SwitchDecision d = policy.update(kGpu, kGpu, 0.0);
  EXPECT_FALSE(d.prepare) << "S_D = S_GPU does not fit";
  d = policy.update(kGpu - 1, kGpu, 1.0);
  ASSERT_TRUE(d.prepare);
  EXPECT_EQ(*d.prepare, GpuMethod::Ipbr);
  EXPECT_TRUE(d.requested);
  EXPECT_EQ(d.render, GpuMethod::Opbr);
  ASSERT_TRUE(policy.reportReady(GpuMethod::Ipbr, 1.5));
  EXPECT_EQ(policy.current(), GpuMethod::Ipbr);
  d = policy.update(kGpu - 1, kGpu, 2.0);
  EXPECT_FALSE(d.prepare);
  d = policy.update(kGpu, kGpu, 3.0);
  ASSERT_TRUE(d.prepare);
  EXPECT_EQ(*d.prepare, GpuMethod::Opbr);
  EXPECT_EQ(policy.history().back().reason, SwitchReason::DoesNotFit);
}

TEST(SwitchPolicy, EntersBelowTheMarginAndLeavesOnlyAtSGpu) {
  SwitchPolicy policy(noDwell(0.2)); // enter below 800, leave at 1000
  EXPECT_FALSE(policy.update(800, kGpu, 0.0).prepare);
  EXPECT_FALSE(policy.update(900, kGpu, 1.0).prepare);
  ASSERT_TRUE(policy.update(799, kGpu, 2.0).prepare);
  EXPECT_EQ(policy.history().back().reason, SwitchReason::Fits);
  ASSERT_TRUE(policy.reportReady(GpuMethod::Ipbr, 2.0));
  EXPECT_FALSE(policy.update(999, kGpu, 3.0).prepare) << "inside the band: stay";
  const SwitchDecision d = policy.update(1000, kGpu, 4.0);
  ASSERT_TRUE(d.prepare);
  EXPECT_EQ(*d.prepare, GpuMethod::Opbr);
}

TEST(SwitchPolicy, NoFlipWhileSdJittersInsideTheBand) {
  SwitchPolicy policy(noDwell(0.1)); // band [900, 1000)
  ASSERT_TRUE(policy.update(850, kGpu, 0.0).prepare);
  ASSERT_TRUE(policy.reportReady(GpuMethod::Ipbr, 0.0));
  std::mt19937 rng(3);
  std::uniform_int_distribution<std::int64_t> jitter(850, 999); // below and inside the band
  for (int frame = 1; frame <= 1000; ++frame) {
    const SwitchDecision d = policy.update(jitter(rng), kGpu, frame * 0.016);
    ASSERT_FALSE(d.prepare) << "frame " << frame;
    ASSERT_EQ(d.render, GpuMethod::Ipbr);
  }
  EXPECT_EQ(policy.switchCount(), 1);
}

TEST(SwitchPolicy, NoRequestBeforeTheDwellInSecondsHasPassed) {
  SwitchPolicySettings s = noDwell(0.1);
  s.minDwellSeconds = 2.0;
  SwitchPolicy policy(s);
  EXPECT_TRUE(policy.update(100, kGpu, 0.0).requested) << "no dwell before the first switch";
  ASSERT_TRUE(policy.reportReady(GpuMethod::Ipbr, 1.0));
  for (double t = 1.0; t < 3.0; t += 0.25) EXPECT_FALSE(policy.update(2 * kGpu, kGpu, t).prepare) << "at " << t;
  const SwitchDecision d = policy.update(2 * kGpu, kGpu, 3.0);
  EXPECT_TRUE(d.requested);
  EXPECT_EQ(*d.prepare, GpuMethod::Opbr);
}

TEST(SwitchPolicy, NoRequestBeforeTheDwellInFramesHasPassed) {
  SwitchPolicySettings s = noDwell(0.1);
  s.minDwellFrames = 3;
  SwitchPolicy policy(s);
  ASSERT_TRUE(policy.update(100, kGpu, 0.0).requested);
  ASSERT_TRUE(policy.reportReady(GpuMethod::Ipbr, 0.0));
  EXPECT_FALSE(policy.update(2 * kGpu, kGpu, 10.0).prepare);
  EXPECT_FALSE(policy.update(2 * kGpu, kGpu, 20.0).prepare);
  EXPECT_TRUE(policy.update(2 * kGpu, kGpu, 30.0).requested) << "the third frame after the switch";
}

TEST(SwitchPolicy, FramesKeepTheCurrentMethodUntilTheOtherIsReady) {
  SwitchPolicy policy(noDwell(0.1));
  SwitchDecision d = policy.update(100, kGpu, 0.0);
  EXPECT_TRUE(d.requested);
  for (double t = 0.1; t < 1.0; t += 0.1) {
    d = policy.update(100, kGpu, t);
    EXPECT_EQ(d.render, GpuMethod::Opbr);
    EXPECT_EQ(d.prepare, GpuMethod::Ipbr);
    EXPECT_FALSE(d.requested) << "one request, not one per frame";
  }
  EXPECT_FALSE(policy.reportReady(GpuMethod::Opbr, 1.0)) << "not what was asked for";
  EXPECT_TRUE(policy.reportReady(GpuMethod::Ipbr, 1.0));
  EXPECT_EQ(policy.update(100, kGpu, 1.1).render, GpuMethod::Ipbr);
}

TEST(SwitchPolicy, EverySwitchIsRecordedWithItsLatency) {
  SwitchPolicy policy(noDwell(0.1));
  policy.update(100, kGpu, 1.0);
  policy.update(100, kGpu, 2.0);
  ASSERT_TRUE(policy.reportReady(GpuMethod::Ipbr, 3.25));
  policy.update(5000, kGpu, 4.0);
  ASSERT_TRUE(policy.reportReady(GpuMethod::Opbr, 4.0)); // particles still resident: immediate
  ASSERT_EQ(policy.history().size(), 2u);
  const SwitchRecord& in = policy.history()[0];
  EXPECT_EQ(in.from, GpuMethod::Opbr);
  EXPECT_EQ(in.to, GpuMethod::Ipbr);
  EXPECT_EQ(in.reason, SwitchReason::Fits);
  EXPECT_EQ(in.outcome, SwitchOutcome::Completed);
  EXPECT_EQ(in.requestedAt, 1.0);
  EXPECT_EQ(in.endedAt, 3.25);
  EXPECT_EQ(in.latency(), 2.25);
  const SwitchRecord& out = policy.history()[1];
  EXPECT_EQ(out.reason, SwitchReason::DoesNotFit);
  EXPECT_EQ(out.latency(), 0.0);
  EXPECT_EQ(policy.switchCount(), 2);
  EXPECT_STREQ(switchReasonName(out.reason), "does_not_fit");
  EXPECT_STREQ(switchOutcomeName(out.outcome), "completed");
}

TEST(SwitchPolicy, APendingRequestIsCancelledWhenSdNoLongerFits) {
  SwitchPolicy policy(noDwell(0.1));
  policy.update(100, kGpu, 0.0);
  EXPECT_FALSE(policy.update(950, kGpu, 1.0).cancelled) << "inside the band the request stands";
  const SwitchDecision d = policy.update(1000, kGpu, 2.0);
  EXPECT_TRUE(d.cancelled);
  EXPECT_FALSE(d.prepare);
  EXPECT_EQ(policy.history().back().outcome, SwitchOutcome::Cancelled);
  EXPECT_FALSE(policy.reportReady(GpuMethod::Ipbr, 3.0)) << "a late report for a cancelled request is stale";
  EXPECT_EQ(policy.current(), GpuMethod::Opbr);
  EXPECT_EQ(policy.switchCount(), 0);
}

TEST(SwitchPolicy, ForcedModesOverrideTheRuleAndTheDwell) {
  SwitchPolicySettings s = noDwell(0.1);
  s.minDwellSeconds = 100.0;
  SwitchPolicy policy(s);
  policy.setMode(ModeRequest::Ipbr);
  SwitchDecision d = policy.update(5000, kGpu, 0.0);
  ASSERT_TRUE(d.requested) << "forced I-PBR even though it does not fit";
  EXPECT_EQ(policy.history().back().reason, SwitchReason::Forced);
  ASSERT_TRUE(policy.reportReady(GpuMethod::Ipbr, 0.5));
  policy.setMode(ModeRequest::Opbr);
  d = policy.update(10, kGpu, 1.0);
  ASSERT_TRUE(d.requested) << "forced O-PBR at once, dwell or not";
  EXPECT_EQ(*d.prepare, GpuMethod::Opbr);
  policy.setMode(ModeRequest::Ipbr);
  d = policy.update(10, kGpu, 1.5);
  EXPECT_TRUE(d.cancelled) << "forcing the other method cancels the pending one";
  EXPECT_FALSE(d.prepare);
  policy.setMode(ModeRequest::Auto);
  d = policy.update(5000, kGpu, 2.0);
  EXPECT_FALSE(d.prepare) << "back in auto the dwell applies again";
  EXPECT_EQ(d.render, GpuMethod::Ipbr);
}

TEST(SwitchPolicy, AFailedPreparationBacksOff) {
  SwitchPolicySettings s = noDwell(0.1);
  s.minDwellSeconds = 1.0;
  SwitchPolicy policy(s);
  policy.setMode(ModeRequest::Ipbr);
  ASSERT_TRUE(policy.update(5000, kGpu, 0.0).requested);
  EXPECT_FALSE(policy.reportFailed(GpuMethod::Opbr, 0.2));
  ASSERT_TRUE(policy.reportFailed(GpuMethod::Ipbr, 0.2)); // e.g. GpuBudgetExceeded
  EXPECT_EQ(policy.history().back().outcome, SwitchOutcome::Failed);
  EXPECT_EQ(policy.current(), GpuMethod::Opbr);
  EXPECT_FALSE(policy.update(5000, kGpu, 0.5).prepare) << "no retry every frame, even forced";
  EXPECT_TRUE(policy.update(5000, kGpu, 1.2).requested) << "retried after the dwell";
}

TEST(SwitchPolicy, HistoryIsBoundedButSwitchesAreCounted) {
  SwitchPolicySettings s = noDwell(0.0);
  s.historyLimit = 3;
  SwitchPolicy policy(s);
  for (int i = 0; i < 10; ++i) {
    const double t = i;
    policy.update(i % 2 == 0 ? 0 : 2 * kGpu, kGpu, t);
    ASSERT_TRUE(policy.reportReady(i % 2 == 0 ? GpuMethod::Ipbr : GpuMethod::Opbr, t + 0.5));
  }
  EXPECT_EQ(policy.history().size(), 3u);
  EXPECT_EQ(policy.switchCount(), 10);
  EXPECT_EQ(policy.history().back().requestedAt, 9.0);
}

TEST(SwitchPolicy, TimeGoingBackIsADefect) {
  SwitchPolicy policy(noDwell(0.1));
  policy.update(0, kGpu, 5.0);
  EXPECT_THROW(policy.update(0, kGpu, 4.0), InvariantError);
  EXPECT_THROW(policy.update(-1, kGpu, 6.0), InvariantError);
}

TEST(SwitchPolicy, BadSettingsAreRequestErrors) {
  SwitchPolicySettings s;
  s.margin = 1.0;
  EXPECT_THROW(SwitchPolicy{s}, RequestError);
  s = {};
  s.minDwellSeconds = -1.0;
  EXPECT_THROW(SwitchPolicy{s}, RequestError);
  s = {};
  s.historyLimit = 0;
  EXPECT_THROW(SwitchPolicy{s}, RequestError);
}
