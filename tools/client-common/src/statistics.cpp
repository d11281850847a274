#include "apbr/client/statistics.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>
#include <vector>

namespace apbr::client {

double percentile(std::span<const double> values, double p) {
  if (values.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::vector<double> sorted(values.begin(), values.end());
  std::sort(sorted.begin(), sorted.end());
  const double rank = std::clamp(p, 0.0, 100.0) / 100.0 * double(sorted.size() - 1);
  const auto lo = static_cast<std::size_t>(std::floor(rank));
  const auto hi = std::min(lo + 1, sorted.size() - 1);
  return sorted[lo] + (rank - double(lo)) * (sorted[hi] - sorted[lo]);
}

std::string frameCsvHeader() {
  return "index,frame,request_id,command,command_type,path_frame,time_s,latency_ms,bytes,codec,width,height,renderer,step,"
         "ensembles,still,render_ms,encode_ms\n";
}

std::string frameCsvRow(const FrameRecord& frame, std::string_view commandType) {
  const auto& h = frame.header;
  std::ostringstream row;
  row.precision(6);
  row << frame.index << ',' << h.frame << ',';
  if (h.requestId)
    std::visit(
        [&](const auto& id) {
          if constexpr (std::is_same_v<std::decay_t<decltype(id)>, std::string>) {
            // RFC 4180 quoting: the id is the client's, and may hold commas or quotes.
            row << '"';
            for (char c : id) row << (c == '"' ? "\"\"" : std::string(1, c));
            row << '"';
          } else {
            row << id;
          }
        },
        *h.requestId);
  row << ',' << frame.command << ',' << commandType << ',' << frame.pathFrame << ',' << std::fixed << frame.seconds
      << std::defaultfloat << ',';
  if (frame.latencyMs) row << *frame.latencyMs;
  row << ',' << frame.messageBytes << ',' << protocol::wireName(h.codec) << ',' << h.width << ',' << h.height << ',' << protocol::wireName(h.renderer) << ','
      << h.step << ',' << h.ensembles << ',' << (h.still ? 1 : 0) << ',' << h.renderMs << ',' << h.encodeMs << '\n';
  return row.str();
}

} // namespace apbr::client
