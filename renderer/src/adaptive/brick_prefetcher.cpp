#include "adaptive/brick_prefetcher.hpp"

#include <algorithm>
#include <chrono>
#include <exception>
#include <set>
#include <spdlog/spdlog.h>
#include <string>

namespace apbr::renderer {

BrickPrefetcher::BrickPrefetcher(BrickCache& cache, std::size_t limit)
    : cache_(cache), limit_(limit), thread_([this] { run(); }) {}

BrickPrefetcher::~BrickPrefetcher() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
  }
  wake_.notify_all();
  thread_.join();
}

void BrickPrefetcher::request(std::vector<BrickKey> keys) {
  if (keys.size() > limit_) keys.resize(limit_); // the soonest needed come first
  {
    std::lock_guard lock(mutex_);
    queue_.assign(keys.begin(), keys.end());
    failureLogged_ = false;
  }
  wake_.notify_all();
}

void BrickPrefetcher::cancel() {
  {
    std::lock_guard lock(mutex_);
    queue_.clear();
  }
  progress_.notify_all();
}

bool BrickPrefetcher::waitIdle(double seconds, const std::function<bool()>& stop) {
  using Clock = std::chrono::steady_clock;
  const auto deadline = Clock::now() + std::chrono::duration_cast<Clock::duration>(
                                           std::chrono::duration<double>(std::max(0.0, seconds)));
  std::unique_lock lock(mutex_);
  const auto isIdle = [this] { return queue_.empty() && !reading_; };
  while (!isIdle()) {
    const auto now = Clock::now();
    if (now >= deadline) break;
    lock.unlock();
    const bool stopped = stop && stop();
    lock.lock();
    if (stopped) break;
    progress_.wait_until(lock, std::min(deadline, now + std::chrono::milliseconds(10)), isIdle);
  }
  return isIdle();
}

void BrickPrefetcher::run() {
  std::unique_lock lock(mutex_);
  for (;;) {
    wake_.wait(lock, [this] { return stop_ || !queue_.empty(); });
    if (stop_) return;
    const BrickKey key = queue_.front();
    queue_.pop_front();
    reading_ = true;
    lock.unlock();
    std::string failure;
    try {
      (void)cache_.get(key);
    } catch (const std::exception& e) {
      failure = e.what();
    }
    lock.lock();
    reading_ = false;
    progress_.notify_all();
    if (!failure.empty()) {
      spdlog::log(failureLogged_ ? spdlog::level::debug : spdlog::level::warn,
                  "brick prefetch of field {} step {} brick ({}, {}, {}) failed: {}", key.field, key.step, key.brick[0],
                  key.brick[1], key.brick[2], failure);
      failureLogged_ = true;
    }
  }
}

std::vector<BrickKey> prefetchKeys(const std::vector<std::int64_t>& visible, const std::vector<FieldLayer>& layers,
                                   std::int64_t step, const BrickGrid& grid) {
  std::set<std::size_t> fields;
  for (const FieldLayer& l : layers) fields.insert(l.field);
  std::vector<BrickKey> keys;
  std::set<std::int64_t> seen(visible.begin(), visible.end());
  std::vector<std::int64_t> order(visible.begin(), visible.end());
  const Index3 counts = grid.counts();
  for (std::int64_t b : visible) {
    const Index3 c = grid.fromLinear(b);
    for (std::int64_t dz = -1; dz <= 1; ++dz)
      for (std::int64_t dy = -1; dy <= 1; ++dy)
        for (std::int64_t dx = -1; dx <= 1; ++dx) {
          const Index3 n{c[0] + dx, c[1] + dy, c[2] + dz};
          if (n[0] < 0 || n[1] < 0 || n[2] < 0 || n[0] >= counts[0] || n[1] >= counts[1] || n[2] >= counts[2]) continue;
          if (seen.insert(grid.linear(n)).second) order.push_back(grid.linear(n));
        }
  }
  for (std::int64_t b : order)
    for (std::size_t f : fields) keys.push_back(BrickKey{f, step, grid.fromLinear(b)});
  return keys;
}

} // namespace apbr::renderer
