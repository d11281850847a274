#pragma once
// Figures the client tools report: latency percentiles and the per-frame CSV.
#include "apbr/client/session.hpp"

#include <span>
#include <string>

namespace apbr::client {

/// The p-th percentile (0 <= p <= 100) by linear interpolation between closest ranks (the
/// "R-7" definition of NumPy's default); NaN for no values.
double percentile(std::span<const double> values, double p);

/// The CSV of apbr-client: one row per frame received.
std::string frameCsvHeader();
std::string frameCsvRow(const FrameRecord& frame, std::string_view commandType);

} // namespace apbr::client
