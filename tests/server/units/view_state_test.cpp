// The view state's one transition function and what the controller reads of it.
#include "view_state.hpp"

#include <gtest/gtest.h>

namespace apbr::server {
namespace {

using P = ViewPhase;
using E = ViewEvent;

TEST(ViewState, EveryTransitionOfTheTable) {
  struct Row {
    P from;
    E event;
    P to;
  };
  const Row rows[] = {
      {P::Changed, E::Change, P::Changed},        {P::Moving, E::Change, P::Changed},
      {P::Refining, E::Change, P::Changed},       {P::Still, E::Change, P::Changed},
      {P::Changed, E::Submit, P::Moving},         {P::Moving, E::Submit, P::Moving},
      {P::Refining, E::Submit, P::Refining},      {P::Still, E::Submit, P::Still},
      {P::Changed, E::Fail, P::Changed},          {P::Moving, E::Fail, P::Moving},
      {P::Refining, E::Fail, P::Moving},          {P::Still, E::Fail, P::Still},
      {P::Changed, E::BelowTarget, P::Changed},   {P::Moving, E::BelowTarget, P::Refining},
      {P::Refining, E::BelowTarget, P::Refining}, {P::Still, E::BelowTarget, P::Refining},
      {P::Changed, E::TargetReached, P::Changed}, {P::Moving, E::TargetReached, P::Still},
      {P::Refining, E::TargetReached, P::Still},  {P::Still, E::TargetReached, P::Still},
  };
  for (const auto& row : rows)
    EXPECT_EQ(nextPhase(row.from, row.event), row.to) << "from " << int(row.from) << " on " << int(row.event);
}

TEST(ViewState, ChangeCountsTheViewAndSaysWhenItReplacedAnUnrenderedOne) {
  ViewState view;
  const auto now = std::chrono::steady_clock::now();
  EXPECT_FALSE(view.change(std::int64_t{1}, now));
  EXPECT_EQ(view.serial, 1u);
  EXPECT_TRUE(view.change(std::int64_t{2}, now)); // the first was never submitted
  EXPECT_EQ(view.serial, 2u);
  EXPECT_EQ(view.requestId, protocol::RequestId(std::int64_t{2}));
  view.on(ViewEvent::Submit);
  EXPECT_FALSE(view.change(std::int64_t{3}, now));
}

TEST(ViewState, NextFrameFollowsThePhaseUnlessPlaying) {
  ViewState view;
  EXPECT_FALSE(view.nextFrame(false));
  EXPECT_EQ(view.nextFrame(true), FrameKind::Playing);
  view.phase = ViewPhase::Changed;
  EXPECT_EQ(view.nextFrame(false), FrameKind::Moving);
  view.phase = ViewPhase::Refining;
  EXPECT_EQ(view.nextFrame(false), FrameKind::Still);
  view.phase = ViewPhase::Still;
  EXPECT_FALSE(view.nextFrame(false));
}

TEST(ViewState, SettledOnlyWithNothingRenderingAndNothingOwed) {
  ViewState view;
  EXPECT_TRUE(view.settled());
  view.phase = ViewPhase::Still;
  EXPECT_TRUE(view.settled());
  view.inFlight = InFlight{};
  EXPECT_FALSE(view.settled());
  view.inFlight.reset();
  view.phase = ViewPhase::Refining;
  EXPECT_FALSE(view.settled());
  view.phase = ViewPhase::Changed;
  EXPECT_FALSE(view.settled());
}

} // namespace
} // namespace apbr::server
