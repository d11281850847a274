#include "static_files.hpp"

#include "paths.hpp"

#include <fstream>
#include <map>

namespace apbr::server {

std::string mimeType(const std::filesystem::path& path) {
  static const std::map<std::string, std::string> types{{".html", "text/html; charset=utf-8"},
                                                        {".htm", "text/html; charset=utf-8"},
                                                        {".css", "text/css; charset=utf-8"},
                                                        {".js", "text/javascript; charset=utf-8"},
                                                        {".mjs", "text/javascript; charset=utf-8"},
                                                        {".json", "application/json"},
                                                        {".map", "application/json"},
                                                        {".svg", "image/svg+xml"},
                                                        {".png", "image/png"},
                                                        {".jpg", "image/jpeg"},
                                                        {".jpeg", "image/jpeg"},
                                                        {".ico", "image/vnd.microsoft.icon"},
                                                        {".wasm", "application/wasm"},
                                                        {".txt", "text/plain; charset=utf-8"},
                                                        {".woff2", "font/woff2"},
                                                        {".webmanifest", "application/manifest+json"}};
  const auto it = types.find(lowercase(path.extension().string()));
  return it == types.end() ? "application/octet-stream" : it->second;
}

HttpReply staticFile(const std::filesystem::path& root, std::string_view target) {
  const auto decoded = percentDecode(target);
  if (!decoded || decoded->empty() || decoded->front() != '/' || decoded->find('\\') != std::string::npos)
    return textReply(400, "bad path\n");
  std::string relative = decoded->substr(1);
  if (!relative.empty() && relative.front() == '/') return textReply(400, "absolute path\n");
  std::filesystem::path path(relative);
  for (const auto& part : path)
    if (part == "..") return textReply(400, "'..' in path\n");
  if (relative.empty() || relative.back() == '/') path /= "index.html";
  std::error_code ec;
  const auto full = std::filesystem::weakly_canonical(root / path, ec);
  if (ec || !isUnder(full, root)) return textReply(403, "outside the static root\n");
  if (!std::filesystem::is_regular_file(full, ec)) return textReply(404, "not found\n");
  const auto size = std::filesystem::file_size(full, ec);
  if (ec || size > kMaxStaticFileBytes) return textReply(500, "file too large\n");
  std::ifstream in(full, std::ios::binary);
  std::string body(size, '\0');
  if (!in.read(body.data(), static_cast<std::streamsize>(size))) return textReply(500, "cannot read file\n");
  return textReply(200, std::move(body), mimeType(full));
}

} // namespace apbr::server
