#pragma once
// One thread that runs tasks in the order posted: the server's histograms (they read every
// brick of a step, seconds for a large dataset that the network threads must not spend).
#include <condition_variable>
#include <deque>
#include <functional>
#include <mutex>
#include <thread>

namespace apbr::server {

class BackgroundThread {
public:
  BackgroundThread();
  ~BackgroundThread(); // stop()
  BackgroundThread(const BackgroundThread&) = delete;
  BackgroundThread& operator=(const BackgroundThread&) = delete;

  /// Queues `task`. The queue is bounded by its users: each session has at most one task in it.
  /// After stop() nothing is queued.
  void post(std::function<void()> task);
  /// Abandons the queued tasks, lets the running one finish and joins. Idempotent.
  void stop();

private:
  void run();

  std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<std::function<void()>> tasks_;
  bool stopping_ = false;
  std::thread thread_; // last: starts after everything above exists
};

} // namespace apbr::server
