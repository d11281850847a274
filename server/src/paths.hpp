#pragma once
// Text and path checks the HTTP routes, the access checks and the dataset catalog share.
#include <filesystem>
#include <optional>
#include <string>
#include <string_view>

namespace apbr::server {

/// Percent-decodes a URL path or query value; nothing when an escape is malformed or decodes to NUL.
std::optional<std::string> percentDecode(std::string_view in);
/// Whether `path` is `root` or lies below it, compared element by element (both canonical).
bool isUnder(const std::filesystem::path& path, const std::filesystem::path& root);
std::string lowercase(std::string_view text);

} // namespace apbr::server
