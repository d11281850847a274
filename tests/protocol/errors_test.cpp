// Every way a message can be wrong gets a ProtocolError with the documented code and a message
// that names the field path first (README sections 2 and 10).
#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/json_codec.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <limits>
#include <set>

namespace apbr::protocol {
namespace {

ProtocolError clientError(std::string_view text, const Limits& limits = {}) {
  try {
    (void)parseClientMessage(text, limits);
  } catch (const ProtocolError& e) {
    return e;
  }
  ADD_FAILURE() << "accepted: " << text;
  return ProtocolError(ErrorCode::Internal, "accepted");
}

ProtocolError serverError(std::string_view text) {
  try {
    (void)parseServerMessage(text);
  } catch (const ProtocolError& e) {
    return e;
  }
  ADD_FAILURE() << "accepted: " << text;
  return ProtocolError(ErrorCode::Internal, "accepted");
}

struct Case {
  const char* text;
  ErrorCode code;
  const char* message; // the whole message, or its start where it ends with a list
};

void expectCases(std::initializer_list<Case> cases) {
  for (const auto& c : cases) {
    SCOPED_TRACE(c.text);
    const ProtocolError e = clientError(c.text);
    EXPECT_EQ(wireName(e.code()), wireName(c.code)) << e.what();
    EXPECT_EQ(std::string(e.what()).substr(0, std::string(c.message).size()), c.message);
  }
}

TEST(ClientErrors, BadJson) {
  expectCases({
      {R"({"type": "ping",})", ErrorCode::BadJson, "ping: not valid JSON: parse error at line 1, column 17"},
      {R"({"type": "ping", "type": "ping"})", ErrorCode::BadJson, "ping.type: key given twice"},
      {R"({"type": "camera", "eye": [NaN]})", ErrorCode::BadJson, "camera.eye[0]: not valid JSON"},
      {R"([{"type": "ping"}])", ErrorCode::BadJson, "message: not a JSON object"},
      {R"("ping")", ErrorCode::BadJson, "message: not a JSON object"},
      {R"({"type": "ping"} {})", ErrorCode::BadJson, "ping: not valid JSON"},
      {"", ErrorCode::BadJson, "message: not valid JSON"},
      {"\xEF\xBB\xBF{\"type\": \"ping\"}", ErrorCode::BadJson, "message: not valid JSON: starts with a byte-order mark"},
      {"{\"type\": \"open\", \"dataset\": \"\xFF\"}", ErrorCode::BadJson, "open.dataset: not valid JSON"},
      // The type is read before the failure, so the path starts with it.
      {R"({"type": "camera", "eye": [0, 1, 2], "target": [0, 0, tru]})", ErrorCode::BadJson,
       "camera.target[2]: not valid JSON"},
  });
}

TEST(ClientErrors, JsonErrorsDoNotEchoTheClientsBytes) {
  const std::string garbage = "{\"type\": \"ping\", \"x\": " + std::string(5000, 'z') + "}";
  const ProtocolError e = clientError(garbage);
  EXPECT_EQ(e.code(), ErrorCode::BadJson);
  EXPECT_LT(std::string(e.what()).size(), 200u) << e.what();
}

TEST(ClientErrors, UnknownType) {
  expectCases({
      {R"({"type": "teleport"})", ErrorCode::UnknownType,
       "message.type: 'teleport' is not a client message type (known: hello, open, camera"},
      {R"({"type": "welcome"})", ErrorCode::UnknownType, "message.type: 'welcome' is not a client message type"},
      {R"({"type": "script", "commands": [{"type": "hello"}]})", ErrorCode::UnknownType,
       "script.commands[0].type: 'hello' is not a script command (known: open, camera, time"},
      {R"({"type": "script", "commands": [{"type": "wait", "seconds": 1}, {"type": "ack", "frame": 1}]})",
       ErrorCode::UnknownType, "script.commands[1].type: 'ack' is not a script command"},
  });
}

TEST(ClientErrors, UnknownField) {
  expectCases({
      {R"({"type": "camera", "eye": [0, 0, 1], "target": [0, 0, 0], "fov": 30})", ErrorCode::UnknownField,
       "camera.fov: unknown field (known: type, id, eye, target, up, projection, fov_y_deg, ortho_height, near, far)"},
      {R"({"type": "transfer_function", "field": "a", "color": [], "opacity": []})", ErrorCode::UnknownField,
       "transfer_function.color: unknown field (the key is spelled 'colour')"},
      {R"({"type": "script", "commands": [{"type": "time", "step": 1, "id": 4}]})", ErrorCode::UnknownField,
       "script.commands[0].id: unknown field (script commands carry no id"},
      {R"({"type": "resize", "viewport": {"width": 1, "height": 1, "depth": 1}})", ErrorCode::UnknownField,
       "resize.viewport.depth: unknown field (known: width, height)"},
      {R"({"type": "render", "target_quality": {"rmse": 0.1}})", ErrorCode::UnknownField,
       "render.target_quality.rmse: unknown field"},
      {R"({"type": "ping", "request_id": 1})", ErrorCode::UnknownField, "ping.request_id: unknown field (known: type, id)"},
      {R"({"type": "stats_request", "all": true})", ErrorCode::UnknownField, "stats_request.all: unknown field"},
  });
}

TEST(ClientErrors, MissingField) {
  expectCases({
      {R"({"id": 1})", ErrorCode::MissingField, "message.type: required"},
      {R"({"type": "camera", "target": [0, 0, 0]})", ErrorCode::MissingField, "camera.eye: required"},
      {R"({"type": "time"})", ErrorCode::MissingField, "time: needs at least one of step, play, rate, loop"},
      {R"({"type": "render"})", ErrorCode::MissingField, "render: needs at least one of mode, lr, ensembles"},
      {R"({"type": "render", "target_quality": {}})", ErrorCode::MissingField,
       "render.target_quality: needs 'ensembles' or 'psnr_db'"},
      {R"({"type": "transfer_function", "field": "rbc"})", ErrorCode::MissingField,
       "transfer_function.colour: required (or give 'preset')"},
      {R"({"type": "transfer_function", "field": "rbc", "colour": [[0, 1, 1, 1]]})", ErrorCode::MissingField,
       "transfer_function.opacity: required"},
      {R"({"type": "hello", "protocol": 1})", ErrorCode::MissingField, "hello.viewport: required"},
      {R"({"type": "hello", "viewport": {"width": 1, "height": 1}})", ErrorCode::MissingField, "hello.protocol: required"},
      {R"({"type": "resize", "viewport": {"width": 1}})", ErrorCode::MissingField, "resize.viewport.height: required"},
      {R"({"type": "script", "commands": [{"type": "wait"}]})", ErrorCode::MissingField,
       "script.commands[0].seconds: required"},
      {R"({"type": "script", "commands": [{"seconds": 1}]})", ErrorCode::MissingField, "script.commands[0].type: required"},
      {R"({"type": "ack"})", ErrorCode::MissingField, "ack.frame: required"},
      {R"({"type": "open"})", ErrorCode::MissingField, "open.dataset: required"},
      {R"({"type": "histogram_request"})", ErrorCode::MissingField, "histogram_request.field: required"},
  });
}

TEST(ClientErrors, BadValue) {
  expectCases({
      {R"({"type": "camera", "eye": [0, "1", 2], "target": [0, 0, 0]})", ErrorCode::BadValue, "camera.eye[1]: not a number"},
      {R"({"type": "camera", "eye": [0, 1], "target": [0, 0, 0]})", ErrorCode::BadValue,
       "camera.eye: expected 3 numbers, got 2"},
      {R"({"type": "camera", "eye": {"x": 1}, "target": [0, 0, 0]})", ErrorCode::BadValue, "camera.eye: not an array"},
      {R"({"type": "camera", "eye": [0, 0, 1], "target": [0, 0, 0], "projection": "fisheye"})", ErrorCode::BadValue,
       R"(camera.projection: 'fisheye' is not one of "perspective", "orthographic")"},
      {R"({"type": "camera", "eye": [0, 0, 1], "target": [0, 0, 0], "up": null})", ErrorCode::BadValue,
       "camera.up: not an array"},
      {R"({"type": "time", "play": 1})", ErrorCode::BadValue, "time.play: not a boolean"},
      {R"({"type": "time", "step": 1.5})", ErrorCode::BadValue, "time.step: 1.5 is not an integer"},
      {R"({"type": "time", "step": "1"})", ErrorCode::BadValue, "time.step: not an integer"},
      {R"({"type": 3})", ErrorCode::BadValue, "message.type: not a string"},
      {R"({"type": "ping", "id": {}})", ErrorCode::BadValue, "message.id: not an integer or a string"},
      {R"({"type": "ping", "id": true})", ErrorCode::BadValue, "message.id: not an integer or a string"},
      {R"({"type": "ping", "id": ""})", ErrorCode::BadValue, "message.id: must not be empty"},
      {R"({"type": "ping", "id": 1.5})", ErrorCode::BadValue, "message.id: 1.5 is not an integer"},
      {R"({"type": "transfer_function", "field": "rbc", "preset": "rbc", "domain": "data"})", ErrorCode::BadValue,
       "transfer_function.domain: not allowed with 'preset'"},
      {R"({"type": "transfer_function", "field": "rbc", "colour": [[0, 1, 1]], "opacity": [[0, 0]]})",
       ErrorCode::BadValue, "transfer_function.colour[0]: expected 4 numbers [value, r, g, b], got 3"},
      {R"({"type": "transfer_function", "field": "rbc", "colour": [], "opacity": [[0, 0]]})", ErrorCode::BadValue,
       "transfer_function.colour: must not be empty"},
      {R"({"type": "transfer_function", "field": "", "preset": "x"})", ErrorCode::BadValue,
       "transfer_function.field: must not be empty"},
      {R"({"type": "render", "target_quality": {"ensembles": 8, "psnr_db": 30}})", ErrorCode::BadValue,
       "render.target_quality: give either 'ensembles' or 'psnr_db', not both"},
      {R"({"type": "render", "target_quality": 8})", ErrorCode::BadValue, "render.target_quality: not an object"},
      {R"({"type": "render", "codec": "webp"})", ErrorCode::BadValue, R"(render.codec: 'webp' is not one of "jpeg", "png")"},
      {R"({"type": "render", "mode": 1})", ErrorCode::BadValue, "render.mode: not a string is not one of"},
      {R"({"type": "script", "commands": []})", ErrorCode::BadValue, "script.commands: must not be empty"},
      {R"({"type": "script", "commands": [3]})", ErrorCode::BadValue, "script.commands[0]: not an object"},
      {R"({"type": "script", "commands": [{"type": 1}]})", ErrorCode::BadValue, "script.commands[0].type: not a string"},
      {R"({"type": "hello", "protocol": "1", "viewport": {"width": 1, "height": 1}})", ErrorCode::BadValue,
       "hello.protocol: not an integer"},
      {R"({"type": "hello", "protocol": 1.5, "viewport": {"width": 1, "height": 1}})", ErrorCode::BadValue,
       "hello.protocol: 1.5 is not an integer"},
  });
}

TEST(ClientErrors, OutOfRange) {
  expectCases({
      {R"({"type": "camera", "eye": [0, 0, 1], "target": [0, 0, 0], "fov_y_deg": 200})", ErrorCode::OutOfRange,
       "camera.fov_y_deg: 200 is outside (0, 180)"},
      {R"({"type": "camera", "eye": [0, 0, 1], "target": [0, 0, 0], "fov_y_deg": 0})", ErrorCode::OutOfRange,
       "camera.fov_y_deg: 0 is outside (0, 180)"},
      {R"({"type": "camera", "eye": [0, 0, 1], "target": [0, 0, 0], "near": -1})", ErrorCode::OutOfRange,
       "camera.near: -1 is outside (0, 1000000000000000]"},
      {R"({"type": "camera", "eye": [0, 0, 2e15], "target": [0, 0, 0]})", ErrorCode::OutOfRange,
       "camera.eye[2]: 2000000000000000 is outside [-1000000000000000, 1000000000000000]"},
      {R"({"type": "camera", "eye": [0, 1e400, 0], "target": [0, 0, 0]})", ErrorCode::OutOfRange,
       "camera.eye[1]: number 1e400 overflows a double"},
      {R"({"eye": [0, -1e999, 0], "type": "camera"})", ErrorCode::OutOfRange, "message.eye[1]: number -1e999 overflows"},
      {R"({"type": "render", "jpeg_quality_still": 0})", ErrorCode::OutOfRange,
       "render.jpeg_quality_still: 0 is outside [1, 100]"},
      {R"({"type": "render", "lr": 4097})", ErrorCode::OutOfRange, "render.lr: 4097 is outside [1, 4096]"},
      {R"({"type": "render", "ensembles": 1e300})", ErrorCode::OutOfRange, "render.ensembles: 1e+300 is outside [1, 4096]"},
      {R"({"type": "render", "resolution_scale_moving": 0.05})", ErrorCode::OutOfRange,
       "render.resolution_scale_moving: 0.05 is outside [0.1, 1]"},
      {R"({"type": "render", "target_quality": {"psnr_db": 0}})", ErrorCode::OutOfRange,
       "render.target_quality.psnr_db: 0 is outside (0, 100]"},
      {R"({"type": "transfer_function", "field": "rbc", "domain": "normalized", "colour": [[0, 1, 1, 1]], "opacity": [[1.5, 0.5]]})",
       ErrorCode::OutOfRange, "transfer_function.opacity[0][0]: 1.5 is outside [0, 1]"},
      {R"({"type": "transfer_function", "field": "rbc", "colour": [[0, 1, 1.5, 1]], "opacity": [[0, 0]]})",
       ErrorCode::OutOfRange, "transfer_function.colour[0][2]: 1.5 is outside [0, 1]"},
      {R"({"type": "transfer_function", "field": "rbc", "dt_ref": 0, "colour": [[0, 1, 1, 1]], "opacity": [[0, 0]]})",
       ErrorCode::OutOfRange, "transfer_function.dt_ref: 0 is outside (0, 1000000000000000]"},
      {R"({"type": "ack", "frame": 0})", ErrorCode::OutOfRange, "ack.frame: 0 is outside [1, 9007199254740991]"},
      {R"({"type": "ping", "id": 9007199254740992})", ErrorCode::OutOfRange,
       "message.id: 9007199254740992 is outside [-9007199254740991, 9007199254740991]"},
      {R"({"type": "ping", "id": 18446744073709551615})", ErrorCode::OutOfRange, "message.id: 18446744073709551615 is outside"},
      {R"({"type": "ping", "id": -9223372036854775808})", ErrorCode::OutOfRange, "message.id: -9223372036854775808 is outside"},
      {R"({"type": "time", "step": -1})", ErrorCode::OutOfRange, "time.step: -1 is outside [0, 999999]"},
      {R"({"type": "time", "rate": 0})", ErrorCode::OutOfRange, "time.rate: 0 is outside (0, 1000]"},
      {R"({"type": "hello", "protocol": 1, "viewport": {"width": 16385, "height": 1}})", ErrorCode::OutOfRange,
       "hello.viewport.width: 16385 is outside [1, 16384]"},
      {R"({"type": "resize", "viewport": {"width": 1, "height": 1}, "device_pixel_ratio": 0})", ErrorCode::OutOfRange,
       "resize.device_pixel_ratio: 0 is outside (0, 16]"},
      {R"({"type": "script", "commands": [{"type": "wait", "seconds": 3601}]})", ErrorCode::OutOfRange,
       "script.commands[0].seconds: 3601 is outside [0, 3600]"},
      {R"({"type": "script", "commands": [{"type": "wait_until_still", "timeout_seconds": 0}]})", ErrorCode::OutOfRange,
       "script.commands[0].timeout_seconds: 0 is outside (0, 3600]"},
      {R"({"type": "histogram_request", "field": "rbc", "bins": 4097})", ErrorCode::OutOfRange,
       "histogram_request.bins: 4097 is outside [1, 4096]"},
  });
}

TEST(ClientErrors, VersionMismatchComesBeforeEveryOtherFieldCheck) {
  expectCases({
      {R"({"type": "hello", "protocol": 2, "viewport": {"width": 1, "height": 1}})", ErrorCode::VersionMismatch,
       "hello.protocol: this server speaks protocol 1, not 2"},
      {R"({"type": "hello", "protocol": 2, "capabilities": ["webp"]})", ErrorCode::VersionMismatch,
       "hello.protocol: this server speaks protocol 1, not 2"},
      {R"({"type": "hello", "protocol": 0})", ErrorCode::VersionMismatch, "hello.protocol: this server speaks protocol 1, not 0"},
      {R"({"type": "hello", "protocol": 1e300})", ErrorCode::VersionMismatch, "hello.protocol: this server speaks"},
  });
}

TEST(ClientErrors, OversizeIsRejectedBeforeParsing) {
  // Not JSON at all: only a check made before parsing can call it too large.
  const std::string text(Limits{}.maxMessageBytes + 1, '{');
  const ProtocolError e = clientError(text);
  EXPECT_EQ(e.code(), ErrorCode::TooLarge);
  EXPECT_STREQ(e.what(), "message: 1048577 bytes is over the limit of 1048576");

  const std::string exact = R"({"type":"ping"})";
  Limits tight;
  tight.maxMessageBytes = static_cast<std::int64_t>(exact.size());
  EXPECT_NO_THROW(parseClientMessage(exact, tight));
  EXPECT_EQ(clientError(exact + " ", tight).code(), ErrorCode::TooLarge);
}

TEST(ClientErrors, ConfiguredLimitsAreEnforced) {
  Limits limits;
  limits.maxStringLength = 4;
  limits.maxScriptCommands = 2;
  limits.maxTransferFunctionPoints = 1;
  limits.maxJsonDepth = 8;
  const auto expect = [&](std::string_view text, ErrorCode code, std::string_view start) {
    SCOPED_TRACE(text);
    const ProtocolError e = clientError(text, limits);
    EXPECT_EQ(wireName(e.code()), wireName(code));
    EXPECT_EQ(std::string(e.what()).substr(0, start.size()), start);
  };
  expect(R"({"type": "open", "dataset": "abcde"})", ErrorCode::TooLarge,
         "open.dataset: a string of 5 code points is over the limit of 4");
  EXPECT_NO_THROW(parseClientMessage(R"({"type": "open", "dataset": "\u00e9\u00e9\u00e9\u20ac"})", limits))
      << "lengths count code points, not bytes";
  expect(R"({"type": "ping", "id": "abcde"})", ErrorCode::TooLarge, "message.id: a string of 5 code points");
  expect(R"({"type": "script", "commands": [{"type": "wait", "seconds": 1}, {"type": "wait", "seconds": 1},
              {"type": "wait", "seconds": 1}]})",
         ErrorCode::TooLarge, "script.commands: 3 commands is over the limit of 2");
  expect(R"({"type": "transfer_function", "field": "a", "colour": [[0, 1, 1, 1], [1, 1, 1, 1]], "opacity": [[0, 0]]})",
         ErrorCode::TooLarge, "transfer_function.colour: 2 points is over the limit of 1");
  expect(R"({"type": "ping", "x": [[[[[[[[1]]]]]]]]})", ErrorCode::TooLarge, "ping.x[0][0][0][0][0][0][0]: nested deeper than 8 levels");
  expect(std::string(100000, '[') + std::string(100000, ']'), ErrorCode::TooLarge, "message[0][0][0][0][0][0][0][0]: nested deeper than 8 levels");
}

