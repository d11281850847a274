#include "access.hpp"

#include "paths.hpp"

namespace apbr::server {

namespace {

/// "host:port" in lower case, with `defaultPort` where the authority names none ("[::1]:80" kept
/// as is; IPv6 literals carry their brackets in both Host and Origin).
std::string authorityWithPort(std::string_view authority, std::string_view defaultPort) {
  std::string a = lowercase(authority);
  const auto bracket = a.rfind(']');
  const auto colon = a.rfind(':');
  const bool hasPort = colon != std::string::npos && (bracket == std::string::npos || colon > bracket);
  return hasPort ? a : a + ":" + std::string(defaultPort);
}

} // namespace

bool originAllowed(std::string_view origin, std::string_view host, const std::vector<std::string>& allowed) {
  if (origin.empty()) return true;
  const std::string given = lowercase(origin);
  for (const auto& entry : allowed)
    if (entry == "*" || lowercase(entry) == given) return true;
  const auto scheme = given.find("://");
  if (scheme == std::string::npos || host.empty()) return false; // "null" (a sandboxed or file page)
  const std::string_view name = std::string_view(given).substr(0, scheme);
  const std::string_view authority = std::string_view(given).substr(scheme + 3);
  if (authority.empty() || authority.find('/') != std::string_view::npos) return false;
  const std::string_view port = name == "https" ? "443" : "80";
  return authorityWithPort(authority, port) == authorityWithPort(host, port);
}

bool constantTimeEqual(std::string_view presented, std::string_view expected) {
  unsigned char difference = presented.size() == expected.size() ? 0 : 1;
  for (std::size_t i = 0; i < expected.size(); ++i) {
    const unsigned char p = i < presented.size() ? static_cast<unsigned char>(presented[i]) : 0;
    difference |= static_cast<unsigned char>(p ^ static_cast<unsigned char>(expected[i]));
  }
  return difference == 0;
}

std::optional<std::string> queryParameter(std::string_view target, std::string_view name) {
  const auto question = target.find('?');
  if (question == std::string_view::npos) return std::nullopt;
  std::string_view query = target.substr(question + 1);
  while (!query.empty()) {
    const auto amp = query.find('&');
    const auto pair = query.substr(0, amp);
    const auto eq = pair.find('=');
    if (pair.substr(0, eq) == name)
      return eq == std::string_view::npos ? std::optional<std::string>(std::string())
                                          : percentDecode(pair.substr(eq + 1));
    if (amp == std::string_view::npos) break;
    query.remove_prefix(amp + 1);
  }
  return std::nullopt;
}

std::optional<AccessRefusal> checkAccess(const RequestHeaders& request, const std::vector<std::string>& allowedOrigins,
                                         const std::string& token) {
  if (!originAllowed(request.origin, request.host, allowedOrigins))
    return AccessRefusal{Refusal::Origin, protocol::ErrorCode::OriginNotAllowed, 403,
                         "origin '" + std::string(request.origin.substr(0, 256)) +
                             "' is not allowed: not this server's own origin and not in allowed_origins"};
  if (token.empty()) return std::nullopt;
  std::optional<std::string> presented;
  const std::string_view bearer = "bearer ";
  const auto authorization = request.authorization;
  if (authorization.size() > bearer.size() && lowercase(authorization.substr(0, bearer.size())) == bearer)
    presented = std::string(authorization.substr(bearer.size()));
  else
    presented = queryParameter(request.target, "token");
  if (!presented)
    return AccessRefusal{Refusal::Unauthorized, protocol::ErrorCode::Unauthorized, 401,
                         "a token is required: send 'Authorization: Bearer TOKEN' or add ?token=TOKEN to the URL"};
  if (!constantTimeEqual(*presented, token))
    return AccessRefusal{Refusal::Unauthorized, protocol::ErrorCode::Unauthorized, 401,
                         "the token is not the server's"};
  return std::nullopt;
}

std::string_view firstForwardedAddress(std::string_view header) {
  // The first entry is the client as the first proxy saw it. That holds only when the proxy in
  // front sets the header itself rather than appending to the client's (ingress-nginx does,
  // unless use-forwarded-headers is on): otherwise a client could put any address first.
  auto first = header.substr(0, header.find(','));
  while (!first.empty() && first.front() == ' ') first.remove_prefix(1);
  while (!first.empty() && first.back() == ' ') first.remove_suffix(1);
  return first;
}

bool AddressCounter::claim(const std::string& address) {
  std::lock_guard lock(mutex_);
  auto& connections = counts_[address];
  if (connections >= max_) {
    if (connections == 0) counts_.erase(address);
    return false;
  }
  ++connections;
  return true;
}

void AddressCounter::release(const std::string& address) {
  std::lock_guard lock(mutex_);
  const auto it = counts_.find(address);
  if (it != counts_.end() && --it->second <= 0) counts_.erase(it);
}

int AddressCounter::count(const std::string& address) const {
  std::lock_guard lock(mutex_);
  const auto it = counts_.find(address);
  return it == counts_.end() ? 0 : it->second;
}

} // namespace apbr::server
