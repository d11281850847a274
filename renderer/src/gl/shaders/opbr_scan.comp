// Exclusive prefix sum of a batch's per-cell particle counts, in three modes: 0 scans each block
// of 1024 counts in place and writes the block's total; 1 (one invocation: at most 16384 blocks,
// a few microseconds) scans the block totals and writes the grand total after them; 2 adds each
// block's offset to its counts.
layout(local_size_x = 256) in;

layout(std430, binding = 5) buffer DataBlock { uint data[]; };
layout(std430, binding = 0) buffer BlockSumBlock { uint blockSums[]; }; // blockCount + 1 entries

uniform uint count;
uniform uint blockCount;
uniform uint mode;

shared uint partial[256];

void main() {
  uint t = gl_LocalInvocationIndex;
  uint g = gl_WorkGroupID.x;
  uint base = g * 1024u + t * 4u;
  if (mode == 1u) {
    if (g != 0u || t != 0u) return;
    uint sum = 0u;
    for (uint b = 0u; b < blockCount; ++b) {
      uint v = blockSums[b];
      blockSums[b] = sum;
      sum += v;
    }
    blockSums[blockCount] = sum;
    return;
  }
  if (mode == 2u) {
    uint offset = blockSums[g];
    for (uint i = 0u; i < 4u; ++i)
      if (base + i < count) data[base + i] += offset;
    return;
  }
  uint v[4];
  uint sum = 0u;
  for (uint i = 0u; i < 4u; ++i) {
    v[i] = base + i < count ? data[base + i] : 0u;
    sum += v[i];
  }
  partial[t] = sum;
  barrier();
  // Hillis-Steele inclusive scan of the 256 thread sums.
  for (uint offset = 1u; offset < 256u; offset <<= 1u) {
    uint add = t >= offset ? partial[t - offset] : 0u;
    barrier();
    partial[t] += add;
    barrier();
  }
  uint running = partial[t] - sum;
  for (uint i = 0u; i < 4u; ++i) {
    if (base + i < count) data[base + i] = running;
    running += v[i];
  }
  if (t == 255u) blockSums[g] = partial[255];
}
