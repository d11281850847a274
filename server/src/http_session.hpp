#pragma once
// One HTTP connection (Beast's http_session): requests to the routes, or the upgrade of /ws to
// a WebSocket session after the access checks.
#include "beast.hpp"
#include "shared_state.hpp"

#include <memory>

namespace apbr::server {

/// Runs an HTTP connection on `socket`: TLS (HTTPS and WSS only) when `tls` is not null.
void startHttpSession(tcp::socket&& socket, std::shared_ptr<SharedState> state, ssl::context* tls);

} // namespace apbr::server
