// Counter-based random numbers: the GLSL twin of renderer/src/core/random.hpp (keep identical).
uint pcgHash(uint v) {
  uint state = v * 747796405u + 2891336453u;
  uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
  return (word >> 22u) ^ word;
}

uint hashKey(uint a, uint b, uint c, uint d) { return pcgHash(d ^ pcgHash(c ^ pcgHash(b ^ pcgHash(a)))); }

struct RandomStream {
  uint key;
  uint counter;
};

RandomStream randomStream(uint key) { return RandomStream(key, 0u); }

uint nextBits(inout RandomStream s) { return pcgHash(s.key ^ pcgHash(s.counter++)); }

// Uniform in [0, 1) with 24 bits, as on the CPU.
float uniform01(inout RandomStream s) { return float(nextBits(s) >> 8) * (1.0 / 16777216.0); }
