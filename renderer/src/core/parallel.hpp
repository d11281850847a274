#pragma once
// The one way the renderer runs work on several CPU threads.
#include <atomic>
#include <functional>

namespace apbr::renderer {

/// Runs body(worker, failed) for worker 0..threads-1 (worker 0 on the calling thread, the others
/// on std::jthreads), waits for all, then rethrows the first exception any worker threw. `failed`
/// turns true as soon as one throws, so the others can stop early; results already written by
/// the others are the caller's to discard. A thread that cannot be started ends the run the same
/// way (its std::system_error is rethrown after the started workers have finished).
void runWorkers(int threads, const std::function<void(int worker, const std::atomic<bool>& failed)>& body);

/// `requested` threads, or all cores for 0, clamped to [1, maxUseful].
int workerCount(int requested, long long maxUseful);

} // namespace apbr::renderer
