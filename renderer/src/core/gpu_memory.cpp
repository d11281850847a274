#include "apbr/renderer/gpu_memory.hpp"

#include <spdlog/spdlog.h>

#include <algorithm>

namespace apbr::renderer {

const char* gpuMemoryUseName(GpuMemoryUse use) {
  switch (use) {
  case GpuMemoryUse::Bricks: return "bricks";
  case GpuMemoryUse::Particles: return "particles";
  case GpuMemoryUse::RenderTargets: return "render targets";
  case GpuMemoryUse::Meshes: return "meshes";
  case GpuMemoryUse::Scratch: return "scratch";
  case GpuMemoryUse::Count: break;
  }
  return "?";
}

GpuMemoryAccount::GpuMemoryAccount(std::string name, std::int64_t limitBytes, GpuMemoryAccount* parent)
    : name_(std::move(name)), parent_(parent), limit_(limitBytes) {
  APBR_CHECK(limitBytes >= 0, "a GPU memory limit cannot be negative");
}

GpuMemoryAccount::~GpuMemoryAccount() {
  // A destructor must not throw; a leak here is a defect worth shouting about.
  if (used_ != 0) spdlog::error("GPU memory account '{}' destroyed with {} bytes still charged", name_, used_);
}

bool GpuMemoryAccount::chargeChain(std::int64_t bytes) {
  {
    std::lock_guard lock(mutex_);
    if (used_ + bytes > limit_) return false;
    used_ += bytes;
    peak_ = std::max(peak_, used_);
  }
  if (parent_ && !parent_->chargeChain(bytes)) {
    std::lock_guard lock(mutex_);
    used_ -= bytes;
    return false;
  }
  return true;
}

void GpuMemoryAccount::releaseChain(std::int64_t bytes) {
  {
    std::lock_guard lock(mutex_);
    APBR_CHECK(used_ >= bytes, "GPU memory released twice in account '" + name_ + "'");
    used_ -= bytes;
  }
  if (parent_) parent_->releaseChain(bytes);
}

bool GpuMemoryAccount::tryCharge(GpuMemoryUse use, std::int64_t bytes) {
  APBR_CHECK(bytes >= 0 && use != GpuMemoryUse::Count, "invalid GPU memory charge");
  if (!chargeChain(bytes)) return false;
  std::lock_guard lock(mutex_);
  byUse_[static_cast<std::size_t>(use)] += bytes;
  return true;
}

void GpuMemoryAccount::charge(GpuMemoryUse use, std::int64_t bytes) {
  if (!tryCharge(use, bytes))
    throw GpuBudgetExceeded("GPU memory budget '" + name_ + "' exceeded: " + std::to_string(bytes) + " bytes of " +
                            gpuMemoryUseName(use) + " requested, " + std::to_string(available()) + " available");
}

void GpuMemoryAccount::release(GpuMemoryUse use, std::int64_t bytes) {
  {
    std::lock_guard lock(mutex_);
    auto& counter = byUse_[static_cast<std::size_t>(use)];
    APBR_CHECK(counter >= bytes, std::string("more ") + gpuMemoryUseName(use) + " released than charged in '" + name_ + "'");
    counter -= bytes;
  }
  releaseChain(bytes);
}

std::int64_t GpuMemoryAccount::limit() const {
  std::lock_guard lock(mutex_);
  return limit_;
}

void GpuMemoryAccount::setLimit(std::int64_t limitBytes) {
  APBR_CHECK(limitBytes >= 0, "a GPU memory limit cannot be negative");
  std::lock_guard lock(mutex_);
  limit_ = limitBytes;
}

std::int64_t GpuMemoryAccount::used() const {
  std::lock_guard lock(mutex_);
  return used_;
}

std::int64_t GpuMemoryAccount::used(GpuMemoryUse use) const {
  std::lock_guard lock(mutex_);
  return byUse_[static_cast<std::size_t>(use)];
}

std::int64_t GpuMemoryAccount::peak() const {
  std::lock_guard lock(mutex_);
  return peak_;
}

std::int64_t GpuMemoryAccount::available() const {
  std::int64_t own;
  {
    std::lock_guard lock(mutex_);
    own = std::max<std::int64_t>(0, limit_ - used_);
  }
  return parent_ ? std::min(own, parent_->available()) : own;
}

} // namespace apbr::renderer
