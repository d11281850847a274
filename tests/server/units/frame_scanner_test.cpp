// The client frame scanner under the WebSocket layer: text frames handed on as binary, each
// message's kind and announced length remembered, whatever way the bytes are split.
#include "client_frame_scanner.hpp"

#include <gtest/gtest.h>

#include <cstdint>
#include <vector>

namespace apbr::server::test {
namespace {

/// A client frame (masked, as RFC 6455 5.3 requires) with `payloadBytes` of payload.
std::vector<unsigned char> clientFrame(unsigned char opcode, std::uint64_t payloadBytes, bool fin = true) {
  std::vector<unsigned char> frame{static_cast<unsigned char>((fin ? 0x80 : 0x00) | opcode)};
  if (payloadBytes < 126) {
    frame.push_back(static_cast<unsigned char>(0x80 | payloadBytes));
  } else if (payloadBytes <= 0xFFFF) {
    frame.push_back(0x80 | 126);
    frame.push_back(static_cast<unsigned char>(payloadBytes >> 8));
    frame.push_back(static_cast<unsigned char>(payloadBytes));
  } else {
    frame.push_back(0x80 | 127);
    for (int shift = 56; shift >= 0; shift -= 8) frame.push_back(static_cast<unsigned char>(payloadBytes >> shift));
  }
  for (unsigned char key : {0x11, 0x22, 0x33, 0x44}) frame.push_back(key);
  // Appended from a vector of its own: GCC 12 warns falsely (stringop-overflow) on a resize here.
  const std::vector<unsigned char> payload(payloadBytes, 0x61);
  frame.insert(frame.end(), payload.begin(), payload.end());
  return frame;
}

TEST(ClientFrameScanner, TextFramesAreHandedOnAsBinaryAndRememberedAsText) {
  auto bytes = clientFrame(0x1, 5);
  ClientFrameScanner scanner;
  scanner.scan(bytes);
  EXPECT_EQ(bytes[0], 0x82); // FIN kept, opcode 1 -> 2
  const auto start = scanner.takeMessageStart();
  ASSERT_TRUE(start);
  EXPECT_TRUE(start->text);
  EXPECT_EQ(start->firstFrameBytes, 5u);
  EXPECT_FALSE(scanner.takeMessageStart());
}

TEST(ClientFrameScanner, BinaryFramesStayBinaryAndAreRememberedAsBinary) {
  auto bytes = clientFrame(0x2, 3);
  ClientFrameScanner scanner;
  scanner.scan(bytes);
  EXPECT_EQ(bytes[0], 0x82);
  const auto start = scanner.takeMessageStart();
  ASSERT_TRUE(start);
  EXPECT_FALSE(start->text);
}

TEST(ClientFrameScanner, EveryLengthFormIsReadAndBytesSplitAnywhereGiveTheSameStarts) {
  std::vector<unsigned char> stream;
  const std::vector<std::uint64_t> lengths{0, 125, 126, 65535, 65536, 70000};
  for (const auto length : lengths) {
    const auto frame = clientFrame(0x1, length);
    stream.insert(stream.end(), frame.begin(), frame.end());
    const auto ping = clientFrame(0x9, 4); // control frames start no message
    stream.insert(stream.end(), ping.begin(), ping.end());
  }
  for (const std::size_t piece : {std::size_t{1}, std::size_t{7}, std::size_t{1536}, stream.size()}) {
    auto copy = stream;
    ClientFrameScanner scanner;
    for (std::size_t at = 0; at < copy.size(); at += piece)
      scanner.scan(std::span(copy).subspan(at, std::min(piece, copy.size() - at)));
    for (const auto length : lengths) {
      const auto start = scanner.takeMessageStart();
      ASSERT_TRUE(start) << "piece " << piece;
      EXPECT_TRUE(start->text);
      EXPECT_EQ(start->firstFrameBytes, length) << "piece " << piece;
    }
    EXPECT_FALSE(scanner.takeMessageStart());
  }
}

TEST(ClientFrameScanner, AnAnnouncedLengthIsKnownFromTheHeaderAlone) {
  // 2^40 bytes announced, none sent: the session can answer before any payload arrives.
  auto header = clientFrame(0x1, 0);
  header[1] = 0x80 | 127;
  header.insert(header.begin() + 2, {0, 0, 1, 0, 0, 0, 0, 0});
  ClientFrameScanner scanner;
  scanner.scan(header);
  const auto start = scanner.takeMessageStart();
  ASSERT_TRUE(start);
  EXPECT_EQ(start->firstFrameBytes, std::uint64_t{1} << 40);
}

TEST(ClientFrameScanner, ContinuationFramesBelongToTheirMessage) {
  std::vector<unsigned char> stream;
  for (const auto& frame : {clientFrame(0x1, 10, false), clientFrame(0x0, 20, false), clientFrame(0x0, 30, true),
                            clientFrame(0x2, 1)})
    stream.insert(stream.end(), frame.begin(), frame.end());
  ClientFrameScanner scanner;
  scanner.scan(stream);
  const auto first = scanner.takeMessageStart();
  const auto second = scanner.takeMessageStart();
  ASSERT_TRUE(first && second);
  EXPECT_TRUE(first->text);
  EXPECT_EQ(first->firstFrameBytes, 10u);
  EXPECT_FALSE(second->text);
  EXPECT_FALSE(scanner.takeMessageStart());
}

} // namespace
} // namespace apbr::server::test
