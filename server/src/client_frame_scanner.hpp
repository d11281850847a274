#pragma once
// The WebSocket frames a client sends (RFC 6455 5.2), read as they arrive, below Beast. Beast
// fails a connection on invalid UTF-8 in a text frame (close 1007) and on a message over
// read_message_max (close 1009) before the session sees anything, where protocol/README.md
// promises an `error` first (bad_json, too_large). So every text frame is handed on marked
// binary: Beast checks no UTF-8 and the protocol parser does (bad_json); the session learns
// each message's real kind and its first frame's length from here, and answers a frame that
// announces too many bytes before reading them. No Beast in this file: it is tested alone.
#include <cstdint>
#include <deque>
#include <optional>
#include <span>

namespace apbr::server {

/// What the header of a message's first frame said.
struct MessageStart {
  bool text = false;               // opcode 1 (text); else 2 (binary)
  std::uint64_t firstFrameBytes = 0; // the payload length it announced
};

class ClientFrameScanner {
public:
  /// Reads the next `bytes` of the client's stream, in order, and rewrites the opcode of each
  /// text frame to binary in place. Control frames and continuations are passed as they are.
  void scan(std::span<unsigned char> bytes);
  /// The oldest message start scanned and not yet taken. Bounded without a bound of its own:
  /// Beast reads ahead at most its read buffer (1536 bytes), and a frame header is >= 2 bytes.
  std::optional<MessageStart> takeMessageStart();

private:
  enum class Part : std::uint8_t { Opcode, Length, ExtendedLength, MaskKey, Payload };
  void lengthKnown();
  void headerDone();

  Part part_ = Part::Opcode;
  std::uint8_t opcode_ = 0;
  bool masked_ = false;
  int bytesLeft_ = 0; // of the extended length or the mask key
  std::uint64_t length_ = 0;
  std::uint64_t payloadLeft_ = 0;
  std::deque<MessageStart> starts_;
};

} // namespace apbr::server
