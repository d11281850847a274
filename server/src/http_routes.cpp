#include "http_routes.hpp"

#include "apbr/protocol/json_codec.hpp"
#include "static_files.hpp"

#include <spdlog/spdlog.h>

namespace apbr::server {

HttpReply route(SharedState& state, bool get, const RequestHeaders& request) {
  if (!get) return textReply(405, "only GET\n");
  const auto path = request.target.substr(0, request.target.find('?'));
  if (path == "/healthz") return textReply(200, "ok\n");
  if (path == "/metrics" || path.starts_with("/api/")) {
    if (const auto refusal = state.checkAccess(request)) {
      state.metrics().refuse(refusal->reason);
      spdlog::warn("http {} refused ({}): {}", path, refusalName(refusal->reason), refusal->message);
      return textReply(refusal->httpStatus, std::string(refusalName(refusal->reason)) + ": " + refusal->message + "\n");
    }
  }
  if (path == "/metrics") return textReply(200, state.metricsText(), "text/plain; version=0.0.4");
  if (path == "/api/datasets")
    return textReply(200, protocol::serialize(protocol::ServerMessage{{}, state.catalog().datasets()}),
                     "application/json");
  return staticFile(state.staticRoot(), path);
}

} // namespace apbr::server
