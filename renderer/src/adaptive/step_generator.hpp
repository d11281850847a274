#pragma once
// Playback's background work (adaptive_renderer.hpp, AdaptiveFrameRequest::playing): the particle
// sets of the steps to come, generated on a thread of their own so the frames never wait.
#include "adaptive/particle_sets.hpp"

#include <atomic>
#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <map>
#include <mutex>
#include <optional>
#include <set>
#include <string>
#include <thread>
#include <vector>

namespace apbr::renderer {

/// Generates the particle sets of upcoming steps into the particle cache on a background thread,
/// so playback finds them ready. One job at a time: request() replaces it (the newest request
/// wins; the step being generated is finished unless the spec changed, the rest of the old job
/// is dropped). A job holds at most prefetchSteps + 1 steps (the caller's bound), its sets go
/// to the cache (its byte limit bounds the memory), and a failed step is remembered (at most
/// kFailedLimit) so the frame asking for it reports the error instead of skipping it forever.
class StepGenerator {
public:
  using Work = std::function<void(const ParticleSetSpec&, std::int64_t step, const std::atomic<bool>& stale)>;
  static constexpr std::size_t kCompletedLimit = 64;
  static constexpr std::size_t kFailedLimit = 64;

  explicit StepGenerator(Work work);
  ~StepGenerator();
  StepGenerator(const StepGenerator&) = delete;
  StepGenerator& operator=(const StepGenerator&) = delete;

  /// `again`: walk the job even if it is the one given last (a step it made was evicted).
  void request(const ParticleSetSpec& spec, std::vector<std::int64_t> steps, bool again = false);
  void cancel();
  /// Steps finished by this job's spec, newest first.
  std::vector<std::int64_t> completed() const;
  /// The error of a failed step, once: the next request tries the step again (its file may be back).
  std::optional<std::string> takeFailure(std::int64_t step);

private:
  void run();

  Work work_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::optional<ParticleSetSpec> spec_;
  std::vector<std::int64_t> steps_; // the job: at most prefetchSteps + 1 (the caller's bound)
  std::size_t next_ = 0;
  std::atomic<bool> stale_{false};             // a newer job (or the end) came: drop the rest of this one
  std::deque<std::int64_t> completed_;         // at most kCompletedLimit
  std::map<std::int64_t, std::string> failed_; // at most kFailedLimit
  std::set<std::int64_t> reported_;            // failures taken since the last request (at most kFailedLimit)
  bool stop_ = false;
  std::thread thread_; // last: started once the members it reads exist
};

} // namespace apbr::renderer
