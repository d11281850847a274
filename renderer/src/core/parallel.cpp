#include "core/parallel.hpp"

#include <algorithm>
#include <exception>
#include <mutex>
#include <thread>
#include <vector>

namespace apbr::renderer {

void runWorkers(int threads, const std::function<void(int, const std::atomic<bool>&)>& body) {
  std::atomic<bool> failed{false};
  std::exception_ptr firstError;
  std::mutex errorMutex;
  auto guarded = [&](int worker) {
    try {
      body(worker, failed);
    } catch (...) {
      const std::lock_guard lock(errorMutex);
      if (!firstError) firstError = std::current_exception();
      failed = true;
    }
  };
  {
    std::vector<std::jthread> pool; // joined on scope exit, also when a thread fails to start
    pool.reserve(static_cast<std::size_t>(std::max(threads - 1, 0)));
    try {
      for (int worker = 1; worker < threads; ++worker) pool.emplace_back(guarded, worker);
    } catch (...) {
      const std::lock_guard lock(errorMutex);
      if (!firstError) firstError = std::current_exception();
      failed = true;
    }
    if (!failed) guarded(0);
  }
  if (firstError) std::rethrow_exception(firstError);
}

int workerCount(int requested, long long maxUseful) {
  const long long n = requested > 0 ? requested : static_cast<long long>(std::thread::hardware_concurrency());
  return static_cast<int>(std::clamp<long long>(n, 1, std::max<long long>(maxUseful, 1)));
}

} // namespace apbr::renderer