TEST(ClientErrors, ObjectsHaveAMemberBound) {
  std::string text = R"({"type": "ping")";
  for (int i = 0; i < 100; ++i) text += ", \"k" + std::to_string(i) + "\": 0";
  text += "}";
  const ProtocolError e = clientError(text);
  EXPECT_EQ(e.code(), ErrorCode::TooLarge);
  EXPECT_STREQ(e.what(), "ping: an object with more than 64 members");
}

TEST(ClientErrors, LongKeysAndValuesAreCutInMessages) {
  const std::string key(1000, 'k');
  const ProtocolError unknown = clientError(R"({"type": "ping", ")" + key + R"(": 1})");
  EXPECT_EQ(unknown.code(), ErrorCode::UnknownField);
  EXPECT_LT(std::string(unknown.what()).size(), 150u);
  const ProtocolError type = clientError(R"({"type": ")" + std::string(1000, 't') + R"("})");
  EXPECT_EQ(type.code(), ErrorCode::UnknownType);
  EXPECT_LT(std::string(type.what()).size(), 300u);
}

TEST(ClientErrors, ErrorsAnswerTheMessagesId) {
  EXPECT_EQ(clientError(R"({"type": "camera", "id": 42, "eye": [0, "x", 0], "target": [0, 0, 0]})").requestId(),
            RequestId(std::int64_t{42}));
  EXPECT_EQ(clientError(R"({"type": "teleport", "id": "t"})").requestId(), RequestId(std::string("t")));
  EXPECT_EQ(clientError(R"({"id": 5})").requestId(), RequestId(std::int64_t{5}));
  EXPECT_EQ(clientError(R"({"type": "script", "id": 6, "commands": [{"type": "wait"}]})").requestId(),
            RequestId(std::int64_t{6}));
  // No id to answer: unreadable, or the id itself is what is wrong.
  EXPECT_EQ(clientError(R"({"type": "ping", "id": 7,})").requestId(), RequestId());
  EXPECT_EQ(clientError(R"({"type": "ping", "id": [7]})").requestId(), RequestId());
}

