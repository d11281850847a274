#include "apbr/bridge/errors.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/gpu_memory.hpp"

namespace apbr::bridge {

protocol::ProtocolError toProtocolError(const std::exception_ptr& error, const protocol::RequestId& id) {
  using protocol::ErrorCode;
  try {
    std::rethrow_exception(error);
  } catch (const protocol::ProtocolError& e) {
    return protocol::ProtocolError(e.code(), e.what(), e.requestId() ? e.requestId() : id);
  } catch (const renderer::GpuBudgetExceeded& e) { // before RequestError, its base
    return protocol::ProtocolError(ErrorCode::BudgetExceeded, e.what(), id);
  } catch (const renderer::DataError& e) {
    return protocol::ProtocolError(ErrorCode::DataError, e.what(), id);
  } catch (const renderer::RequestError& e) {
    return protocol::ProtocolError(ErrorCode::BadValue, e.what(), id);
  } catch (const std::exception& e) {
    return protocol::ProtocolError(ErrorCode::Internal, e.what(), id);
  } catch (...) {
    return protocol::ProtocolError(ErrorCode::Internal, "unknown error", id);
  }
}

} // namespace apbr::bridge
