#include "apbr/client/malformed.hpp"

#include <array>
#include <stdexcept>

namespace apbr::client {

namespace {

using protocol::ErrorCode;

constexpr std::array kKinds = {
    MalformedKind::InvalidJson,       MalformedKind::TruncatedJson,     MalformedKind::NotAnObject,
    MalformedKind::UnknownType,       MalformedKind::UnknownField,      MalformedKind::MissingField,
    MalformedKind::WrongType,         MalformedKind::NanLiteral,        MalformedKind::OverflowingNumber,
    MalformedKind::OutOfRangeNumber,  MalformedKind::CameraEyeAtTarget, MalformedKind::CameraZeroUp,
    MalformedKind::TfAlphaOutOfRange, MalformedKind::TfUnsortedPoints,  MalformedKind::TfUnknownField,
    MalformedKind::OverMaxBytes,      MalformedKind::StepBeyondDataset, MalformedKind::AckNeverSent,
    MalformedKind::DeepNesting,
};

constexpr std::array kSurvivableKinds = {
    MalformedKind::InvalidJson,       MalformedKind::TruncatedJson,     MalformedKind::NotAnObject,
    MalformedKind::UnknownType,       MalformedKind::UnknownField,      MalformedKind::MissingField,
    MalformedKind::WrongType,         MalformedKind::NanLiteral,        MalformedKind::OverflowingNumber,
    MalformedKind::OutOfRangeNumber,  MalformedKind::CameraEyeAtTarget, MalformedKind::CameraZeroUp,
    MalformedKind::TfAlphaOutOfRange, MalformedKind::TfUnsortedPoints,  MalformedKind::TfUnknownField,
    MalformedKind::StepBeyondDataset, MalformedKind::AckNeverSent,      MalformedKind::DeepNesting,
};

// protocol/README.md 5.8: an ack beyond the last frame sent is out_of_range. The margin keeps it
// beyond whatever frames the server sends while the message is on its way, and far below 2^53.
constexpr std::int64_t kAckMargin = std::int64_t{1} << 40;
// README 5.5: steps are 0 .. 999999 for the parser; no dataset a session can open has that many.
constexpr std::int64_t kStepBeyondAnyDataset = 999999;

std::string idText(std::int64_t id) { return std::to_string(id); }

} // namespace

std::span<const MalformedKind> allMalformedKinds() { return kKinds; }
std::span<const MalformedKind> survivableMalformedKinds() { return kSurvivableKinds; }

std::string_view malformedKindName(MalformedKind kind) {
  switch (kind) {
  case MalformedKind::InvalidJson: return "invalid_json";
  case MalformedKind::TruncatedJson: return "truncated_json";
  case MalformedKind::NotAnObject: return "not_an_object";
  case MalformedKind::UnknownType: return "unknown_type";
  case MalformedKind::UnknownField: return "unknown_field";
  case MalformedKind::MissingField: return "missing_field";
  case MalformedKind::WrongType: return "wrong_type";
  case MalformedKind::NanLiteral: return "nan_literal";
  case MalformedKind::OverflowingNumber: return "overflowing_number";
  case MalformedKind::OutOfRangeNumber: return "out_of_range_number";
  case MalformedKind::CameraEyeAtTarget: return "camera_eye_at_target";
  case MalformedKind::CameraZeroUp: return "camera_zero_up";
  case MalformedKind::TfAlphaOutOfRange: return "tf_alpha_out_of_range";
  case MalformedKind::TfUnsortedPoints: return "tf_unsorted_points";
  case MalformedKind::TfUnknownField: return "tf_unknown_field";
  case MalformedKind::OverMaxBytes: return "over_max_bytes";
  case MalformedKind::StepBeyondDataset: return "step_beyond_dataset";
  case MalformedKind::AckNeverSent: return "ack_never_sent";
  case MalformedKind::DeepNesting: return "deep_nesting";
  }
  return "unknown";
}

MalformedMessage makeMalformed(MalformedKind kind, const MalformedContext& context) {
  // README section 11's ranges: beyond them no server runs, and the messages below would not
  // mean what they say.
  if (context.maxMessageBytes < 1024 || context.maxMessageBytes > 67108864)
    throw std::invalid_argument("max_message_bytes must be in 1024..67108864");
  if (context.maxJsonDepth < 8 || context.maxJsonDepth > 64)
    throw std::invalid_argument("max_json_depth must be in 8..64");
  if (context.field.empty()) throw std::invalid_argument("malformed messages need a field of the open dataset");

  MalformedMessage m;
  m.kind = kind;
  m.answerId = context.id;
  const std::string id = idText(context.id);
  const std::string field = "\"" + context.field + "\"";
  switch (kind) {
  case MalformedKind::InvalidJson:
    m.text = "{\"type\": \"ping\", \"id\": " + id + ", }";
    m.expected = ErrorCode::BadJson;
    m.answerId = {};
    break;
  case MalformedKind::TruncatedJson:
    m.text = "{\"type\": \"camera\", \"id\": " + id + ", \"eye\": [1, 2, 3], \"target\": [0, 0";
    m.expected = ErrorCode::BadJson;
    m.answerId = {};
    break;
  case MalformedKind::NotAnObject:
    m.text = "[{\"type\": \"ping\", \"id\": " + id + "}]";
    m.expected = ErrorCode::BadJson;
    m.answerId = {};
    break;
  case MalformedKind::UnknownType:
    m.text = "{\"type\": \"teleport\", \"id\": " + id + "}";
    m.expected = ErrorCode::UnknownType;
    break;
  case MalformedKind::UnknownField:
    m.text = "{\"type\": \"ping\", \"id\": " + id + ", \"colour\": 1}";
    m.expected = ErrorCode::UnknownField;
    break;
  case MalformedKind::MissingField:
    m.text = "{\"type\": \"camera\", \"id\": " + id + ", \"target\": [0, 0, 0]}";
    m.expected = ErrorCode::MissingField;
    break;
  case MalformedKind::WrongType:
    m.text = "{\"type\": \"time\", \"id\": " + id + ", \"play\": \"yes\"}";
    m.expected = ErrorCode::BadValue;
    break;
  case MalformedKind::NanLiteral:
    m.text = "{\"type\": \"camera\", \"id\": " + id + ", \"eye\": [NaN, 0, 1], \"target\": [0, 0, 0]}";
    m.expected = ErrorCode::BadJson;
    m.answerId = {};
    break;
  case MalformedKind::OverflowingNumber:
    m.text = "{\"type\": \"camera\", \"id\": " + id + ", \"eye\": [1e999, 0, 1], \"target\": [0, 0, 0]}";
    m.expected = ErrorCode::OutOfRange;
    m.answerId = {};
    break;
  case MalformedKind::OutOfRangeNumber:
    m.text = "{\"type\": \"render\", \"id\": " + id + ", \"lr\": 0}";
    m.expected = ErrorCode::OutOfRange;
    break;
  case MalformedKind::CameraEyeAtTarget:
    m.text = "{\"type\": \"camera\", \"id\": " + id + ", \"eye\": [1, 2, 3], \"target\": [1, 2, 3]}";
    m.expected = ErrorCode::BadValue;
    m.serverCheck = true;
    break;
  case MalformedKind::CameraZeroUp:
    m.text = "{\"type\": \"camera\", \"id\": " + id + ", \"eye\": [0, 0, 5], \"target\": [0, 0, 0], \"up\": [0, 0, 0]}";
    m.expected = ErrorCode::BadValue;
    m.serverCheck = true;
    break;
  case MalformedKind::TfAlphaOutOfRange:
    m.text = "{\"type\": \"transfer_function\", \"id\": " + id + ", \"field\": " + field +
             ", \"domain\": \"normalized\", \"colour\": [[0, 1, 1, 1]], \"opacity\": [[0, 0], [1, 1.5]]}";
    m.expected = ErrorCode::OutOfRange;
    break;
  case MalformedKind::TfUnsortedPoints:
    m.text = "{\"type\": \"transfer_function\", \"id\": " + id + ", \"field\": " + field +
             ", \"domain\": \"normalized\", \"colour\": [[0, 1, 1, 1]], \"opacity\": [[0.8, 0.5], [0.2, 0]]}";
    m.expected = ErrorCode::BadValue;
    m.serverCheck = true;
    break;
  case MalformedKind::TfUnknownField:
    m.text = "{\"type\": \"transfer_function\", \"id\": " + id +
             ", \"field\": \"no-such-field\", \"colour\": [[0, 1, 1, 1]], \"opacity\": [[0, 0], [1, 0.5]]}";
    m.expected = ErrorCode::BadValue;
    m.serverCheck = true;
    break;
  case MalformedKind::OverMaxBytes: {
    // A well-formed ping, padded with spaces (legal JSON whitespace) to one byte over the limit:
    // only the size is wrong.
    m.text = "{\"type\": \"ping\", \"id\": " + id + "}";
    m.text.insert(m.text.size() - 1, std::size_t(context.maxMessageBytes) + 1 - m.text.size(), ' ');
    m.expected = ErrorCode::TooLarge;
    m.answerId = {};
    break;
  }
  case MalformedKind::StepBeyondDataset:
    m.text = "{\"type\": \"time\", \"id\": " + id + ", \"step\": " + std::to_string(kStepBeyondAnyDataset) + "}";
    m.expected = ErrorCode::OutOfRange;
    m.serverCheck = true;
    break;
  case MalformedKind::AckNeverSent:
    m.text = "{\"type\": \"ack\", \"id\": " + id + ", \"frame\": " + std::to_string(context.lastFrame + kAckMargin) + "}";
    m.expected = ErrorCode::OutOfRange;
    m.serverCheck = true;
    break;
  case MalformedKind::DeepNesting: {
    // One level more than the limit, counting the message object itself.
    const auto levels = std::size_t(context.maxJsonDepth);
    m.text = "{\"type\": \"ping\", \"id\": " + id + ", \"x\": " + std::string(levels, '[') + std::string(levels, ']') + "}";
    m.expected = ErrorCode::TooLarge;
    m.answerId = {};
    break;
  }
  }
  return m;
}

} // namespace apbr::client
