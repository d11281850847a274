// O-PBR particle generation, one invocation per cell of a batch of padded bricks: the GPU twin of
// particles::generateCell (renderer/src/particles/cell_sampler.hpp). Run twice per batch with the
// same inputs: countMode 1 writes each cell's kept count (and the batch's statistics), a prefix
// sum turns the counts into offsets, countMode 0 writes the particles at those offsets. Both runs
// are this one program, so they take the same decisions; the order of a set is then that of the
// CPU generator (brick, cell x fastest, draw), not that of atomics.
layout(local_size_x = APBR_GENERATE_GROUP) in;

layout(std430, binding = APBR_BINDING_PADDED_VOXELS) readonly buffer VoxelBlock { float voxels[]; };
// The C++ twin of the fixed part is GenerationBatchHeader (renderer/src/gl/shader_shared.hpp).
layout(std430, binding = APBR_BINDING_GENERATION_BATCH) buffer BatchBlock {
  uint cappedCells;
  uint candidatesLow; // 64-bit count of examined candidates, carried by hand
  uint candidatesHigh;
  uint unused;
  ivec4 slotOrigin[]; // first voxel of each slot's brick
} batch;
// Per cell: counts, then exclusive offsets.
layout(std430, binding = APBR_BINDING_CELL_COUNTS) buffer CountBlock { uint cellCounts[]; };
layout(std430, binding = APBR_BINDING_PARTICLES) writeonly buffer ParticleOutBlock { ParticleGpu outParticles[]; };

uniform int brickSize;
uniform int paddedEdge;
uniform uint cellCount;     // this batch's bricks * brickSize^3
uniform uint slotBase;      // the batch's first staging slot
uniform uint dispatchWidth; // work groups along x (the grid is 2D past 65535 groups)
uniform uint layerIndex;
uniform uint ensemble;
uniform uint seed;
uniform float meanScale;
uniform uint maxPerCell;
uniform uint maxCandidates;
uniform mat4 worldFromIndex;
uniform mat3 gradientToWorld;
uniform vec2 quantisation;
uniform uint countMode;
uniform uint outputBase;  // write mode: the batch's first particle index
uniform uint outputLimit; // write mode: indices from here on are dropped (the set cap)
uniform uint batchTotal;  // write mode: kept particles of the whole batch (the last cell's end)
uniform vec3 boxHigh;     // the box's far corner in index space (GenerationPlan::boxHigh)

uint currentSlot;
ivec3 currentOrigin;

float voxelAt(ivec3 g) {
  ivec3 l = g - currentOrigin;
  uint e = uint(paddedEdge);
  return voxels[currentSlot * e * e * e + (uint(l.z) * e + uint(l.y)) * e + uint(l.x)];
}

void main() {
  uint id = (gl_WorkGroupID.y * dispatchWidth + gl_WorkGroupID.x) * gl_WorkGroupSize.x + gl_LocalInvocationIndex;
  if (id >= cellCount) return;
  uint edge = uint(brickSize);
  uint perBrick = edge * edge * edge;
  currentSlot = slotBase + id / perBrick;
  uint local = id % perBrick;
  ivec3 brickBegin = batch.slotOrigin[currentSlot].xyz;
  ivec3 cell = brickBegin + ivec3(local % edge, (local / edge) % edge, local / (edge * edge));
  currentOrigin = brickBegin - OPBR_PADDING;

  uint allowed = 0u, base = 0u;
  if (countMode == 0u) {
    base = cellCounts[id];
    allowed = (id + 1u < cellCount ? cellCounts[id + 1u] : batchTotal) - base;
    base += outputBase;
    if (allowed == 0u) return;
  }
  uint kept = 0u, examined = 0u;
  bool capped = false;
  float lo, hi;
  if (all(lessThan(cell, gridDims)) && cellValueRange(cell, lo, hi)) {
    float majorantAlpha = tfMaxAlpha(layerIndex, lo, hi);
    float sigmaMax = extinction(layerIndex, majorantAlpha);
    // Past float's range (dtRef below about 1e-37) the thinning test inf < inf keeps nothing; there
    // it compares -ln(1 - a), where dtRef cancels (the CPU generator uses doubles instead).
    bool overflow = isinf(sigmaMax);
    float logMajorant = -log(1.0 - min(majorantAlpha, layers[layerIndex].maxAlpha));
    if (sigmaMax > 0.0) {
      RandomStream rng = randomStream(cellKey(cell, layerIndex, ensemble, seed));
      uint n = poissonCount(sigmaMax * meanScale, rng);
      uint limit = min(n, maxCandidates);
      capped = n > maxCandidates;
      vec3 corner = vec3(cell) - 0.5;
      for (uint j = 0u; j < limit; ++j) {
        float ux = uniform01(rng);
        float uy = uniform01(rng);
        float uz = uniform01(rng);
        float uKeep = uniform01(rng);
        examined = j + 1u;
        vec3 p = corner + vec3(ux, uy, uz);
        if (any(greaterThan(p, boxHigh))) continue; // a coarse level's voxel past level 0's box
        CellSample s = interpolateAt(p);
        if (!(s.weight > 0.0)) continue;
        if (overflow) {
          float logSample = -log(1.0 - min(tfAlpha(layerIndex, s.value), layers[layerIndex].maxAlpha));
          if (!(uKeep * logMajorant < logSample * s.weight)) continue;
        } else {
          float sigma = extinction(layerIndex, tfAlpha(layerIndex, s.value)) * s.weight;
          if (!(uKeep * sigmaMax < sigma)) continue;
        }
        if (kept == maxPerCell) {
          capped = true;
          break;
        }
        if (countMode == 0u) {
          if (kept == allowed) break; // cannot happen (same program, same inputs); never overrun the next cell
          uint index = base + kept;
          if (index < outputLimit) {
            vec3 normal;
            bool hasNormal = worldNormalAt(p, s.value, gradientToWorld, normal);
            outParticles[index].position = (worldFromIndex * vec4(p, 1.0)).xyz;
            outParticles[index].attributes = packParticleAttributes(quantiseScalar(s.value, quantisation), hasNormal, normal);
          }
        }
        ++kept;
      }
    }
  }
  if (countMode != 0u) {
    cellCounts[id] = kept;
    if (capped) atomicAdd(batch.cappedCells, 1u);
    if (examined > 0u) {
      uint before = atomicAdd(batch.candidatesLow, examined);
      if (before + examined < before) atomicAdd(batch.candidatesHigh, 1u);
    }
    return;
  }
  // Slots the count promised but this run did not fill (again: cannot happen) hold a NaN
  // position, which the projection skips.
  for (uint k = kept; k < allowed; ++k) {
    uint index = base + k;
    if (index < outputLimit) {
      outParticles[index].position = vec3(uintBitsToFloat(0x7fc00000u));
      outParticles[index].attributes = 0u;
    }
  }
}
