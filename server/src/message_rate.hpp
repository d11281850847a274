#pragma once
// The message rate limit of protocol/README.md 8: at most max_messages_per_second messages in
// any one-second window, and acks in a window of their own of the same size, so that a client
// acking every frame, as section 8 asks, is never rate-limited for it however fast frames come
// (a session is sent at most one frame per ack beyond max_unacked_frames). The excess is dropped
// with at most one rate_limited error a second. No sockets: the WebSocket session asks it.
#include "apbr/protocol/limits.hpp"

#include <chrono>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <optional>
#include <string_view>

namespace apbr::server {

class MessageRate {
public:
  using Clock = std::chrono::steady_clock;
  enum class Kind { Message, Ack };

  /// The longest text read as a possible ack: every ack the parser accepts with an id of
  /// max_string_length code points, written as \u escapes, fits; a longer text is a message.
  static constexpr std::size_t kMaxAckBytes = 4096;

  explicit MessageRate(std::int64_t perSecond) : perSecond_(static_cast<std::size_t>(perSecond)) {}

  /// An ack (README 5.8) when `text` holds `"ack"` unescaped and parses as one under `limits`;
  /// anything else, malformed included, is a message (the parser answers it later).
  static Kind kindOf(std::string_view text, const protocol::Limits& limits);

  /// Whether a message of `kind` read at `now` is admitted; a refused one is not counted.
  bool admit(Kind kind, Clock::time_point now);
  /// For a refusal at `now`: whether its rate_limited error is due (at most one a second).
  bool errorDue(Clock::time_point now);

private:
  const std::size_t perSecond_;
  std::deque<Clock::time_point> messages_; // at most perSecond_ each
  std::deque<Clock::time_point> acks_;
  std::optional<Clock::time_point> lastError_;
};

} // namespace apbr::server