TEST(ClientErrors, ErrorMessageAnswersTheRequest) {
  const ProtocolError e = clientError(R"({"type": "ack", "id": "a", "frame": -1})");
  const ServerMessage reply = errorMessage(e);
  EXPECT_EQ(reply.requestId, RequestId(std::string("a")));
  const auto& error = std::get<ErrorReply>(reply.payload);
  EXPECT_EQ(error.code, ErrorCode::OutOfRange);
  EXPECT_EQ(error.message, e.what());
  EXPECT_FALSE(error.fatal);
  EXPECT_EQ(parseServerMessage(serialize(reply)), reply);

  const ServerMessage longReply = errorMessage(ProtocolError(ErrorCode::Internal, std::string(10000, 'x')));
  EXPECT_NO_THROW(parseServerMessage(serialize(longReply))) << "cut to the bound the client holds it to";

  const ServerMessage mismatch = errorMessage(clientError(R"({"type": "hello", "id": 1, "protocol": 7})"));
  EXPECT_TRUE(std::get<ErrorReply>(mismatch.payload).fatal) << "the server closes after a version mismatch";
  EXPECT_EQ(mismatch.requestId, RequestId(std::int64_t{1}));
}

TEST(ServerErrors, EveryFieldIsRequiredAndChecked) {
  const auto expect = [](std::string_view text, ErrorCode code, std::string_view start) {
    SCOPED_TRACE(text);
    const ProtocolError e = serverError(text);
    EXPECT_EQ(wireName(e.code()), wireName(code)) << e.what();
    EXPECT_EQ(std::string(e.what()).substr(0, start.size()), start);
  };
  expect(R"({"type": "pong"})", ErrorCode::MissingField, "pong.request_id: required");
  expect(R"({"type": "frame", "request_id": null})", ErrorCode::UnknownType, "message.type: 'frame' is not one of welcome");
  expect(R"({"type": "ping", "request_id": null})", ErrorCode::UnknownType, "message.type: 'ping' is not one of");
  expect(R"({"type": "error", "request_id": null, "code": "oops", "message": "", "fatal": false})", ErrorCode::BadValue,
         "error.code: not one of bad_json, too_large");
  expect(R"({"type": "error", "request_id": 3, "code": "internal", "message": ""})", ErrorCode::MissingField,
         "error.fatal: required");
  expect(R"({"type": "histogram", "request_id": null, "field": "a", "step": 0, "bins": [1, -1], "range": [0, 1]})",
         ErrorCode::OutOfRange, "histogram.bins[1]: -1 is outside [0, 9007199254740991]");
  expect(R"({"type": "script_done", "request_id": null, "status": "done", "commands_run": 0, "frames": 0})",
         ErrorCode::BadValue, "script_done.status: 'done' is not one of");
  const ProtocolError withId =
      serverError(R"({"type": "script_done", "request_id": "s", "status": "done", "commands_run": 0, "frames": 0})");
  EXPECT_EQ(withId.requestId(), RequestId(std::string("s")));
}

