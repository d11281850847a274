// Static files and the HTTP routes' path rules, without sockets.
#include "paths.hpp"
#include "static_files.hpp"
#include "test_support.hpp"

#include <fstream>
#include <gtest/gtest.h>

namespace apbr::server {
namespace {

class StaticFiles : public ::testing::Test {
protected:
  void SetUp() override {
    std::filesystem::create_directories(root / "www" / "js");
    std::ofstream(root / "www" / "index.html") << "<html></html>";
    std::ofstream(root / "www" / "js" / "app.JS") << "let x;";
    std::ofstream(root / "secret.txt") << "secret";
    std::filesystem::create_symlink(root / "secret.txt", root / "www" / "link.txt");
    www = std::filesystem::canonical(root / "www");
  }
  ::apbr::test::TempDir root;
  std::filesystem::path www;
};

TEST_F(StaticFiles, RootAndFoldersServeIndexHtml) {
  const auto reply = staticFile(www, "/");
  EXPECT_EQ(reply.status, 200);
  EXPECT_EQ(reply.body, "<html></html>");
  EXPECT_EQ(reply.contentType, "text/html; charset=utf-8");
}

TEST_F(StaticFiles, TypeFollowsTheExtensionInAnyCase) {
  const auto reply = staticFile(www, "/js/app.JS");
  EXPECT_EQ(reply.status, 200);
  EXPECT_EQ(reply.contentType, "text/javascript; charset=utf-8");
  EXPECT_EQ(mimeType("a.unknown"), "application/octet-stream");
}

TEST_F(StaticFiles, NothingOutsideTheRootIsRead) {
  EXPECT_EQ(staticFile(www, "/../secret.txt").status, 400);
  EXPECT_EQ(staticFile(www, "/%2e%2e/secret.txt").status, 400);
  EXPECT_EQ(staticFile(www, "//etc/passwd").status, 400);
  EXPECT_EQ(staticFile(www, "/a\\b").status, 400);
  EXPECT_EQ(staticFile(www, "/%zz").status, 400);
  EXPECT_EQ(staticFile(www, "/link.txt").status, 403); // a symlink out of the root
  EXPECT_EQ(staticFile(www, "/missing.html").status, 404);
}

TEST(Paths, IsUnderComparesWholeElements) {
  EXPECT_TRUE(isUnder("/a/b/c", "/a/b"));
  EXPECT_TRUE(isUnder("/a/b", "/a/b"));
  EXPECT_FALSE(isUnder("/a/bc", "/a/b"));
  EXPECT_FALSE(isUnder("/a", "/a/b"));
}

TEST(Paths, PercentDecodeRefusesNulAndShortEscapes) {
  EXPECT_EQ(percentDecode("/a%20b"), "/a b");
  EXPECT_FALSE(percentDecode("/a%00"));
  EXPECT_FALSE(percentDecode("/a%2"));
}

} // namespace
} // namespace apbr::server
