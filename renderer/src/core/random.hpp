#pragma once
// Counter-based random numbers for the renderers: every value is a pure function of its key
// (cell or pixel, ensemble, frame, seed) and a counter, so results are reproducible and
// independent across threads, cells and pixels, with no generator state to share or race
// (DESIGN.md 2). The GLSL twin is renderer/src/gl/shaders/random.glsl; both must stay identical,
// so CPU and GPU particle generation draw the same numbers for the same key.
#include <cstdint>

namespace apbr::renderer {

/// PCG-RXS-M-XS as a hash (Jarzynski & Olano, "Hash Functions for GPU Rendering", JCGT 9(3),
/// 2020): the best quality per cost among 32-bit single-word hashes they tested.
constexpr std::uint32_t pcgHash(std::uint32_t v) {
  const std::uint32_t state = v * 747796405u + 2891336453u;
  const std::uint32_t word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
  return (word >> 22u) ^ word;
}

/// Chains the hash over a four-word key (Jarzynski & Olano's recommended way to hash tuples).
constexpr std::uint32_t hashKey(std::uint32_t a, std::uint32_t b, std::uint32_t c, std::uint32_t d) {
  return pcgHash(d ^ pcgHash(c ^ pcgHash(b ^ pcgHash(a))));
}

/// Uniform random numbers for one key: value i is hash(key ^ hash(i)).
class RandomStream {
public:
  constexpr explicit RandomStream(std::uint32_t key) : key_(key) {}
  constexpr std::uint32_t nextBits() { return pcgHash(key_ ^ pcgHash(counter_++)); }
  /// Uniform in [0, 1) with 24 bits: exactly representable in float on CPU and GPU alike.
  constexpr float uniform() { return static_cast<float>(nextBits() >> 8) * 0x1.0p-24f; }

private:
  std::uint32_t key_;
  std::uint32_t counter_ = 0;
};

} // namespace apbr::renderer
