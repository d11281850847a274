#pragma once
// The protocol's error codes (README section 10) and the one exception its parsers throw.
#include <cstdint>
#include <optional>
#include <span>
#include <stdexcept>
#include <string>
#include <string_view>
#include <variant>

namespace apbr::protocol {

/// The closed list of error codes. The first eight come from the parsers, the rest from the
/// server's own checks (the last two, added later, from its access checks at connection); the
/// wire names are the snake_case spellings (wireName).
enum class ErrorCode : std::uint8_t {
  BadJson,
  TooLarge,
  UnknownType,
  UnknownField,
  MissingField,
  BadValue,
  OutOfRange,
  VersionMismatch,
  HelloRequired,
  DuplicateHello,
  NotOpen,
  UnknownDataset,
  BudgetExceeded,
  RateLimited,
  ServerFull,
  IdleTimeout,
  ShuttingDown,
  DataError,
  Internal,
  Unauthorized,
  OriginNotAllowed,
};

std::string_view wireName(ErrorCode code);
std::optional<ErrorCode> errorCodeFromName(std::string_view name);
/// Every code, in declaration order (for the spec test and for documentation tools).
std::span<const ErrorCode> allErrorCodes();
/// The codes after which the server closes the connection (README section 10): a version it
/// does not speak, admission refused, a missing token or a refused origin, the idle timeout,
/// shutdown. Every other error leaves the
/// session going.
bool isFatal(ErrorCode code);

/// WebSocket close codes (RFC 6455 7.4.1) the server sends after a fatal error (README 10).
enum class CloseCode : std::uint16_t {
  Normal = 1000,      // idle_timeout: the session ended, a new one may start
  GoingAway = 1001,   // shutting_down
  Unsupported = 1003, // a binary frame from a client (README 1)
  Policy = 1008,      // unauthorized, origin_not_allowed, server_full, version_mismatch
  TooBig = 1009,      // a message over max_message_bytes (too_large, fatal)
};
/// The close code after a fatal `code`; the close reason is the code's wire name.
CloseCode closeCodeOf(ErrorCode code);

/// A client-chosen request id: an integer (|id| <= 2^53 - 1) or a non-empty string; empty when
/// the message carried none (or its id could not be read).
using RequestId = std::optional<std::variant<std::int64_t, std::string>>;

/// A message that breaks the protocol. what() names the field path first
/// ("camera.eye[1]: not a number"); requestId() is the id of the message it is about, when that
/// much could be read, so that the error reply can answer it.
class ProtocolError : public std::runtime_error {
public:
  ProtocolError(ErrorCode code, const std::string& message, RequestId requestId = {});

  ErrorCode code() const { return code_; }
  const RequestId& requestId() const { return requestId_; }

private:
  ErrorCode code_;
  RequestId requestId_;
};

} // namespace apbr::protocol
