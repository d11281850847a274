#pragma once
// Messages to and from their JSON text (README sections 2, 3, 5, 6).
#include "apbr/protocol/errors.hpp"
#include "apbr/protocol/limits.hpp"
#include "apbr/protocol/messages.hpp"

#include <string>
#include <string_view>

namespace apbr::protocol {

/// Parses one client text frame. Checks, in this order: the size (before parsing, TooLarge),
/// the JSON (BadJson; also duplicate keys, a byte-order mark, nesting beyond maxJsonDepth), the
/// id, the type, then the fields, exactly as the schema does. Throws ProtocolError and nothing
/// else; the error carries the message's id once that could be read.
ClientMessage parseClientMessage(std::string_view text, const Limits& limits = {});

/// Parses one server text message, with the fixed bounds of limits.hpp. Throws ProtocolError only.
ServerMessage parseServerMessage(std::string_view text);

/// Parses a binary frame's JSON header alone (decodeFrame does this for whole frames).
FrameHeader parseFrameHeader(std::string_view text);

/// Compact JSON, "type" first, every field written (defaults included), so that parsing the
/// text gives back an equal message. Throws ProtocolError{Internal} only for a non-finite
/// number, which JSON cannot carry; invalid UTF-8 in strings is written as U+FFFD.
std::string serialize(const ClientMessage& message);
std::string serialize(const ServerMessage& message);
std::string serialize(const FrameHeader& header);

/// The error reply for a ProtocolError: its code and message (cut to the 4096 code points a
/// client accepts), answering its request id, fatal as isFatal(code) says.
ServerMessage errorMessage(const ProtocolError& error);

} // namespace apbr::protocol
