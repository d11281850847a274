#pragma once
// Counter-based random numbers for the synthetic scene: each value is a pure function of
// (seed, object, purpose), so nothing depends on the order or the thread in which values are drawn
// and there is no generator state to share (DESIGN.md 2, "one shared random generator raced by
// threads" is a defect we avoid).
#include <cstdint>

namespace apbr::renderer::synth {

/// What a random number is for; part of the key so two uses of one object never correlate.
enum class Purpose : std::uint64_t {
  PositionX = 1,
  Radius,
  Azimuth,
  JefferyPhase,
  TiltSine,
  Size,
  Margination,
};

/// SplitMix64's finaliser (Steele, Lea & Flood, "Fast splittable pseudorandom number generators",
/// OOPSLA 2014): a bijection on 64 bits with full avalanche, so distinct keys give unrelated values.
constexpr std::uint64_t mix64(std::uint64_t z) {
  z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ULL;
  z = (z ^ (z >> 27)) * 0x94d049bb133111ebULL;
  return z ^ (z >> 31);
}

/// One 64-bit value per key. The golden-ratio increments keep a zero key from mapping to zero.
constexpr std::uint64_t counterHash(std::uint64_t seed, std::uint64_t object, Purpose purpose) {
  std::uint64_t h = mix64(seed + 0x9e3779b97f4a7c15ULL);
  h = mix64(h ^ (object + 0x3c6ef372fe94f82aULL));
  return mix64(h ^ static_cast<std::uint64_t>(purpose));
}

/// Uniform in [0, 1): the top 53 bits as a double's mantissa.
constexpr double unitUniform(std::uint64_t seed, std::uint64_t object, Purpose purpose) {
  return static_cast<double>(counterHash(seed, object, purpose) >> 11) * 0x1.0p-53;
}

} // namespace apbr::renderer::synth
