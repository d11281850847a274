// The malformed-message generator of apbr-load: every kind is rejected with the code the
// generator expects, by the protocol parser or (for the server's own checks) by the same
// translation the server applies, and the answer carries the request id the generator predicts.
#include "apbr/client/malformed.hpp"

#include "apbr/protocol/json_codec.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/bridge/translate.hpp"

#include <gtest/gtest.h>

#include <set>

namespace apbr::client {
namespace {

MalformedContext context() {
  MalformedContext c;
  c.id = 4242;
  c.maxMessageBytes = 4096; // a server configured below the default: the limit is read, not assumed
  c.maxJsonDepth = 16;
  c.field = "density";
  c.lastFrame = 17;
  return c;
}

protocol::Limits limitsOf(const MalformedContext& c) {
  protocol::Limits limits;
  limits.maxMessageBytes = c.maxMessageBytes;
  limits.maxJsonDepth = c.maxJsonDepth;
  return limits;
}

TEST(Malformed, EveryKindHasItsOwnName) {
  std::set<std::string_view> names;
  for (const auto kind : allMalformedKinds()) EXPECT_TRUE(names.insert(malformedKindName(kind)).second);
  EXPECT_EQ(names.size(), allMalformedKinds().size());
  // The survivable kinds are every kind but the one the server closes the session for.
  EXPECT_EQ(survivableMalformedKinds().size() + 1, allMalformedKinds().size());
  for (const auto kind : survivableMalformedKinds()) EXPECT_NE(kind, MalformedKind::OverMaxBytes);
  EXPECT_EQ(names.count("unknown"), 0u);
}

TEST(Malformed, ParserKindsAreRejectedWithTheExpectedCodeAndId) {
  const auto c = context();
  int checked = 0;
  for (const auto kind : allMalformedKinds()) {
    const auto m = makeMalformed(kind, c);
    if (m.serverCheck) continue;
    SCOPED_TRACE(std::string(malformedKindName(kind)) + ": " + m.text.substr(0, 200));
    try {
      protocol::parseClientMessage(m.text, limitsOf(c));
      ADD_FAILURE() << "accepted";
    } catch (const protocol::ProtocolError& e) {
      EXPECT_EQ(protocol::wireName(e.code()), protocol::wireName(m.expected)) << e.what();
      EXPECT_EQ(e.requestId(), m.answerId) << e.what();
    }
    ++checked;
  }
  EXPECT_GE(checked, 12);
}

TEST(Malformed, ServerKindsPassTheParserWithTheirId) {
  const auto c = context();
  for (const auto kind : allMalformedKinds()) {
    const auto m = makeMalformed(kind, c);
    if (!m.serverCheck) continue;
    SCOPED_TRACE(std::string(malformedKindName(kind)) + ": " + m.text);
    const auto message = protocol::parseClientMessage(m.text, limitsOf(c));
    EXPECT_EQ(message.id, m.answerId);
    EXPECT_EQ(m.answerId, protocol::RequestId(c.id));
  }
}

// The server turns renderer::RequestError from the translation into bad_value (server.cpp
// handle()); these are the checks it runs for cameras and point TFs.
TEST(Malformed, ImpossibleCamerasFailTheServersTranslation) {
  const auto c = context();
  for (const auto kind : {MalformedKind::CameraEyeAtTarget, MalformedKind::CameraZeroUp}) {
    const auto m = makeMalformed(kind, c);
    EXPECT_EQ(m.expected, protocol::ErrorCode::BadValue);
    const auto message = protocol::parseClientMessage(m.text, limitsOf(c));
    const auto& camera = std::get<protocol::Camera>(message.payload);
    EXPECT_THROW((void)bridge::toRenderer(camera), renderer::RequestError) << malformedKindName(kind);
  }
}

TEST(Malformed, UnsortedPointsFailTheServersTranslation) {
  const auto c = context();
  const auto m = makeMalformed(MalformedKind::TfUnsortedPoints, c);
  const auto message = protocol::parseClientMessage(m.text, limitsOf(c));
  const auto& tf = std::get<protocol::TransferFunction>(message.payload);
  EXPECT_EQ(tf.field, c.field);
  renderer::FieldInfo field;
  field.name = c.field;
  field.valueMin = 0.0;
  field.valueMax = 10.0;
  EXPECT_THROW((void)bridge::toRenderer(tf, field, 1.0), renderer::RequestError);
}

TEST(Malformed, SizesFollowTheAnnouncedLimits) {
  auto c = context();
  const auto big = makeMalformed(MalformedKind::OverMaxBytes, c);
  EXPECT_EQ(big.text.size(), std::size_t(c.maxMessageBytes) + 1);
  // The same text is fine one byte later: only the size is wrong.
  auto roomier = limitsOf(c);
  roomier.maxMessageBytes = c.maxMessageBytes + 1;
  EXPECT_NO_THROW(protocol::parseClientMessage(big.text, roomier));

  const auto deep = makeMalformed(MalformedKind::DeepNesting, c);
  auto deeper = limitsOf(c);
  deeper.maxJsonDepth = c.maxJsonDepth + 1;
  EXPECT_THROW(protocol::parseClientMessage(deep.text, deeper), protocol::ProtocolError); // the "x" member is unknown
  try {
    protocol::parseClientMessage(deep.text, deeper);
  } catch (const protocol::ProtocolError& e) {
    EXPECT_EQ(e.code(), protocol::ErrorCode::UnknownField) << e.what();
  }

  const auto ack = makeMalformed(MalformedKind::AckNeverSent, c);
  const auto parsed = protocol::parseClientMessage(ack.text, limitsOf(c));
  EXPECT_GT(std::get<protocol::Ack>(parsed.payload).frame, c.lastFrame);
}

TEST(Malformed, ContextsOutsideTheLimitsAreRefused) {
  auto c = context();
  c.maxMessageBytes = 10;
  EXPECT_THROW(makeMalformed(MalformedKind::OverMaxBytes, c), std::invalid_argument);
  c = context();
  c.maxJsonDepth = 1000;
  EXPECT_THROW(makeMalformed(MalformedKind::DeepNesting, c), std::invalid_argument);
  c = context();
  c.field.clear();
  EXPECT_THROW(makeMalformed(MalformedKind::TfUnsortedPoints, c), std::invalid_argument);
}

} // namespace
} // namespace apbr::client
