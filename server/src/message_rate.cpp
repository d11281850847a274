#include "message_rate.hpp"

#include "apbr/protocol/json_codec.hpp"

#include <variant>

namespace apbr::server {

MessageRate::Kind MessageRate::kindOf(std::string_view text, const protocol::Limits& limits) {
  // Only a short text that names an ack is parsed here (and again by the session): every other
  // message is parsed once. An ack spelled with JSON escapes ("\u0061ck") counts as a message.
  if (text.size() > kMaxAckBytes || text.find("\"ack\"") == std::string_view::npos) return Kind::Message;
  try {
    const auto message = protocol::parseClientMessage(text, limits);
    return std::holds_alternative<protocol::Ack>(message.payload) ? Kind::Ack : Kind::Message;
  } catch (...) {
    return Kind::Message; // the session's parser answers it with its error
  }
}

bool MessageRate::admit(Kind kind, Clock::time_point now) {
  auto& window = kind == Kind::Ack ? acks_ : messages_;
  while (!window.empty() && now - window.front() >= std::chrono::seconds(1)) window.pop_front();
  if (window.size() >= perSecond_) return false;
  window.push_back(now);
  return true;
}

bool MessageRate::errorDue(Clock::time_point now) {
  if (lastError_ && now - *lastError_ < std::chrono::seconds(1)) return false;
  lastError_ = now;
  return true;
}

} // namespace apbr::server
