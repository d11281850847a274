#pragma once
// The HTTP routes (server/README.md HTTP): /healthz, /metrics, /api/datasets, static files. No
// Beast: the HTTP session hands in the request's method, target and the headers access reads.
#include "access.hpp"
#include "http_reply.hpp"
#include "shared_state.hpp"

namespace apbr::server {

/// The reply to a request that is not a WebSocket upgrade. `get`: the method is GET (nothing
/// else is served). A refused request to /metrics or /api/* is counted and logged here.
HttpReply route(SharedState& state, bool get, const RequestHeaders& request);

} // namespace apbr::server
