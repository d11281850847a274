#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/errors.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <random>
#include <vector>

using namespace apbr::renderer;

namespace {

RefinementView viewAt(double x) {
  RefinementView v;
  v.camera.eye = {x, 0.0, 5.0};
  v.width = 64;
  v.height = 48;
  return v;
}

RefinementSettings rampTo(int target) {
  RefinementSettings s;
  s.movingEnsembles = 2;
  s.stillEnsemblesPerFrame = 16;
  s.targetEnsembles = target;
  return s;
}

} // namespace

TEST(ProgressiveRefinement, AMovingViewRendersFewEnsemblesAndRestartsEveryFrame) {
  ProgressiveRefinement refinement(rampTo(100));
  for (int frame = 0; frame < 10; ++frame) {
    const RefinementStep step = refinement.plan(viewAt(frame));
    EXPECT_TRUE(step.restart);
    EXPECT_EQ(step.ensembles, 2);
    EXPECT_EQ(step.accumulated, 2);
    EXPECT_FALSE(step.done);
  }
}

TEST(ProgressiveRefinement, AStillViewRampsUpToTheTargetThenStops) {
  ProgressiveRefinement refinement(rampTo(100));
  const std::vector<int> expected{2, 4, 8, 16, 16, 16, 16, 16, 6}; // 100 in all, the last clipped
  int total = 0;
  for (std::size_t i = 0; i < expected.size(); ++i) {
    const RefinementStep step = refinement.plan(viewAt(0));
    total += step.ensembles;
    EXPECT_EQ(step.ensembles, expected[i]) << "frame " << i;
    EXPECT_EQ(step.restart, i == 0);
    EXPECT_EQ(step.accumulated, total);
    EXPECT_EQ(step.done, i + 1 == expected.size()) << "the last refined frame says it is final";
  }
  EXPECT_EQ(refinement.accumulated(), 100);
  EXPECT_TRUE(refinement.done());
}

TEST(ProgressiveRefinement, AnUnchangedViewCostsNothingOnceDone) {
  ProgressiveRefinement refinement(rampTo(8));
  while (!refinement.plan(viewAt(0)).done) {
  }
  for (int frame = 0; frame < 100; ++frame) {
    const RefinementStep step = refinement.plan(viewAt(0));
    ASSERT_EQ(step.ensembles, 0);
    ASSERT_TRUE(step.done);
    ASSERT_FALSE(step.restart);
  }
  EXPECT_EQ(refinement.accumulated(), 8);
}

TEST(ProgressiveRefinement, AnyChangeOfTheViewRestarts) {
  ProgressiveRefinement refinement(rampTo(8));
  const RefinementView base = viewAt(0);
  std::vector<RefinementView> changed(7, base);
  changed[0].camera.target.y = 1e-9;
  changed[1].camera.fovYDegrees = 31.0;
  changed[2].camera.projection = Projection::Orthographic;
  changed[3].width = 65;
  changed[4].step = 1;
  changed[5].method = GpuMethod::Opbr;
  changed[6].sceneRevision = 1; // a TF edit
  for (std::size_t i = 0; i < changed.size(); ++i) {
    while (!refinement.plan(base).done) {
    }
    const RefinementStep step = refinement.plan(changed[i]);
    EXPECT_TRUE(step.restart) << "change " << i;
    EXPECT_EQ(step.ensembles, 2);
  }
  refinement.plan(base);
  EXPECT_FALSE(refinement.plan(base).restart);
  refinement.restart();
  EXPECT_TRUE(refinement.plan(base).restart) << "restart() forces one";
}

TEST(ProgressiveRefinement, MaxEnsemblesBoundsARunWithoutTargets) {
  RefinementSettings s = rampTo(0);
  s.maxEnsembles = 50;
  ProgressiveRefinement refinement(s);
  int frames = 0;
  while (!refinement.plan(viewAt(0)).done) ++frames;
  EXPECT_EQ(refinement.accumulated(), 50);
  EXPECT_LT(frames, 10);
}

TEST(ProgressiveRefinement, AKnownVarianceStopsAtTheTargetRmse) {
  RefinementSettings s = rampTo(0);
  s.targetRmse = 0.02; // with variance 0.04 per ensemble: RMSE 0.2 / sqrt(N), so N >= 100
  ProgressiveRefinement refinement(s);
  RefinementStep step;
  do {
    step = refinement.plan(viewAt(0));
    refinement.reportVariance(0.04);
  } while (!step.done);
  EXPECT_EQ(refinement.accumulated(), 100) << "2, then the 98 the known variance says the target needs";
  EXPECT_NEAR(*refinement.estimatedRmse(), 0.2 / std::sqrt(100.0), 1e-15);
}

TEST(ProgressiveRefinement, WithoutAnRmseTargetTheRampDoubles) {
  ProgressiveRefinement refinement(rampTo(110));
  std::vector<int> added;
  RefinementStep step;
  do {
    step = refinement.plan(viewAt(0));
    added.push_back(step.ensembles);
  } while (!step.done);
  EXPECT_EQ(added, (std::vector<int>{2, 4, 8, 16, 16, 16, 16, 16, 16}));
}

