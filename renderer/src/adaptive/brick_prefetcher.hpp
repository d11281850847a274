#pragma once
// The disk -> host half of a switch to I-PBR (adaptive_renderer.hpp): the bricks the visible ones
// read, fetched into the host cache on a background thread while O-PBR frames go on.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp" // FieldLayer

#include <condition_variable>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <mutex>
#include <thread>
#include <vector>

namespace apbr::renderer {

/// Reads bricks into the host cache on a background thread, so the chunked uploads of an I-PBR
/// switch find them there (disk -> host off the render thread). The queue holds at most `limit`
/// keys; request() replaces it (the newest view wins: stale reads are dropped on purpose). A
/// failed read is skipped: the render thread's own read of that brick reports it. The first
/// failure of a request is logged as a warning, the rest at debug level: a store that went away
/// fails every read, and one line says so as well as `limit` of them.
class BrickPrefetcher {
public:
  BrickPrefetcher(BrickCache& cache, std::size_t limit);
  ~BrickPrefetcher();
  BrickPrefetcher(const BrickPrefetcher&) = delete;
  BrickPrefetcher& operator=(const BrickPrefetcher&) = delete;

  /// Replaces the queue with the first `limit` keys (the soonest needed come first).
  void request(std::vector<BrickKey> keys);
  void cancel();
  /// Waits until the queue is empty and no read is in progress (idle), at most `seconds`, asking
  /// `stop` (if any) every 10 ms and returning early once it says true (a cancelled frame does
  /// not wait for the disk). Returns whether it is idle; 0 seconds only asks.
  bool waitIdle(double seconds, const std::function<bool()>& stop);

private:
  void run();

  BrickCache& cache_;
  std::size_t limit_;
  std::mutex mutex_;
  std::condition_variable wake_;
  std::condition_variable progress_; // a read ended (or the queue was replaced or cleared)
  bool reading_ = false;             // a read taken from the queue is in progress
  std::deque<BrickKey> queue_; // at most limit_ keys
  bool failureLogged_ = false; // since the newest request
  bool stop_ = false;
  std::thread thread_; // last: started once the members it reads exist
};

/// Bricks the visible ones read (themselves and their 26 neighbours, for the apron), each once,
/// visible ones first, for every field the layers draw: what a switch to I-PBR will ask the host
/// cache for.
std::vector<BrickKey> prefetchKeys(const std::vector<std::int64_t>& visible, const std::vector<FieldLayer>& layers,
                                   std::int64_t step, const BrickGrid& grid);

} // namespace apbr::renderer
