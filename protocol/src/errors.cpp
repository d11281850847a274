#include "apbr/protocol/errors.hpp"

#include <array>
#include <utility>

namespace apbr::protocol {

namespace {

constexpr std::array<std::pair<ErrorCode, std::string_view>, 21> kErrorCodes{{
    {ErrorCode::BadJson, "bad_json"},
    {ErrorCode::TooLarge, "too_large"},
    {ErrorCode::UnknownType, "unknown_type"},
    {ErrorCode::UnknownField, "unknown_field"},
    {ErrorCode::MissingField, "missing_field"},
    {ErrorCode::BadValue, "bad_value"},
    {ErrorCode::OutOfRange, "out_of_range"},
    {ErrorCode::VersionMismatch, "version_mismatch"},
    {ErrorCode::HelloRequired, "hello_required"},
    {ErrorCode::DuplicateHello, "duplicate_hello"},
    {ErrorCode::NotOpen, "not_open"},
    {ErrorCode::UnknownDataset, "unknown_dataset"},
    {ErrorCode::BudgetExceeded, "budget_exceeded"},
    {ErrorCode::RateLimited, "rate_limited"},
    {ErrorCode::ServerFull, "server_full"},
    {ErrorCode::IdleTimeout, "idle_timeout"},
    {ErrorCode::ShuttingDown, "shutting_down"},
    {ErrorCode::DataError, "data_error"},
    {ErrorCode::Internal, "internal"},
    {ErrorCode::Unauthorized, "unauthorized"},
    {ErrorCode::OriginNotAllowed, "origin_not_allowed"},
}};

constexpr std::array<ErrorCode, kErrorCodes.size()> kAllCodes = [] {
  std::array<ErrorCode, kErrorCodes.size()> codes{};
  for (std::size_t i = 0; i < kErrorCodes.size(); ++i) codes[i] = kErrorCodes[i].first;
  return codes;
}();

} // namespace

std::string_view wireName(ErrorCode code) {
  for (const auto& [value, name] : kErrorCodes)
    if (value == code) return name;
  return "internal"; // only an out-of-range enum value gets here
}

std::optional<ErrorCode> errorCodeFromName(std::string_view name) {
  for (const auto& [value, text] : kErrorCodes)
    if (text == name) return value;
  return std::nullopt;
}

std::span<const ErrorCode> allErrorCodes() { return kAllCodes; }

bool isFatal(ErrorCode code) {
  return code == ErrorCode::VersionMismatch || code == ErrorCode::ServerFull || code == ErrorCode::IdleTimeout ||
         code == ErrorCode::ShuttingDown || code == ErrorCode::Unauthorized || code == ErrorCode::OriginNotAllowed;
}

CloseCode closeCodeOf(ErrorCode code) {
  switch (code) {
  case ErrorCode::Unauthorized:
  case ErrorCode::OriginNotAllowed:
  case ErrorCode::ServerFull:
  case ErrorCode::VersionMismatch:
    return CloseCode::Policy;
  case ErrorCode::TooLarge:
    return CloseCode::TooBig;
  case ErrorCode::BadJson:
    return CloseCode::Unsupported; // fatal only for a binary frame
  case ErrorCode::ShuttingDown:
    return CloseCode::GoingAway;
  default:
    return CloseCode::Normal;
  }
}

ProtocolError::ProtocolError(ErrorCode code, const std::string& message, RequestId requestId)
    : std::runtime_error(message), code_(code), requestId_(std::move(requestId)) {}

} // namespace apbr::protocol
