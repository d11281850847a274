#include "apbr/protocol/client_text.hpp"

#include <cstdint>

namespace apbr::protocol {

namespace {

/// The length of the valid UTF-8 sequence at the start of `text` (RFC 3629: no overlong forms,
/// no surrogates, nothing above U+10FFFF), or 0 when it does not start with one.
std::size_t utf8SequenceLength(std::string_view text, std::uint32_t& codePoint) {
  const auto byte = [&](std::size_t i) { return static_cast<unsigned char>(text[i]); };
  const unsigned char lead = byte(0);
  std::size_t length = 0;
  std::uint32_t lowest = 0;
  if (lead < 0x80) {
    codePoint = lead;
    return 1;
  }
  if (lead >= 0xC2 && lead <= 0xDF) length = 2, lowest = 0x80, codePoint = lead & 0x1Fu;
  else if (lead >= 0xE0 && lead <= 0xEF) length = 3, lowest = 0x800, codePoint = lead & 0x0Fu;
  else if (lead >= 0xF0 && lead <= 0xF4) length = 4, lowest = 0x10000, codePoint = lead & 0x07u;
  else return 0;
  if (text.size() < length) return 0;
  for (std::size_t i = 1; i < length; ++i) {
    if ((byte(i) & 0xC0) != 0x80) return 0;
    codePoint = (codePoint << 6) | (byte(i) & 0x3Fu);
  }
  if (codePoint < lowest || codePoint > 0x10FFFF || (codePoint >= 0xD800 && codePoint <= 0xDFFF)) return 0;
  return length;
}

void appendHex(std::string& out, std::string_view prefix, unsigned value, int digits) {
  static constexpr char kDigits[] = "0123456789abcdef";
  out += prefix;
  for (int d = digits - 1; d >= 0; --d) out += kDigits[(value >> (4 * d)) & 0xF];
}

} // namespace

std::string printable(std::string_view text, std::size_t maxCodePoints) {
  std::string out;
  out.reserve(std::min(text.size(), maxCodePoints * 4) + 8);
  std::size_t codePoints = 0;
  while (!text.empty()) {
    if (codePoints == maxCodePoints) {
      out += "...";
      break;
    }
    ++codePoints;
    std::uint32_t c = 0;
    const std::size_t length = utf8SequenceLength(text, c);
    if (length == 0) {
      appendHex(out, "\\x", static_cast<unsigned char>(text[0]), 2);
      text.remove_prefix(1);
      continue;
    }
    if (c == '\n') out += "\\n";
    else if (c == '\r') out += "\\r";
    else if (c == '\t') out += "\\t";
    else if (c == '\\') out += "\\\\";
    else if (c < 0x20 || (c >= 0x7F && c <= 0x9F)) appendHex(out, "\\u", c, 4);
    else out.append(text.substr(0, length));
    text.remove_prefix(length);
  }
  return out;
}

std::string quoted(std::string_view text, std::size_t maxCodePoints) {
  return "'" + printable(text, maxCodePoints) + "'";
}

} // namespace apbr::protocol
