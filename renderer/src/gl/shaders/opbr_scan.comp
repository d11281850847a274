// Exclusive prefix sum of a batch's per-cell particle counts, in three modes: 0 scans each block
// of kBlock counts (APBR_SCAN_VALUES_PER_INVOCATION per invocation) in place and writes the
// block's total; 1 (one invocation: at most 16384 blocks, a few microseconds) scans the block
// totals and writes the grand total after them; 2 adds each block's offset to its counts.
layout(local_size_x = APBR_SCAN_GROUP) in;

layout(std430, binding = APBR_BINDING_CELL_COUNTS) buffer DataBlock { uint data[]; };
layout(std430, binding = APBR_BINDING_SCAN_BLOCK_SUMS) buffer BlockSumBlock {
  uint blockSums[]; // blockCount + 1 entries
};

const uint kGroup = uint(APBR_SCAN_GROUP);
const uint kPerInvocation = uint(APBR_SCAN_VALUES_PER_INVOCATION);
const uint kBlock = kGroup * kPerInvocation;

uniform uint count;
uniform uint blockCount;
uniform uint mode;

shared uint partial[APBR_SCAN_GROUP];

void main() {
  uint t = gl_LocalInvocationIndex;
  uint g = gl_WorkGroupID.x;
  uint base = g * kBlock + t * kPerInvocation;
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
    for (uint i = 0u; i < kPerInvocation; ++i)
      if (base + i < count) data[base + i] += offset;
    return;
  }
  uint v[APBR_SCAN_VALUES_PER_INVOCATION];
  uint sum = 0u;
  for (uint i = 0u; i < kPerInvocation; ++i) {
    v[i] = base + i < count ? data[base + i] : 0u;
    sum += v[i];
  }
  partial[t] = sum;
  barrier();
  // Hillis-Steele inclusive scan of the group's invocation sums.
  for (uint offset = 1u; offset < kGroup; offset <<= 1u) {
    uint add = t >= offset ? partial[t - offset] : 0u;
    barrier();
    partial[t] += add;
    barrier();
  }
  uint running = partial[t] - sum;
  for (uint i = 0u; i < kPerInvocation; ++i) {
    if (base + i < count) data[base + i] = running;
    running += v[i];
  }
  if (t == kGroup - 1u) blockSums[g] = partial[kGroup - 1u];
}
