// Client text made safe for logs and error messages (client_text.hpp).
#include "apbr/protocol/client_text.hpp"

#include <gtest/gtest.h>

#include <string>

namespace apbr::protocol {
namespace {

using namespace std::string_literals;

TEST(ClientText, ControlCharactersNulAndBackslashAreEscaped) {
  EXPECT_EQ(printable("a\nb\rc\td"), "a\\nb\\rc\\td");
  EXPECT_EQ(printable("\x1b[31mred"), "\\u001b[31mred");
  EXPECT_EQ(printable("a\0b"s), "a\\u0000b"); // nothing after a NUL is lost
  EXPECT_EQ(printable("\x7f"), "\\u007f");
  EXPECT_EQ(printable("\xc2\x85"), "\\u0085"); // C1 NEL, a line break to some terminals
  EXPECT_EQ(printable("a\\nb"), "a\\\\nb"); // an escape cannot be forged
}

TEST(ClientText, InvalidUtf8BytesAreWrittenInHex) {
  EXPECT_EQ(printable("\xff\xfe"), "\\xff\\xfe");
  EXPECT_EQ(printable("a\xc3"), "a\\xc3");                 // cut sequence
  EXPECT_EQ(printable("\xc0\xaf"), "\\xc0\\xaf");          // overlong '/'
  EXPECT_EQ(printable("\xed\xa0\x80"), "\\xed\\xa0\\x80"); // a surrogate
}

TEST(ClientText, PrintableTextIsKeptAndLongTextCut) {
  EXPECT_EQ(printable("bloodflow \xc3\xa9\xe2\x82\xac\xf0\x9f\x98\x80"), "bloodflow \xc3\xa9\xe2\x82\xac\xf0\x9f\x98\x80");
  EXPECT_EQ(printable(std::string(100, 'x'), 8), "xxxxxxxx...");
  EXPECT_EQ(printable(std::string(64, 'x')), std::string(64, 'x'));
  EXPECT_EQ(printable("\xc3\xa9\xc3\xa9\xc3\xa9", 2), "\xc3\xa9\xc3\xa9...");
  EXPECT_EQ(quoted("a\nb"), "'a\\nb'");
}

} // namespace
} // namespace apbr::protocol
