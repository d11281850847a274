#include "adaptive/step_generator.hpp"

#include <algorithm>
#include <exception>
#include <spdlog/spdlog.h>

namespace apbr::renderer {

StepGenerator::StepGenerator(Work work) : work_(std::move(work)), thread_([this] { run(); }) {}

StepGenerator::~StepGenerator() {
  {
    std::lock_guard lock(mutex_);
    stop_ = true;
    stale_ = true;
  }
  wake_.notify_all();
  thread_.join();
}

void StepGenerator::request(const ParticleSetSpec& spec, std::vector<std::int64_t> steps, bool again) {
  std::lock_guard lock(mutex_);
  if (!again && spec_ && spec_->signature == spec.signature && steps == steps_ && reported_.empty())
    return; // the same job

  reported_.clear(); // reported failures are tried again from this request on
  if (!spec_ || spec_->signature != spec.signature) {
    failed_.clear();
    completed_.clear();
  }
  // The step in progress is finished unless the spec changed: playback moves the list on every
  // frame, and a clock faster than the generator would otherwise drop every step half made and
  // never show a new one. Finishing costs at most one step's generation.
  const bool sameSpec = spec_ && spec_->signature == spec.signature;
  if (!sameSpec) stale_ = true;
  spec_ = spec;
  steps_ = std::move(steps);
  next_ = 0;
  wake_.notify_all();
}

void StepGenerator::cancel() {
  std::lock_guard lock(mutex_);
  steps_.clear();
  next_ = 0;
  stale_ = true;
}

std::vector<std::int64_t> StepGenerator::completed() const {
  std::lock_guard lock(mutex_);
  return {completed_.rbegin(), completed_.rend()};
}

std::optional<std::string> StepGenerator::takeFailure(std::int64_t step) {
  std::lock_guard lock(mutex_);
  const auto it = failed_.find(step);
  if (it == failed_.end()) return std::nullopt;
  std::string message = std::move(it->second);
  failed_.erase(it);
  reported_.insert(step);
  return message;
}

void StepGenerator::run() {
  std::unique_lock lock(mutex_);
  for (;;) {
    wake_.wait(lock, [this] { return stop_ || next_ < steps_.size(); });
    if (stop_) return;
    const ParticleSetSpec spec = *spec_;
    const std::int64_t step = steps_[next_++];
    // A failed step waits until its error is reported (takeFailure) and asked for again.
    if (failed_.contains(step) || reported_.contains(step)) continue;
    stale_ = false;
    lock.unlock();
    std::optional<std::string> error;
    bool done = false;
    try {
      work_(spec, step, stale_);
      done = !stale_;
    } catch (const std::exception& e) {
      error = e.what();
      spdlog::warn("particle prefetch of step {} failed: {}", step, e.what());
    }
    lock.lock();
    if (spec_ && spec_->signature == spec.signature) {
      if (error && failed_.size() < kFailedLimit) failed_[step] = *error;
      if (done) {
        std::erase(completed_, step);
        completed_.push_back(step);
        if (completed_.size() > kCompletedLimit) completed_.pop_front();
      }
    }
  }
}

} // namespace apbr::renderer
