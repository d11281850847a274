#pragma once
// Binary frame messages (README section 7): a 4-byte little-endian header length, the JSON
// header, then the JPEG or PNG bytes.
#include "apbr/protocol/messages.hpp"

#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

namespace apbr::protocol {

inline constexpr std::size_t kFrameLengthPrefixBytes = 4;
/// A header is about 250 bytes; the bound keeps a lying length from costing anything.
inline constexpr std::size_t kMaxFrameHeaderBytes = 65536;

/// The length prefix and the header JSON, for a scatter write of prefix + image without copying
/// the image. header.imageBytes must be the length of the image that will follow.
std::vector<std::byte> encodeFramePrefix(const FrameHeader& header);

/// The whole binary message; sets header.imageBytes from the image.
std::vector<std::byte> encodeFrame(FrameHeader header, std::span<const std::byte> image);

struct DecodedFrame {
  FrameHeader header;
  std::span<const std::byte> image; // a view into the decoded message
};

/// Reads a binary message. Throws ProtocolError (BadJson, TooLarge or the header's field errors)
/// for a message under 4 bytes, a header length out of range or beyond the message, an invalid
/// header, an image length other than what follows, or an image without its codec's signature.
DecodedFrame decodeFrame(std::span<const std::byte> message);

} // namespace apbr::protocol
