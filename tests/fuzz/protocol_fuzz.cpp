// parseClientMessage on arbitrary bytes: it throws ProtocolError and nothing else (any other
// exception escapes and libFuzzer reports it), and whatever it accepts serializes to text that
// parses back to an equal message, as tests/protocol/fuzz_test.cpp checks for fixed mutations.
#include "fuzz_support.hpp"

#include "apbr/protocol/json_codec.hpp"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace apbr::protocol;
  ClientMessage message;
  try {
    message = parseClientMessage(apbr::fuzz::asText(data, size));
  } catch (const ProtocolError&) {
    return 0;
  }
  const std::string text = serialize(message);
  ClientMessage again;
  try {
    again = parseClientMessage(text);
  } catch (const ProtocolError& e) {
    std::fprintf(stderr, "%s\n%s\n", e.what(), text.c_str());
    apbr::fuzz::fail("an accepted message's serialization does not parse");
  }
  if (!(again == message)) apbr::fuzz::fail("an accepted message does not round-trip");
  return 0;
}
