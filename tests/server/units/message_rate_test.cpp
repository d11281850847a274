// The message rate limit (server/src/message_rate.hpp, protocol README 8): acks have a window of
// their own, so a client acking every frame is never limited for it; everything else, malformed
// text included, counts as a message.
#include "message_rate.hpp"

#include <gtest/gtest.h>

#include <string>

namespace apbr::server::test {
namespace {

using Kind = MessageRate::Kind;
using namespace std::chrono_literals;

TEST(MessageRate, OnlyAValidAckIsAnAck) {
  const protocol::Limits limits;
  EXPECT_EQ(MessageRate::kindOf(R"({"type":"ack","frame":17})", limits), Kind::Ack);
  EXPECT_EQ(MessageRate::kindOf(R"({"type": "ack", "id": "a", "frame": 1})", limits), Kind::Ack);
  EXPECT_EQ(MessageRate::kindOf(R"({"type":"ping"})", limits), Kind::Message);
  EXPECT_EQ(MessageRate::kindOf(R"({"type":"ack","frame":0})", limits), Kind::Message) << "out of range";
  EXPECT_EQ(MessageRate::kindOf(R"({"type":"ack","frame":1,"extra":1})", limits), Kind::Message);
  EXPECT_EQ(MessageRate::kindOf(R"({"type":"ack")", limits), Kind::Message) << "not JSON";
  EXPECT_EQ(MessageRate::kindOf("\xff", limits), Kind::Message);
  const std::string padded = R"({"type":"ack","frame":1)" + std::string(MessageRate::kMaxAckBytes, ' ') + "}";
  EXPECT_EQ(MessageRate::kindOf(padded, limits), Kind::Message) << "over kMaxAckBytes";
}

TEST(MessageRate, AnAckWithTheLongestIdTheLimitsAllowFitsTheAckBound) {
  protocol::Limits limits;
  std::string id;
  for (std::int64_t i = 0; i < limits.maxStringLength; ++i) id += "\\ud83d\\ude00"; // one code point, 12 bytes
  const std::string ack = R"({"type":"ack","id":")" + id + R"(","frame":9007199254740991})";
  ASSERT_LE(ack.size(), MessageRate::kMaxAckBytes);
  EXPECT_EQ(MessageRate::kindOf(ack, limits), Kind::Ack);
}

TEST(MessageRate, AcksDoNotCountTowardTheMessageLimitAndHaveTheirOwn) {
  MessageRate rate(3);
  const auto t0 = MessageRate::Clock::time_point{} + 100s;
  for (int i = 0; i < 3; ++i) EXPECT_TRUE(rate.admit(Kind::Message, t0));
  EXPECT_FALSE(rate.admit(Kind::Message, t0)) << "the fourth message in the second";
  for (int i = 0; i < 3; ++i) EXPECT_TRUE(rate.admit(Kind::Ack, t0)) << "acks, with the messages' window full";
  EXPECT_FALSE(rate.admit(Kind::Ack, t0)) << "the fourth ack in the second";
  // A second later both windows have room again.
  EXPECT_TRUE(rate.admit(Kind::Message, t0 + 1s));
  EXPECT_TRUE(rate.admit(Kind::Ack, t0 + 1s));
}

TEST(MessageRate, ARefusedMessageIsNotCountedAndTheErrorIsDueOnceASecond) {
  MessageRate rate(1);
  const auto t0 = MessageRate::Clock::time_point{} + 100s;
  EXPECT_TRUE(rate.admit(Kind::Message, t0));
  for (int i = 0; i < 5; ++i) EXPECT_FALSE(rate.admit(Kind::Message, t0 + 500ms));
  EXPECT_TRUE(rate.admit(Kind::Message, t0 + 1s)) << "the refused ones left nothing in the window";
  EXPECT_TRUE(rate.errorDue(t0));
  EXPECT_FALSE(rate.errorDue(t0 + 999ms));
  EXPECT_TRUE(rate.errorDue(t0 + 1s));
}

} // namespace
} // namespace apbr::server::test
