#pragma once
// Access control (server/README.md "Security"): the token, the origin check, and the WebSocket
// connections counted per client address. No Beast: the transport hands in the few headers.
#include "apbr/protocol/errors.hpp"
#include "metrics.hpp"

#include <map>
#include <mutex>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace apbr::server {

/// What the access checks read of an HTTP request (an upgrade to /ws included).
struct RequestHeaders {
  std::string_view target; // path and query, as sent
  std::string_view origin; // empty: none (a tool)
  std::string_view host;
  std::string_view authorization;
};

/// Why a request to a guarded endpoint (/ws, /api/*, /metrics) is refused.
struct AccessRefusal {
  Refusal reason = Refusal::Unauthorized;
  protocol::ErrorCode code = protocol::ErrorCode::Unauthorized;
  int httpStatus = 401;
  std::string message; // names the problem, never the token presented
};

/// The origin first (a refused page learns nothing about the token), then the token when
/// `token` is not empty (Authorization: Bearer, else ?token=).
std::optional<AccessRefusal> checkAccess(const RequestHeaders& request, const std::vector<std::string>& allowedOrigins,
                                         const std::string& token);

/// A page of this origin may use the server: no Origin (a tool, not a browser), one in the
/// allow-list, "*" in it, or the server's own origin (its host:port is the request's Host),
/// which is what stops another site's page from opening sessions in the name of a user who can
/// reach the server (cross-site WebSocket hijacking).
bool originAllowed(std::string_view origin, std::string_view host, const std::vector<std::string>& allowed);

/// Equal strings, in a time that depends on the expected string's length only, so that a client
/// cannot find the token a character at a time by timing the replies.
bool constantTimeEqual(std::string_view presented, std::string_view expected);

/// One query parameter of a request target, percent-decoded; nothing when absent or malformed.
std::optional<std::string> queryParameter(std::string_view target, std::string_view name);

/// The first entry of an X-Forwarded-For header, spaces trimmed (empty when there is none).
std::string_view firstForwardedAddress(std::string_view header);

/// WebSocket connections at once per client address (max_sessions_per_address). The map holds
/// only addresses with a live connection, so it is bounded by the connections. Thread-safe.
class AddressCounter {
public:
  explicit AddressCounter(int maxPerAddress) : max_(maxPerAddress) {}
  /// Counts a connection; false (nothing counted) when the address already has the maximum.
  bool claim(const std::string& address);
  void release(const std::string& address);
  int count(const std::string& address) const;
  int limit() const { return max_; }

private:
  const int max_;
  mutable std::mutex mutex_;
  std::map<std::string, int> counts_;
};

} // namespace apbr::server
