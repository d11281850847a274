#include "apbr/bridge/image_budget.hpp"

#include <algorithm>
#include <cmath>

namespace apbr::bridge {

namespace {

// The formats' sizes as the back ends allocate them (renderer/src/cpu/progressive_cpu_backend.cpp
// ensureAccumulation; renderer/src/gl ensemble_accumulator.cpp, opbr_pass.cpp, mesh_pass.cpp).
constexpr std::int64_t kAccumulationBytes = 4 * 4 + 4; // RGBA32F sum + R32F depth
constexpr std::int64_t kOpbrTargetBytes = 4 + 4;       // R32UI depth keys + R32UI winners
constexpr std::int64_t kMeshTargetBytes = 16 + 4 + 4;  // RGBA32F colour + R32F distance + DEPTH32F
// The CPU O-PBR projection's per-pixel buffers for the frame (renderer/src/cpu/opbr_projector.cpp
// projectParticles, charged as Scratch): the rays' six float columns, the resolve's RGBA32F
// sum, float depth and 64-bit depth keys.
constexpr std::int64_t kCpuProjectionBytes = 6 * 4 + 16 + 4 + 8;

} // namespace

std::int64_t imageBytesPerPixel(BackEnd backEnd) {
  if (backEnd == BackEnd::Cpu) return kAccumulationBytes + kCpuProjectionBytes;
  return kAccumulationBytes + kOpbrTargetBytes + kMeshTargetBytes;
}

std::int64_t largestImagePixels(std::int64_t budgetBytes, std::optional<BackEnd> backEnd) {
  const std::int64_t perPixel =
      backEnd ? imageBytesPerPixel(*backEnd)
              : std::max(imageBytesPerPixel(BackEnd::Cpu), imageBytesPerPixel(BackEnd::Gl));
  const auto share = static_cast<std::int64_t>(std::floor(static_cast<double>(std::max<std::int64_t>(budgetBytes, 0)) *
                                                          kImageShareOfBudget));
  return share / perPixel;
}

} // namespace apbr::bridge