TEST(ProgressiveRefinement, AStillHintRendersThePredictedEnsemblesAtTheRestart) {
  RefinementSettings s = rampTo(0);
  s.targetRmse = 0.02; // variance 0.04: N >= 100
  ProgressiveRefinement refinement(s);
  RefinementStep step = refinement.plan(viewAt(0), 100);
  EXPECT_TRUE(step.restart);
  EXPECT_EQ(step.ensembles, 96) << "all the hint's but the next frame's 4, which measure this view's error";
  refinement.reportVariance(0.04);
  step = refinement.plan(viewAt(0), 100);
  EXPECT_EQ(step.ensembles, 4);
  EXPECT_TRUE(step.done);
  // A hint short of what the view needs: its own estimate adds the rest in one more frame.
  ProgressiveRefinement shortHint(s);
  shortHint.plan(viewAt(0), 40);
  shortHint.reportVariance(0.04);
  step = shortHint.plan(viewAt(0), 40);
  EXPECT_EQ(step.ensembles, 100 - 36) << "the estimate's 100 less the 36 accumulated";
  EXPECT_TRUE(step.done);
}

TEST(ProgressiveRefinement, AnExactImageIsFinalWhateverTheTarget) {
  ProgressiveRefinement refinement(rampTo(256));
  RefinementStep step = refinement.plan(viewAt(0));
  EXPECT_FALSE(step.done);
  refinement.reportExact();
  EXPECT_TRUE(refinement.done());
  EXPECT_TRUE(refinement.plan(viewAt(0)).done);
  EXPECT_EQ(refinement.accumulated(), 2);
  step = refinement.plan(viewAt(1)); // another view: no longer exact until reported again
  EXPECT_TRUE(step.restart);
  EXPECT_FALSE(refinement.done());
}

// Simulated ensembles: every pixel of every ensemble is the true image plus independent noise
// of variance s2. The estimator sees only the mean squared difference of successive refined
// images. Each difference is a mean over P pixels of squared normals, so its relative standard
// deviation is sqrt(2 / P); averaging over frames only lowers it. The bound is 5 of those.
TEST(ProgressiveRefinement, TheRmseEstimateFromSuccessiveImagesIsUnbiased) {
  constexpr int kPixels = 20000;
  const double s2 = 0.09;
  RefinementSettings s = rampTo(400);
  ProgressiveRefinement refinement(s);
  std::mt19937_64 rng(11);
  std::normal_distribution<double> noise(0.0, std::sqrt(s2));
  std::vector<double> sum(kPixels, 0.0), previous(kPixels, 0.0);
  RefinementStep step;
  int frames = 0;
  do {
    step = refinement.plan(viewAt(0));
    for (int k = 0; k < step.ensembles; ++k)
      for (double& v : sum) v += 0.5 + noise(rng); // the true value 0.5 cancels in differences
    double d = 0.0;
    for (int p = 0; p < kPixels; ++p) {
      const double mean = sum[static_cast<std::size_t>(p)] / step.accumulated;
      d += (mean - previous[static_cast<std::size_t>(p)]) * (mean - previous[static_cast<std::size_t>(p)]);
      previous[static_cast<std::size_t>(p)] = mean;
    }
    if (!step.restart) refinement.reportDifference(d / kPixels);
    ++frames;
  } while (!step.done);
  ASSERT_TRUE(refinement.estimatedRmse());
  const double truth = std::sqrt(s2 / refinement.accumulated());
  const double relative = *refinement.estimatedRmse() / truth - 1.0;
  // RMSE = sqrt(variance): its relative error is half the variance estimate's.
  EXPECT_LT(std::abs(relative), 0.5 * 5.0 * std::sqrt(2.0 / kPixels)) << "after " << frames << " frames";
}

TEST(ProgressiveRefinement, ADifferenceNeedsTwoImagesOfTheSameView) {
  ProgressiveRefinement refinement(rampTo(100));
  refinement.plan(viewAt(0));
  EXPECT_THROW(refinement.reportDifference(0.1), InvariantError) << "after a restart there is no earlier image";
  refinement.plan(viewAt(0));
  EXPECT_NO_THROW(refinement.reportDifference(0.1));
  EXPECT_THROW(refinement.reportDifference(-1.0), InvariantError);
}

TEST(ProgressiveRefinement, BadSettingsAreRequestErrors) {
  RefinementSettings s;
  s.movingEnsembles = 0;
  EXPECT_THROW(ProgressiveRefinement{s}, RequestError);
  s = {};
  s.stillEnsemblesPerFrame = RefinementSettings::kMaxEnsemblesPerFrame + 1;
  EXPECT_THROW(ProgressiveRefinement{s}, RequestError);
  s = {};
  s.targetEnsembles = s.maxEnsembles + 1;
  EXPECT_THROW(ProgressiveRefinement{s}, RequestError);
  s = {};
  s.targetRmse = NAN;
  EXPECT_THROW(ProgressiveRefinement{s}, RequestError);
}
