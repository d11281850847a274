#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/errors.hpp"

#include <gtest/gtest.h>

#include <random>
#include <set>
#include <vector>

using namespace apbr::renderer;

namespace {

PlaybackSettings at10(bool loop, int prefetch = 2) {
  PlaybackSettings s;
  s.stepsPerSecond = 10.0;
  s.loop = loop;
  s.prefetchSteps = prefetch;
  return s;
}

const auto allReady = [](std::int64_t) { return true; };
const auto noneReady = [](std::int64_t) { return false; };

} // namespace

TEST(PlaybackClock, WithEveryStepReadyItShowsTheDueStepAtTheRate) {
  PlaybackClock clock(20, 3, at10(false));
  PlaybackFrame f = clock.advance(0.0, allReady);
  EXPECT_EQ(f.dueStep, 3);
  EXPECT_EQ(f.shownStep, 3);
  EXPECT_TRUE(f.fresh);
  f = clock.advance(0.05, allReady);
  EXPECT_EQ(f.shownStep, 3);
  EXPECT_FALSE(f.fresh) << "same step: nothing new to send";
  f = clock.advance(0.35, allReady);
  EXPECT_EQ(f.dueStep, 6);
  EXPECT_EQ(f.shownStep, 6);
  EXPECT_EQ(f.skippedSteps, 2) << "steps 4 and 5 fell between two frames";
  EXPECT_FALSE(f.behind);
  EXPECT_TRUE(f.prefetch.empty()) << "everything ahead is ready";
}

TEST(PlaybackClock, LoopingWrapsAndNotLoopingStopsAtTheLastStep) {
  PlaybackClock looping(5, 0, at10(true));
  EXPECT_EQ(looping.advance(0.75, allReady).dueStep, 2); // position 7
  PlaybackClock once(5, 2, at10(false));
  PlaybackFrame f = once.advance(0.25, allReady);
  EXPECT_EQ(f.dueStep, 4);
  EXPECT_FALSE(f.finished) << "step 4 is still in its display period";
  f = once.advance(0.3, allReady);
  EXPECT_EQ(f.dueStep, 4);
  EXPECT_TRUE(f.finished);
  EXPECT_TRUE(f.prefetch.empty());
}

TEST(PlaybackClock, NeverWaitsForAStepThatIsNotReady) {
  PlaybackClock clock(10, 0, at10(true));
  const PlaybackFrame f = clock.advance(0.0, noneReady);
  EXPECT_EQ(f.shownStep, -1) << "nothing ready yet: nothing to show, but no wait";
  EXPECT_TRUE(f.behind);
  EXPECT_FALSE(f.fresh);
  EXPECT_EQ(f.prefetch, (std::vector<std::int64_t>{0, 1}));
}

TEST(PlaybackClock, WhenGenerationFallsBehindStepsAreSkippedAndCounted) {
  PlaybackClock clock(100, 0, at10(false));
  const auto evenReady = [](std::int64_t s) { return s % 2 == 0; };
  std::vector<std::int64_t> shown;
  for (int frame = 0; frame < 10; ++frame) shown.push_back(clock.advance(frame * 0.1, evenReady).shownStep);
  EXPECT_EQ(shown, (std::vector<std::int64_t>{0, 0, 2, 2, 4, 4, 6, 6, 8, 8}));
  EXPECT_EQ(clock.skippedSteps(), 4) << "1, 3, 5, 7; 9 is due but not yet passed";
  EXPECT_EQ(clock.shownSteps(), 5);
}

TEST(PlaybackClock, ShowsTheNewestReadyStepSinceTheLastOneShown) {
  PlaybackClock clock(50, 0, at10(false));
  std::set<std::int64_t> ready{0, 1, 2, 3};
  const auto isReady = [&](std::int64_t s) { return ready.count(s) > 0; };
  EXPECT_EQ(clock.advance(0.3, isReady).shownStep, 3);
  ready = {5, 6};
  PlaybackFrame f = clock.advance(0.7, isReady); // due 7, not ready
  EXPECT_TRUE(f.behind);
  EXPECT_EQ(f.shownStep, 6) << "late but forward";
  EXPECT_EQ(f.skippedSteps, 3 + 2) << "0-2 before the first frame, then 4 and 5";
  ready = {2, 3};
  f = clock.advance(0.8, isReady);
  EXPECT_EQ(f.shownStep, 6) << "never back to an older step";
  EXPECT_FALSE(f.fresh);
}

TEST(PlaybackClock, TheSearchForAReadyStepIsBoundedByTheStepCount) {
  PlaybackClock clock(8, 0, at10(true));
  int calls = 0;
  const auto counting = [&](std::int64_t s) {
    ++calls;
    return s == 3;
  };
  const PlaybackFrame f = clock.advance(1000.0, counting); // position 10000, step 0
  EXPECT_EQ(f.shownStep, 3);
  EXPECT_LE(calls, 8 + 1 + 2) << "at most one look per step, the due step and the prefetch window";
  EXPECT_EQ(f.skippedSteps, 9995) << "positions 0 .. 9994 passed unseen (9995 is step 3)";
}

TEST(PlaybackClock, ThePrefetchListIsBoundedAndHoldsOnlyStepsToPrepare) {
  std::mt19937 rng(5);
  for (int bound : {0, 1, 2, 5}) {
    PlaybackClock clock(30, 0, at10(true, bound));
    std::bernoulli_distribution coin(0.5);
    for (int frame = 0; frame < 200; ++frame) {
      std::vector<bool> ready(30);
      for (std::size_t s = 0; s < ready.size(); ++s) ready[s] = coin(rng);
      const auto isReady = [&](std::int64_t s) { return ready[static_cast<std::size_t>(s)]; };
      const PlaybackFrame f = clock.advance(frame * 0.07, isReady);
      ASSERT_LE(f.prefetch.size(), static_cast<std::size_t>(bound));
      for (std::size_t i = 0; i < f.prefetch.size(); ++i) {
        const std::int64_t s = f.prefetch[i];
        ASSERT_FALSE(isReady(s));
        ASSERT_LT((s - f.dueStep + 30) % 30, bound) << "within the next `bound` steps";
        if (i > 0) {
          ASSERT_GT((s - f.dueStep + 30) % 30, (f.prefetch[i - 1] - f.dueStep + 30) % 30) << "soonest first";
        }
      }
    }
  }
  EXPECT_EQ(PlaybackSettings{}.prefetchSteps, 2);
}

TEST(PlaybackClock, APrepareTimeMovesThePrefetchWindowToStepsThatCanBeOnTime) {
  PlaybackClock clock(100, 0, at10(false));
  const PlaybackFrame f = clock.advance(1.0, noneReady, 0.35); // due 10; ready at 1.35 at best
  EXPECT_EQ(f.dueStep, 10);
  EXPECT_EQ(f.prefetch, (std::vector<std::int64_t>{13, 14}));
}

TEST(PlaybackClock, BadInputsAreRejected) {
  PlaybackSettings s;
  s.stepsPerSecond = 0.0;
  EXPECT_THROW(PlaybackClock(5, 0, s), RequestError);
  s = {};
  s.prefetchSteps = PlaybackSettings::kMaxPrefetch + 1;
  EXPECT_THROW(PlaybackClock(5, 0, s), RequestError);
  EXPECT_THROW(PlaybackClock(5, 5), RequestError);
  EXPECT_THROW(PlaybackClock(0, 0), RequestError);
  PlaybackClock clock(5, 0);
  clock.advance(1.0, allReady);
  EXPECT_THROW(clock.advance(0.5, allReady), InvariantError) << "time must not go back";
}
