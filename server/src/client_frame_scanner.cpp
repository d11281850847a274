#include "client_frame_scanner.hpp"

#include <algorithm>

namespace apbr::server {

namespace {

constexpr std::uint8_t kOpcodeText = 1;
constexpr std::uint8_t kOpcodeBinary = 2;

} // namespace

void ClientFrameScanner::scan(std::span<unsigned char> bytes) {
  std::size_t i = 0;
  while (i < bytes.size()) {
    switch (part_) {
    case Part::Opcode: {
      unsigned char& b = bytes[i++];
      opcode_ = b & 0x0F;
      if (opcode_ == kOpcodeText) b = static_cast<unsigned char>((b & 0xF0) | kOpcodeBinary);
      part_ = Part::Length;
      break;
    }
    case Part::Length: {
      const unsigned char b = bytes[i++];
      masked_ = (b & 0x80) != 0;
      const unsigned length = b & 0x7F;
      length_ = 0;
      if (length >= 126) {
        bytesLeft_ = length == 126 ? 2 : 8;
        part_ = Part::ExtendedLength;
      } else {
        length_ = length;
        lengthKnown();
      }
      break;
    }
    case Part::ExtendedLength:
      length_ = (length_ << 8) | bytes[i++];
      if (--bytesLeft_ == 0) lengthKnown();
      break;
    case Part::MaskKey:
      ++i;
      if (--bytesLeft_ == 0) headerDone();
      break;
    case Part::Payload: {
      const auto take = std::min<std::uint64_t>(payloadLeft_, bytes.size() - i);
      i += static_cast<std::size_t>(take);
      payloadLeft_ -= take;
      if (payloadLeft_ == 0) part_ = Part::Opcode;
      break;
    }
    }
  }
}

void ClientFrameScanner::lengthKnown() {
  if (masked_) {
    bytesLeft_ = 4;
    part_ = Part::MaskKey;
  } else {
    headerDone(); // a client must mask (RFC 6455 5.3); Beast refuses the frame, the count goes on
  }
}

void ClientFrameScanner::headerDone() {
  if (opcode_ == kOpcodeText || opcode_ == kOpcodeBinary) starts_.push_back({opcode_ == kOpcodeText, length_});
  payloadLeft_ = length_;
  part_ = payloadLeft_ > 0 ? Part::Payload : Part::Opcode;
}

std::optional<MessageStart> ClientFrameScanner::takeMessageStart() {
  if (starts_.empty()) return std::nullopt;
  const auto start = starts_.front();
  starts_.pop_front();
  return start;
}

} // namespace apbr::server
