// A few thousand deterministic mutations of valid messages: the parsers never throw anything
// but ProtocolError, never crash (the sanitizer build runs this too), always name a path, and
// whatever they accept writes and reads back unchanged.
#include "mutations.hpp"
#include "sample_messages.hpp"

#include "apbr/protocol/frame.hpp"
#include "apbr/protocol/json_codec.hpp"

#include <gtest/gtest.h>

#include <functional>

namespace apbr::protocol {
namespace {

constexpr std::uint64_t kSeed = 20261212;

/// The error names where: "message", a message type, or "frame", then a path or ": ".
bool namesAPath(const std::string& what) {
  const auto end = what.find_first_of(".[:");
  if (end == std::string::npos || end == 0) return false;
  for (std::size_t i = 0; i < end; ++i)
    if (!(what[i] == '_' || (what[i] >= 'a' && what[i] <= 'z'))) return false;
  return true;
}

struct Outcome {
  int accepted = 0;
  int rejected = 0;
};

/// Runs `parse` on `count` mutations of the seeds; `roundTrip` checks what was accepted.
template <class Parse, class RoundTrip>
Outcome fuzz(const std::vector<std::string>& seeds, int count, std::uint64_t seed, bool bytesOnly, Parse parse,
             RoundTrip roundTrip) {
  test::Mutator mutator(seed);
  Outcome outcome;
  for (int i = 0; i < count; ++i) {
    const std::string& original = seeds[mutator.pick(seeds.size())];
    const std::string text =
        bytesOnly || i % 3 == 0 ? mutator.mutateBytes(original) : mutator.mutateStructure(original);
    try {
      const auto parsed = parse(text);
      ++outcome.accepted;
      roundTrip(parsed, text);
    } catch (const ProtocolError& e) {
      ++outcome.rejected;
      EXPECT_LE(static_cast<int>(e.code()), static_cast<int>(ErrorCode::VersionMismatch))
          << "a parser raised a server-side code: " << e.what() << "\n" << text;
      EXPECT_TRUE(namesAPath(e.what())) << e.what();
    } catch (const std::exception& e) {
      ADD_FAILURE() << "not a ProtocolError: " << e.what() << "\n" << text;
    } catch (...) {
      ADD_FAILURE() << "not even a std::exception\n" << text;
    }
    if (::testing::Test::HasFailure()) break; // one clear report, not thousands
  }
  return outcome;
}

TEST(Fuzz, MutatedClientMessages) {
  std::vector<std::string> seeds;
  for (const auto& message : test::sampleClientMessages()) seeds.push_back(serialize(message));
  const Outcome outcome = fuzz(
      seeds, 4000, kSeed, false, [](const std::string& text) { return parseClientMessage(text); },
      [](const ClientMessage& message, const std::string& text) {
        EXPECT_EQ(parseClientMessage(serialize(message)), message) << text;
      });
  // Both outcomes are common, or the mutations probe nothing.
  EXPECT_GT(outcome.accepted, 200);
  EXPECT_GT(outcome.rejected, 2000);
}

TEST(Fuzz, MutatedServerMessages) {
  std::vector<std::string> seeds;
  for (const auto& message : test::sampleServerMessages()) seeds.push_back(serialize(message));
  const Outcome outcome = fuzz(
      seeds, 2000, kSeed + 1, false, [](const std::string& text) { return parseServerMessage(text); },
      [](const ServerMessage& message, const std::string& text) {
        EXPECT_EQ(parseServerMessage(serialize(message)), message) << text;
      });
  EXPECT_GT(outcome.accepted, 50);
  EXPECT_GT(outcome.rejected, 1000);
}

TEST(Fuzz, MutatedBinaryFrames) {
  std::vector<std::string> seeds;
  for (const auto& header : test::sampleFrameHeaders()) {
    std::vector<std::byte> image(40, std::byte{7});
    const auto signature = header.codec == Codec::Png
                               ? std::vector<unsigned char>{0x89, 0x50, 0x4E, 0x47, 0x0D, 0x0A, 0x1A, 0x0A}
                               : std::vector<unsigned char>{0xFF, 0xD8, 0xFF};
    for (std::size_t i = 0; i < signature.size(); ++i) image[i] = static_cast<std::byte>(signature[i]);
    const auto message = encodeFrame(header, image);
    seeds.emplace_back(reinterpret_cast<const char*>(message.data()), message.size());
  }
  const auto asBytes = [](const std::string& text) {
    return std::span(reinterpret_cast<const std::byte*>(text.data()), text.size());
  };
  const Outcome outcome = fuzz(
      seeds, 2000, kSeed + 2, true, [&](const std::string& text) { return decodeFrame(asBytes(text)); },
      [&](const DecodedFrame& decoded, const std::string& text) {
        // The image view lies inside the message.
        const auto* begin = reinterpret_cast<const std::byte*>(text.data());
        EXPECT_GE(decoded.image.data(), begin);
        EXPECT_EQ(decoded.image.data() + decoded.image.size(), begin + text.size());
      });
  EXPECT_GT(outcome.rejected, 1500);
}

} // namespace
} // namespace apbr::protocol
