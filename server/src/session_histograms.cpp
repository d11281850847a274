// Histograms of a session (README 5.10): computed on the server's histogram thread through the
// open dataset's histogram cache, one job of the session at a time, answered in request order.
#include "apbr/bridge/errors.hpp"
#include "apbr/bridge/translate.hpp"
#include "apbr/renderer/histogram.hpp"
#include "session_controller.hpp"

namespace apbr::server {

void SessionController::sendHistogram(const protocol::RequestId& id, std::size_t field, std::int64_t step, int bins) {
  if (histograms_.size() >= kMaxPendingHistograms)
    throw protocol::ProtocolError(
        protocol::ErrorCode::RateLimited,
        "histogram_request: " + std::to_string(histograms_.size()) + " histograms already pending, dropped", id);
  histograms_.push_back({id, dataset_, field, step, bins});
  if (histograms_.size() == 1) startHistogram();
}

void SessionController::startHistogram() {
  state_.histogramThread().post([post = transport_.post(), job = histograms_.front(), this] {
    auto result = computeHistogram(job);
    post([this, result = std::move(result)]() mutable { onHistogram(std::move(result)); });
  });
}

SessionController::HistogramResult SessionController::computeHistogram(const HistogramJob& job) {
  HistogramResult result;
  result.id = job.id;
  try {
    // Computed once per open dataset: the renderer library takes an integer field's step from the
    // store's value counts, else reads it through the dataset's host brick cache, which keeps the
    // bricks for the renders that follow where the store has one level (a multiscale store's
    // level 0 is read without being kept: histogram.hpp).
    const auto computed = job.dataset->histograms.get(
        {job.field, job.step, job.bins},
        [&] { return renderer::computeHistogram(job.dataset->cache, job.field, job.step, job.bins); }, result.cached);
    result.histogram = bridge::toProtocol(job.dataset->store.info().fields[job.field].name, job.step, computed);
  } catch (...) {
    const auto failure = bridge::toProtocolError(std::current_exception(), job.id);
    result.code = failure.code();
    result.error = failure.what();
  }
  return result;
}

void SessionController::onHistogram(HistogramResult result) {
  histograms_.pop_front();
  if (result.histogram) (result.cached ? state_.metrics().histogramsCached : state_.metrics().histogramsComputed)++;
  if (transport_.closing()) return;
  if (result.histogram)
    sendMessage(result.id, std::move(*result.histogram));
  else
    replyError(result.code, "histogram: " + result.error, result.id);
  if (!histograms_.empty()) startHistogram();
}

} // namespace apbr::server
