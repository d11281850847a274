#pragma once
// Text a client sent, made safe to write into a log line or to echo in an error message
// (README 10): nothing a client sends can start a new log line, move a terminal's cursor, cut a
// message short at a NUL, or make a line unboundedly long.
#include <cstddef>
#include <string>
#include <string_view>

namespace apbr::protocol {

/// The bound on echoed client text, in code points: enough to recognise a name (names are at
/// most 256), short enough that one message cannot fill a log.
inline constexpr std::size_t kMaxEchoedCodePoints = 64;

/// `text` with every control character (C0, DEL, C1; NUL included) written as `\n`, `\t`, `\r`
/// or `\u00XX`, every byte that is not part of valid UTF-8 as `\xNN`, and backslash as `\\`
/// (so that the escapes cannot be forged); cut after `maxCodePoints` code points with "...".
/// Printable text (ASCII and valid UTF-8 beyond it) is kept as it is.
std::string printable(std::string_view text, std::size_t maxCodePoints = kMaxEchoedCodePoints);

/// printable(text) in single quotes: how error messages and log lines name a client's string.
std::string quoted(std::string_view text, std::size_t maxCodePoints = kMaxEchoedCodePoints);

} // namespace apbr::protocol
