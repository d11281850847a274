#include "apbr/protocol/frame.hpp"

#include "apbr/protocol/json_codec.hpp"

#include <array>
#include <cstring>
#include <string>
#include <string_view>

namespace apbr::protocol {

namespace {

constexpr std::array<unsigned char, 3> kJpegSignature{0xFF, 0xD8, 0xFF};
constexpr std::array<unsigned char, 8> kPngSignature{0x89, 0x50, 0x4E, 0x47, 0x0D, 0x0A, 0x1A, 0x0A};
constexpr std::size_t kMinHeaderBytes = 2; // "{}"

template <std::size_t N>
bool startsWith(std::span<const std::byte> bytes, const std::array<unsigned char, N>& signature) {
  if (bytes.size() < N) return false;
  for (std::size_t i = 0; i < N; ++i)
    if (std::to_integer<unsigned char>(bytes[i]) != signature[i]) return false;
  return true;
}

[[noreturn]] void fail(ErrorCode code, const std::string& what, const RequestId& requestId = {}) {
  throw ProtocolError(code, "frame: " + what, requestId);
}

} // namespace

std::vector<std::byte> encodeFramePrefix(const FrameHeader& header) {
  const std::string json = serialize(header);
  // A header is a few hundred bytes whatever its values; the bound is for the reader.
  if (json.size() > kMaxFrameHeaderBytes) fail(ErrorCode::Internal, "header of " + std::to_string(json.size()) + " bytes");
  std::vector<std::byte> out(kFrameLengthPrefixBytes + json.size());
  const auto length = static_cast<std::uint32_t>(json.size());
  // Little-endian whatever the host, byte by byte.
  for (std::size_t i = 0; i < kFrameLengthPrefixBytes; ++i) out[i] = static_cast<std::byte>((length >> (8 * i)) & 0xFFu);
  std::memcpy(out.data() + kFrameLengthPrefixBytes, json.data(), json.size());
  return out;
}

std::vector<std::byte> encodeFrame(FrameHeader header, std::span<const std::byte> image) {
  header.imageBytes = static_cast<std::int64_t>(image.size());
  std::vector<std::byte> out = encodeFramePrefix(header);
  out.insert(out.end(), image.begin(), image.end());
  return out;
}

DecodedFrame decodeFrame(std::span<const std::byte> message) {
  if (message.size() < kFrameLengthPrefixBytes)
    fail(ErrorCode::BadJson, std::to_string(message.size()) + " bytes is shorter than the 4-byte header length");
  std::uint32_t length = 0;
  for (std::size_t i = 0; i < kFrameLengthPrefixBytes; ++i)
    length |= static_cast<std::uint32_t>(std::to_integer<unsigned char>(message[i])) << (8 * i);
  if (length < kMinHeaderBytes || length > kMaxFrameHeaderBytes)
    fail(length > kMaxFrameHeaderBytes ? ErrorCode::TooLarge : ErrorCode::BadJson,
         "header length " + std::to_string(length) + " is outside [" + std::to_string(kMinHeaderBytes) + ", " +
             std::to_string(kMaxFrameHeaderBytes) + "]");
  const std::size_t rest = message.size() - kFrameLengthPrefixBytes;
  if (length > rest)
    fail(ErrorCode::BadJson, "header length " + std::to_string(length) + " is beyond the message's " +
                                 std::to_string(rest) + " bytes after it");
  const std::string_view json(reinterpret_cast<const char*>(message.data() + kFrameLengthPrefixBytes), length);
  DecodedFrame decoded{parseFrameHeader(json), message.subspan(kFrameLengthPrefixBytes + length)};
  const auto& header = decoded.header;
  if (static_cast<std::uint64_t>(header.imageBytes) != decoded.image.size())
    fail(ErrorCode::BadValue, "image_bytes " + std::to_string(header.imageBytes) + " but " +
                                  std::to_string(decoded.image.size()) + " bytes follow the header",
         header.requestId);
  const bool signatureOk = header.codec == Codec::Jpeg ? startsWith(decoded.image, kJpegSignature)
                                                       : startsWith(decoded.image, kPngSignature);
  if (!signatureOk)
    fail(ErrorCode::BadValue, "the image does not start with the " + std::string(wireName(header.codec)) + " signature",
         header.requestId);
  return decoded;
}

} // namespace apbr::protocol
