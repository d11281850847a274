#pragma once
// The static client files (server/README.md HTTP): GET only, nothing outside the root is read.
#include "http_reply.hpp"

#include <cstdint>
#include <filesystem>
#include <string>
#include <string_view>

namespace apbr::server {

/// The web client's largest bundle is far below.
inline constexpr std::uintmax_t kMaxStaticFileBytes = 64u << 20;

/// The file a request path names under `root` (canonical), or an error reply: '..', absolute
/// paths, backslashes and symlinks out of the root are refused; "/" and "dir/" mean index.html.
HttpReply staticFile(const std::filesystem::path& root, std::string_view path);

/// The Content-Type of a file by its extension (case-insensitive); application/octet-stream else.
std::string mimeType(const std::filesystem::path& path);

} // namespace apbr::server
