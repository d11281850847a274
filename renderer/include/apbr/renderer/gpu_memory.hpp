#pragma once
// GPU memory accounting. Every GPU buffer and texture the renderer allocates is charged to an
// account before it is created and released when it is destroyed, so the budget figures in the
// stats are exact, not estimates (DESIGN.md 3).
#include "apbr/renderer/errors.hpp"

#include <array>
#include <cstdint>
#include <mutex>
#include <string>

namespace apbr::renderer {

enum class GpuMemoryUse : std::uint8_t { Bricks, Particles, RenderTargets, Meshes, Scratch, Count };
const char* gpuMemoryUseName(GpuMemoryUse use);

/// An allocation the budget does not allow. Callers fall back (fewer ensembles, O-PBR, coarser
/// particles) and say so; nothing has been allocated when this is thrown.
class GpuBudgetExceeded : public RequestError {
public:
  using RequestError::RequestError;
};

/// A byte budget with per-use counters. Accounts nest: a session's account has the server's as
/// parent, and a charge must fit every account up the chain. Thread-safe. It accounts whatever memory
/// the back end holds for rendering: device memory on the GL back end, host memory on the CPU one.
class GpuMemoryAccount {
public:
  GpuMemoryAccount(std::string name, std::int64_t limitBytes, GpuMemoryAccount* parent = nullptr);
  ~GpuMemoryAccount(); // checks everything charged was released
  GpuMemoryAccount(const GpuMemoryAccount&) = delete;
  GpuMemoryAccount& operator=(const GpuMemoryAccount&) = delete;

  /// Charges `bytes` or throws GpuBudgetExceeded naming the account, the request and what is left.
  void charge(GpuMemoryUse use, std::int64_t bytes);
  bool tryCharge(GpuMemoryUse use, std::int64_t bytes);
  void release(GpuMemoryUse use, std::int64_t bytes);

  std::int64_t limit() const;
  void setLimit(std::int64_t limitBytes); // may fall below what is used: later charges then fail
  std::int64_t used() const;
  std::int64_t used(GpuMemoryUse use) const;
  /// What may still be charged here, taking every parent's limit into account.
  std::int64_t available() const;
  std::int64_t peak() const;
  const std::string& name() const { return name_; }

private:
  bool chargeChain(std::int64_t bytes);
  void releaseChain(std::int64_t bytes);

  std::string name_;
  GpuMemoryAccount* parent_;
  mutable std::mutex mutex_;
  std::int64_t limit_;
  std::int64_t used_ = 0;
  std::int64_t peak_ = 0;
  std::array<std::int64_t, static_cast<std::size_t>(GpuMemoryUse::Count)> byUse_{};
};

} // namespace apbr::renderer
