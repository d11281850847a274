// Binary frame messages (README section 7): exact byte layout, and every truncated, lying or
// corrupt buffer rejected with a ProtocolError.
#include "sample_messages.hpp"

#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/json_codec.hpp"

#include <gtest/gtest.h>

#include <cstring>

namespace apbr::protocol {
namespace {

std::vector<std::byte> bytes(std::initializer_list<unsigned> values) {
  std::vector<std::byte> out;
  for (const unsigned v : values) out.push_back(static_cast<std::byte>(v));
  return out;
}

std::vector<std::byte> fakeJpeg(std::size_t size) {
  std::vector<std::byte> image = bytes({0xFF, 0xD8, 0xFF, 0xE0});
  for (std::size_t i = image.size(); i < size; ++i) image.push_back(static_cast<std::byte>(i * 31));
  return image;
}

std::vector<std::byte> fakePng() { return bytes({0x89, 0x50, 0x4E, 0x47, 0x0D, 0x0A, 0x1A, 0x0A, 0, 0, 0, 13}); }

FrameHeader jpegHeader() { return test::sampleFrameHeaders()[0]; }

/// A message with the given length prefix and header text, then the image.
std::vector<std::byte> assemble(std::uint32_t length, const std::string& header, const std::vector<std::byte>& image) {
  std::vector<std::byte> out = bytes({length & 0xFF, (length >> 8) & 0xFF, (length >> 16) & 0xFF, length >> 24});
  for (const char c : header) out.push_back(static_cast<std::byte>(c));
  out.insert(out.end(), image.begin(), image.end());
  return out;
}

ErrorCode decodeError(std::span<const std::byte> message) {
  try {
    (void)decodeFrame(message);
  } catch (const ProtocolError& e) {
    return e.code();
  }
  ADD_FAILURE() << "a bad frame of " << message.size() << " bytes was accepted";
  return ErrorCode::Internal;
}

TEST(Frame, LayoutIsLengthThenHeaderThenImage) {
  const auto image = fakeJpeg(100);
  const auto message = encodeFrame(jpegHeader(), image);
  FrameHeader expectedHeader = jpegHeader();
  expectedHeader.imageBytes = 100;
  const std::string json = serialize(expectedHeader);
  ASSERT_EQ(message.size(), 4 + json.size() + image.size());
  const auto length = static_cast<std::uint32_t>(json.size());
  EXPECT_EQ(message[0], static_cast<std::byte>(length & 0xFF)); // little-endian
  EXPECT_EQ(message[1], static_cast<std::byte>(length >> 8));
  EXPECT_EQ(message[2], std::byte{0});
  EXPECT_EQ(message[3], std::byte{0});
  EXPECT_EQ(std::string(reinterpret_cast<const char*>(message.data() + 4), json.size()), json);
  EXPECT_EQ(0, std::memcmp(message.data() + 4 + json.size(), image.data(), image.size()));
}

TEST(Frame, EncodeDecodeRoundTrips) {
  for (auto header : test::sampleFrameHeaders()) {
    const auto image = header.codec == Codec::Png ? fakePng() : fakeJpeg(5000);
    const auto message = encodeFrame(header, image);
    const DecodedFrame decoded = decodeFrame(message);
    header.imageBytes = static_cast<std::int64_t>(image.size());
    EXPECT_EQ(decoded.header, header);
    ASSERT_EQ(decoded.image.size(), image.size());
    EXPECT_EQ(decoded.image.data(), message.data() + (message.size() - image.size())) << "a view, not a copy";
  }
}

TEST(Frame, PrefixPlusImageIsTheWholeFrame) {
  FrameHeader header = jpegHeader();
  const auto image = fakeJpeg(64);
  header.imageBytes = 64;
  std::vector<std::byte> scattered = encodeFramePrefix(header);
  scattered.insert(scattered.end(), image.begin(), image.end());
  EXPECT_EQ(scattered, encodeFrame(jpegHeader(), image));
}

TEST(Frame, EveryTruncationIsRejected) {
  const auto message = encodeFrame(jpegHeader(), fakeJpeg(300));
  for (std::size_t size = 0; size < message.size(); ++size) {
    SCOPED_TRACE(size);
    (void)decodeError(std::span(message).first(size));
  }
}

TEST(Frame, AnExtraByteIsRejected) {
  auto message = encodeFrame(jpegHeader(), fakeJpeg(300));
  message.push_back(std::byte{0});
  EXPECT_EQ(decodeError(message), ErrorCode::BadValue);
}

TEST(Frame, LyingLengthsAreRejected) {
  FrameHeader header = jpegHeader();
  header.imageBytes = 10;
  const std::string json = serialize(header);
  const auto image = fakeJpeg(10);
  EXPECT_EQ(decodeError(assemble(0xFFFFFFFFu, json, image)), ErrorCode::TooLarge);
  EXPECT_EQ(decodeError(assemble(65537, json, image)), ErrorCode::TooLarge);
  EXPECT_EQ(decodeError(assemble(static_cast<std::uint32_t>(json.size() + image.size() + 1), json, image)),
            ErrorCode::BadJson);
  EXPECT_EQ(decodeError(assemble(0, json, image)), ErrorCode::BadJson);
  EXPECT_EQ(decodeError(assemble(1, json, image)), ErrorCode::BadJson);
  // Shorter than the header: the header is cut and the rest looks like image bytes.
  EXPECT_EQ(decodeError(assemble(static_cast<std::uint32_t>(json.size() - 1), json, image)), ErrorCode::BadJson);
  // Longer than the header: the image's first bytes become part of the JSON.
  EXPECT_EQ(decodeError(assemble(static_cast<std::uint32_t>(json.size() + 2), json, image)), ErrorCode::BadJson);
}

TEST(Frame, ImageBytesMustMatchWhatFollows) {
  FrameHeader header = jpegHeader();
  header.imageBytes = 11;
  const std::string json = serialize(header);
  EXPECT_EQ(decodeError(assemble(static_cast<std::uint32_t>(json.size()), json, fakeJpeg(10))), ErrorCode::BadValue);
}

TEST(Frame, ImageMustStartWithItsCodecsSignature) {
  FrameHeader png = jpegHeader();
  png.codec = Codec::Png;
  EXPECT_EQ(decodeError(encodeFrame(png, fakeJpeg(20))), ErrorCode::BadValue);
  EXPECT_EQ(decodeError(encodeFrame(jpegHeader(), fakePng())), ErrorCode::BadValue);
  EXPECT_EQ(decodeError(encodeFrame(jpegHeader(), bytes({0xFF, 0xD8}))), ErrorCode::BadValue);
}

TEST(Frame, HeaderIsParsedStrictly) {
  const auto image = fakeJpeg(10);
  const auto withHeader = [&](const std::string& json) {
    return assemble(static_cast<std::uint32_t>(json.size()), json, image);
  };
  EXPECT_EQ(decodeError(withHeader("{}")), ErrorCode::MissingField);
  EXPECT_EQ(decodeError(withHeader("[1]")), ErrorCode::BadJson);
  EXPECT_EQ(decodeError(withHeader(R"({"type":"stats"})")), ErrorCode::UnknownType);
  std::string json = serialize(jpegHeader());
  json.insert(json.size() - 1, R"(,"quality":90)");
  EXPECT_EQ(decodeError(withHeader(json)), ErrorCode::UnknownField);
  FrameHeader zeroWidth = jpegHeader();
  zeroWidth.width = 0;
  zeroWidth.imageBytes = 10;
  EXPECT_EQ(decodeError(withHeader(serialize(zeroWidth))), ErrorCode::OutOfRange);
}

TEST(Frame, ErrorsAfterTheHeaderAnswerItsRequest) {
  FrameHeader header = jpegHeader();
  header.requestId = std::string("r");
  auto message = encodeFrame(header, fakeJpeg(10));
  message.push_back(std::byte{1});
  try {
    (void)decodeFrame(message);
    FAIL() << "accepted";
  } catch (const ProtocolError& e) {
    EXPECT_EQ(e.requestId(), RequestId(std::string("r")));
    EXPECT_STREQ(e.what(), "frame: image_bytes 10 but 11 bytes follow the header");
  }
}

} // namespace
} // namespace apbr::protocol
