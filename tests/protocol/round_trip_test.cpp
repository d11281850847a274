// Every message survives serialize -> parse unchanged, in both directions (issue 5: "every
// message type round-trips").
#include "sample_messages.hpp"

#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/json_codec.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <set>

namespace apbr::protocol {
namespace {

TEST(RoundTrip, EveryClientMessageParsesBackEqual) {
  for (const auto& message : test::sampleClientMessages()) {
    const std::string text = serialize(message);
    SCOPED_TRACE(text);
    EXPECT_EQ(parseClientMessage(text), message);
  }
}

TEST(RoundTrip, EveryServerMessageParsesBackEqual) {
  for (const auto& message : test::sampleServerMessages()) {
    const std::string text = serialize(message);
    SCOPED_TRACE(text);
    EXPECT_EQ(parseServerMessage(text), message);
  }
}

TEST(RoundTrip, FrameHeadersParseBackEqual) {
  for (const auto& header : test::sampleFrameHeaders()) {
    const std::string text = serialize(header);
    SCOPED_TRACE(text);
    EXPECT_EQ(parseFrameHeader(text), header);
  }
}

TEST(RoundTrip, SamplesCoverEveryMessageAndCommandType) {
  std::set<std::size_t> client;
  std::set<std::size_t> commands;
  for (const auto& message : test::sampleClientMessages()) {
    client.insert(message.payload.index());
    if (const auto* script = std::get_if<Script>(&message.payload))
      for (const auto& command : script->commands) commands.insert(command.index());
  }
  std::set<std::size_t> server;
  for (const auto& message : test::sampleServerMessages()) server.insert(message.payload.index());
  EXPECT_EQ(client.size(), std::variant_size_v<ClientPayload>);
  EXPECT_EQ(commands.size(), std::variant_size_v<ScriptCommand>);
  EXPECT_EQ(server.size(), std::variant_size_v<ServerPayload>);
}

TEST(RoundTrip, SerializeWritesTypeFirstAndEveryDefault) {
  const std::string text = serialize(ClientMessage{{}, Camera{}});
  EXPECT_EQ(text, R"({"type":"camera","eye":[0.0,0.0,1.0],"target":[0.0,0.0,0.0],"up":[0.0,1.0,0.0],)"
                  R"("projection":"perspective","fov_y_deg":30.0,"ortho_height":1.0,"near":0.01,"far":1000.0})");
  EXPECT_EQ(serialize(ServerMessage{{}, Pong{}}), R"({"type":"pong","request_id":null})");
  EXPECT_EQ(serialize(ClientMessage{std::int64_t{3}, Ping{}}), R"({"type":"ping","id":3})");
}

TEST(RoundTrip, OmittedCameraKeysTakeTheRendererDefaults) {
  const auto message = parseClientMessage(R"({"type":"camera","eye":[1,2,3],"target":[0,0,0]})");
  Camera expected;
  expected.eye = {1.0, 2.0, 3.0};
  EXPECT_EQ(std::get<Camera>(message.payload), expected);
}

TEST(RoundTrip, IntegralFloatsAreIntegers) {
  const auto message = parseClientMessage(R"({"type":"ack","frame":3.0,"id":2e0})");
  EXPECT_EQ(std::get<Ack>(message.payload).frame, 3);
  EXPECT_EQ(message.id, RequestId(std::int64_t{2}));
}

TEST(RoundTrip, DoublesKeepEveryBit) {
  Camera camera;
  camera.eye = {0.1, 1.0 / 3.0, -123456789.123456789};
  camera.fovYDegrees = 179.99999999999997;
  camera.nearPlane = 5e-324; // the smallest denormal
  const ClientMessage message{{}, camera};
  EXPECT_EQ(parseClientMessage(serialize(message)), message);
}

TEST(RoundTrip, MessagesFromOtherWritersParse) {
  // Key order, whitespace and escapes as another JSON library may write them.
  const auto message = parseClientMessage(
      "{ \"target\" : [0,0,0],\n \"eye\": [1E2, -0, 3e-1], \"type\": \"camera\", \"id\": \"\\u00e9\\n\" }");
  EXPECT_EQ(message.id, RequestId(std::string("\u00e9\n")));
  EXPECT_EQ(std::get<Camera>(message.payload).eye, (Vec3{100.0, 0.0, 0.3}));
}

TEST(RoundTrip, StatsWithoutTheLaterChoiceFieldStillParse) {
  // A server from before the cost-aware choice leaves `choice` out (README 6.4).
  ServerMessage message{{}, test::sampleStats()};
  std::get<Stats>(message.payload).choice = MethodChoice{RenderMethod::Ipbr, SwitchReason::Fits, 1.5, 0.25};
  nlohmann::json json = nlohmann::json::parse(serialize(message));
  ASSERT_TRUE(json.contains("choice"));
  EXPECT_EQ(json["choice"]["predicted_seconds"]["ipbr"], 0.25);
  json.erase("choice");
  const ServerMessage parsed = parseServerMessage(json.dump());
  EXPECT_FALSE(std::get<Stats>(parsed.payload).choice.has_value());
  std::get<Stats>(message.payload).choice.reset();
  EXPECT_EQ(parsed, message);
}

TEST(SessionState, UpdatesApplyOnlyWhatTheySet) {
  Playback playback;
  Time time;
  time.play = true;
  apply(time, playback);
  EXPECT_EQ(playback, (Playback{0, true, 10.0, true}));

  RenderSettings settings;
  Render render;
  render.codec = Codec::Png;
  render.targetQuality = PsnrTarget{30.0};
  apply(render, settings);
  RenderSettings expected;
  expected.codec = Codec::Png;
  expected.targetQuality = PsnrTarget{30.0};
  EXPECT_EQ(settings, expected);
}

TEST(WireNames, EveryEnumValueHasItsSpelling) {
  EXPECT_EQ(wireName(Projection::Orthographic), "orthographic");
  EXPECT_EQ(wireName(TransferFunctionDomain::Normalized), "normalized");
  EXPECT_EQ(wireName(RenderMode::Auto), "auto");
  EXPECT_EQ(wireName(RenderMethod::Ipbr), "ipbr");
  EXPECT_EQ(wireName(Estimator::Expected), "expected");
  EXPECT_EQ(wireName(Codec::Png), "png");
  EXPECT_EQ(wireName(FieldType::Float32), "float32");
  EXPECT_EQ(wireName(SwitchReason::DoesNotFit), "does_not_fit");
  EXPECT_EQ(wireName(SwitchReason::Faster), "faster");
  EXPECT_EQ(wireName(ScriptStatus::Cancelled), "cancelled");
  EXPECT_EQ(wireName(ClientPayload{HistogramRequest{}}), "histogram_request");
  EXPECT_EQ(wireName(ScriptCommand{WaitUntilStill{}}), "wait_until_still");
  EXPECT_EQ(wireName(ServerPayload{ScriptDone{}}), "script_done");
}

} // namespace
} // namespace apbr::protocol
