#pragma once
// Bad client messages for soak and robustness runs (apbr-load --malformed-rate): one per kind of
// mistake a client can make, each with the error code protocol/README.md (section 10) says the
// server answers and the request id that answer carries.
#include "apbr/protocol/errors.hpp"

#include <cstdint>
#include <span>
#include <string>
#include <string_view>

namespace apbr::client {

enum class MalformedKind : std::uint8_t {
  InvalidJson,        // a syntax error
  TruncatedJson,      // a valid message cut short
  NotAnObject,        // a JSON array at the top
  UnknownType,
  UnknownField,
  MissingField,
  WrongType,          // a string where a boolean belongs
  NanLiteral,         // NaN is not JSON
  OverflowingNumber,  // 1e999 overflows a double
  OutOfRangeNumber,   // render.lr = 0
  CameraEyeAtTarget,  // the server's Camera::validate
  CameraZeroUp,
  TfAlphaOutOfRange,  // alpha 1.5 (alpha in [0, 1], 1 itself is allowed)
  TfUnsortedPoints,   // the server's TF check
  TfUnknownField,     // a field the dataset lacks
  OverMaxBytes,       // one byte over welcome.limits.max_message_bytes
  StepBeyondDataset,
  AckNeverSent,
  DeepNesting,        // deeper than welcome.limits.max_json_depth
};

/// Every kind, in declaration order.
std::span<const MalformedKind> allMalformedKinds();
/// The kinds a session outlives: all but OverMaxBytes, which the server answers with a fatal
/// too_large and a close (protocol/README.md section 10). apbr-load's mix draws from these.
std::span<const MalformedKind> survivableMalformedKinds();
/// snake_case, for reports: "invalid_json", "camera_eye_at_target", ...
std::string_view malformedKindName(MalformedKind kind);

/// What a message is built from: the session's state as the client knows it.
struct MalformedContext {
  std::int64_t id = 1;                 // the message's id (kinds whose id cannot be read lose it)
  std::int64_t maxMessageBytes = 1 << 20;  // welcome.limits
  std::int64_t maxJsonDepth = 32;          // welcome.limits
  std::string field;                   // a field of the open dataset (the unsorted TF names it)
  std::int64_t lastFrame = 0;          // the newest frame id received
};

struct MalformedMessage {
  MalformedKind kind{};
  std::string text;                 // the WebSocket text frame
  protocol::ErrorCode expected{};   // the code the server answers
  protocol::RequestId answerId;     // the request_id of that answer: the id, or null where the
                                    // parser cannot read it (syntax errors, size before parsing)
  bool serverCheck = false;         // the protocol parser accepts it; the server's own checks
                                    // reject it (README 5.4-5.8)
};

/// Throws std::invalid_argument for a context no message can be built from (limits outside
/// README section 11).
MalformedMessage makeMalformed(MalformedKind kind, const MalformedContext& context);

} // namespace apbr::client
