#pragma once
// The one map from exceptions to protocol error codes (protocol/README.md 10), for every place
// that turns a failure into an error reply: the session's dispatcher, its scripts, histograms,
// and the render worker.
#include "apbr/protocol/errors.hpp"

#include <exception>

namespace apbr::bridge {

/// `error` as a protocol error: a ProtocolError as it is (its request id, or `id` when it has
/// none); renderer::GpuBudgetExceeded -> budget_exceeded; renderer::DataError -> data_error;
/// renderer::RequestError -> bad_value; anything else -> internal. The message is what() of the
/// exception; `id` is the request it answers.
protocol::ProtocolError toProtocolError(const std::exception_ptr& error, const protocol::RequestId& id = {});

} // namespace apbr::bridge
