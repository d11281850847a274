// Access control without sockets: the origin rule, the token, the per-address count.
#include "access.hpp"

#include <gtest/gtest.h>

namespace apbr::server {
namespace {

const std::string kToken = "0123456789abcdef-token";

TEST(Access, RequestWithoutOriginIsATool) { EXPECT_TRUE(originAllowed("", "example.org", {})); }

TEST(Access, PageOfTheServersOwnOriginPassesWithDefaultPorts) {
  EXPECT_TRUE(originAllowed("http://Example.org", "example.org:80", {}));
  EXPECT_TRUE(originAllowed("https://example.org", "example.org:443", {}));
  EXPECT_TRUE(originAllowed("http://[::1]:8080", "[::1]:8080", {}));
  EXPECT_FALSE(originAllowed("https://example.org", "example.org:80", {}));
  EXPECT_FALSE(originAllowed("http://evil.example", "example.org", {}));
  EXPECT_FALSE(originAllowed("null", "example.org", {}));
  EXPECT_FALSE(originAllowed("http://example.org/path", "example.org", {}));
}

TEST(Access, AllowListIsExactOrStar) {
  EXPECT_TRUE(originAllowed("https://viz.example.org", "server:8080", {"https://VIZ.example.org"}));
  EXPECT_FALSE(originAllowed("https://viz.example.org.evil", "server:8080", {"https://viz.example.org"}));
  EXPECT_TRUE(originAllowed("https://anything", "server:8080", {"*"}));
}

TEST(Access, TokenFromBearerOrQueryParameter) {
  EXPECT_FALSE(checkAccess({"/ws", "", "h", "Bearer " + kToken}, {}, kToken));
  EXPECT_FALSE(checkAccess({"/ws", "", "h", "bearer " + kToken}, {}, kToken));
  EXPECT_FALSE(checkAccess({"/api/datasets?x=1&token=" + kToken, "", "h", ""}, {}, kToken));
  const auto missing = checkAccess({"/metrics", "", "h", ""}, {}, kToken);
  ASSERT_TRUE(missing);
  EXPECT_EQ(missing->reason, Refusal::Unauthorized);
  EXPECT_EQ(missing->code, protocol::ErrorCode::Unauthorized);
  EXPECT_EQ(missing->httpStatus, 401);
  const auto wrong = checkAccess({"/ws?token=nope", "", "h", ""}, {}, kToken);
  ASSERT_TRUE(wrong);
  EXPECT_EQ(wrong->message.find("nope"), std::string::npos); // the token presented is never repeated
  EXPECT_FALSE(checkAccess({"/ws", "", "h", ""}, {}, ""));   // no token configured
}

TEST(Access, OriginIsCheckedBeforeTheToken) {
  const auto refusal = checkAccess({"/ws?token=" + kToken, "http://evil.example", "server:8080", ""}, {}, kToken);
  ASSERT_TRUE(refusal);
  EXPECT_EQ(refusal->reason, Refusal::Origin);
  EXPECT_EQ(refusal->code, protocol::ErrorCode::OriginNotAllowed);
  EXPECT_EQ(refusal->httpStatus, 403);
}

TEST(Access, QueryParameterIsPercentDecodedAndMalformedEscapesAreNothing) {
  EXPECT_EQ(queryParameter("/ws?a=1&token=a%2Fb", "token"), "a/b");
  EXPECT_EQ(queryParameter("/ws?token", "token"), "");
  EXPECT_FALSE(queryParameter("/ws?token=%zz", "token"));
  EXPECT_FALSE(queryParameter("/ws", "token"));
  EXPECT_FALSE(queryParameter("/ws?tokens=1", "token"));
}

TEST(Access, ConstantTimeEqualComparesWholeStrings) {
  EXPECT_TRUE(constantTimeEqual(kToken, kToken));
  EXPECT_FALSE(constantTimeEqual(kToken + "x", kToken));
  EXPECT_FALSE(constantTimeEqual(kToken.substr(1), kToken));
  EXPECT_FALSE(constantTimeEqual("", kToken));
}

TEST(Access, FirstForwardedAddressIsTrimmed) {
  EXPECT_EQ(firstForwardedAddress(" 10.0.0.1 , 192.168.1.1"), "10.0.0.1");
  EXPECT_EQ(firstForwardedAddress(""), "");
}

TEST(Access, AddressCounterHoldsAtMostTheLimitAndForgetsReleasedAddresses) {
  AddressCounter counter(2);
  EXPECT_TRUE(counter.claim("a"));
  EXPECT_TRUE(counter.claim("a"));
  EXPECT_FALSE(counter.claim("a"));
  EXPECT_TRUE(counter.claim("b"));
  EXPECT_EQ(counter.count("a"), 2);
  counter.release("a");
  EXPECT_TRUE(counter.claim("a"));
  counter.release("b");
  EXPECT_EQ(counter.count("b"), 0);
  AddressCounter none(0);
  EXPECT_FALSE(none.claim("c"));
  EXPECT_EQ(none.count("c"), 0);
}

} // namespace
} // namespace apbr::server