TEST(Serialize, NonFiniteNumbersAreTheSendersDefect) {
  Stats stats;
  stats.fps = std::numeric_limits<double>::quiet_NaN();
  try {
    (void)serialize(ServerMessage{{}, stats});
    FAIL() << "NaN written";
  } catch (const ProtocolError& e) {
    EXPECT_EQ(e.code(), ErrorCode::Internal);
    EXPECT_STREQ(e.what(), "stats.fps: NaN cannot be written as JSON");
  }
  Camera camera;
  camera.eye[1] = std::numeric_limits<double>::infinity();
  EXPECT_THROW((void)serialize(ClientMessage{{}, camera}), ProtocolError);
}

TEST(Serialize, InvalidUtf8IsReplacedNotThrown) {
  const ServerMessage message{{}, ErrorReply{ErrorCode::DataError, "bad file \xFF\xFE.zarr", false}};
  const std::string text = serialize(message);
  const auto parsed = parseServerMessage(text);
  EXPECT_EQ(std::get<ErrorReply>(parsed.payload).message, "bad file \xEF\xBF\xBD\xEF\xBF\xBD.zarr");
}

TEST(ErrorCodes, NamesAreUniqueAndParseBack) {
  std::set<std::string_view> names;
  for (const ErrorCode code : allErrorCodes()) {
    names.insert(wireName(code));
    EXPECT_EQ(errorCodeFromName(wireName(code)), code);
  }
  EXPECT_EQ(names.size(), allErrorCodes().size());
  EXPECT_EQ(allErrorCodes().size(), 21u);
  EXPECT_EQ(errorCodeFromName("teapot"), std::nullopt);
}

TEST(ErrorCodes, OnlyTheDocumentedOnesAreFatal) {
  std::set<std::string_view> fatal;
  for (const ErrorCode code : allErrorCodes())
    if (isFatal(code)) fatal.insert(wireName(code));
  EXPECT_EQ(fatal, (std::set<std::string_view>{"version_mismatch", "server_full", "idle_timeout", "shutting_down",
                                            "unauthorized", "origin_not_allowed"}));
}

TEST(LimitsValidate, AcceptsTheDefaultsAndNamesABadLimit) {
  EXPECT_NO_THROW(Limits{}.validate());
  Limits limits;
  limits.maxScriptCommands = 10001;
  try {
    limits.validate();
    FAIL() << "a limit above the protocol's ceiling was accepted";
  } catch (const std::invalid_argument& e) {
    EXPECT_STREQ(e.what(), "limits.max_script_commands: 10001 is outside [1, 10000]");
  }
  limits = {};
  limits.maxUnackedFrames = 0;
  EXPECT_THROW(limits.validate(), std::invalid_argument);
}

} // namespace
} // namespace apbr::protocol
