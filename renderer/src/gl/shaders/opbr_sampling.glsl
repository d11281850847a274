// Particle generation's sampling, the GLSL twin of renderer/src/particles/cell_sampler.hpp: keep
// the two identical, statement for statement (the CPU/GPU agreement test checks it). Expects the
// includer to define voxelAt (a padded brick's voxel, NaN where missing) and the defines
// OPBR_PTRS_MIN_MEAN, OPBR_INVERSION_LIMIT and OPBR_PTRS_TRIES from generation_plan.hpp.
uniform ivec3 gridDims;

float voxelAt(ivec3 globalVoxel);

const float kInfinity = uintBitsToFloat(0x7f800000u);

struct CellStencil {
  ivec3 lo;
  ivec3 hi;
  vec3 fraction;
};

CellStencil cellStencil(vec3 p) {
  CellStencil s;
  for (int a = 0; a < 3; ++a) {
    int last = gridDims[a] - 1;
    float q = p[a] > 0.0 ? min(p[a], float(last)) : 0.0;
    int lo = min(int(floor(q)), last);
    s.lo[a] = lo;
    s.hi[a] = min(lo + 1, last);
    s.fraction[a] = s.hi[a] == lo ? 0.0 : q - float(lo);
  }
  return s;
}

struct CellSample {
  float value;
  float weight;
};

float lerpAt(float a, float b, float f) { return a + f * (b - a); }

CellSample interpolateAt(vec3 p) {
  CellStencil s = cellStencil(p);
  float v[8];
  bool allValid = true;
  float lo = kInfinity, hi = -kInfinity;
  for (int c = 0; c < 8; ++c) {
    v[c] = voxelAt(ivec3((c & 1) != 0 ? s.hi.x : s.lo.x, (c & 2) != 0 ? s.hi.y : s.lo.y, (c & 4) != 0 ? s.hi.z : s.lo.z));
    if (isnan(v[c])) {
      allValid = false;
    } else {
      lo = min(lo, v[c]);
      hi = max(hi, v[c]);
    }
  }
  float fx = s.fraction.x, fy = s.fraction.y, fz = s.fraction.z;
  float value = 0.0, weight = 0.0;
  if (allValid) {
    float c00 = lerpAt(v[0], v[1], fx), c10 = lerpAt(v[2], v[3], fx);
    float c01 = lerpAt(v[4], v[5], fx), c11 = lerpAt(v[6], v[7], fx);
    value = lerpAt(lerpAt(c00, c10, fy), lerpAt(c01, c11, fy), fz);
    weight = 1.0;
  } else {
    float sum = 0.0;
    for (int c = 0; c < 8; ++c) {
      if (isnan(v[c])) continue;
      float w = ((c & 1) != 0 ? fx : 1.0 - fx) * ((c & 2) != 0 ? fy : 1.0 - fy) * ((c & 4) != 0 ? fz : 1.0 - fz);
      sum += w * v[c];
      weight += w;
    }
    if (!(weight > 0.0)) return CellSample(0.0, 0.0);
    value = sum / weight;
  }
  return CellSample(clamp(value, lo, hi), min(weight, 1.0));
}

bool worldNormalAt(vec3 p, float centre, mat3 gradientToWorld, out vec3 normal) {
  vec3 g = vec3(0.0);
  for (int a = 0; a < 3; ++a) {
    vec3 plus = p, minus = p;
    plus[a] += 1.0;
    minus[a] -= 1.0;
    CellSample fp = interpolateAt(plus);
    CellSample fm = interpolateAt(minus);
    bool vp = fp.weight > 0.0, vm = fm.weight > 0.0;
    g[a] = vp && vm ? 0.5 * (fp.value - fm.value) : vp ? fp.value - centre : vm ? centre - fm.value : 0.0;
  }
  vec3 world = gradientToWorld * g;
  float len = length(world);
  normal = vec3(0.0);
  if (!(len > 0.0) || isinf(len) || isnan(len)) return false;
  normal = world / len;
  return true;
}

bool cellValueRange(ivec3 c, out float lo, out float hi) {
  lo = kInfinity;
  hi = -kInfinity;
  for (int dz = -1; dz <= 1; ++dz)
    for (int dy = -1; dy <= 1; ++dy)
      for (int dx = -1; dx <= 1; ++dx) {
        float v = voxelAt(clamp(c + ivec3(dx, dy, dz), ivec3(0), gridDims - 1));
        if (isnan(v)) continue;
        lo = min(lo, v);
        hi = max(hi, v);
      }
  return lo <= hi;
}

// TransferFunction::maxAlpha: the largest alpha over [lo, hi], at an end or a control point inside.
float tfMaxAlpha(uint layer, float lo, float hi) {
  if (isnan(lo) || isnan(hi)) return 0.0;
  float m = max(tfAlpha(layer, lo), tfAlpha(layer, hi));
  uint b = layers[layer].opacityBegin, n = layers[layer].opacityCount;
  for (uint i = 0u; i < n; ++i) {
    vec2 p = opacityPoints[b + i];
    if (p.x >= lo && p.x <= hi) m = max(m, p.y);
  }
  return m;
}

const float kLogFactorial[10] = float[10](0.0, 0.0, 0.69314718, 1.79175947, 3.17805383, 4.78749174, 6.57925121,
                                          8.52516136, 10.6046029, 12.8018275);

float logFactorial(float k) {
  if (k < 10.0) return kLogFactorial[int(k)];
  float x = k + 1.0;
  return (x - 0.5) * log(x) - x + 0.91893853 + 1.0 / (12.0 * x) - 1.0 / (360.0 * x * x * x);
}

// A count from a float, saturating at 2^32 - 1 (cell_sampler.hpp's saturatingCount): uint() of a
// float past 2^32 is undefined, and the densest cells came out empty.
uint saturatingCount(float k) {
  if (!(k > 0.0)) return 0u;
  return k < 4294967040.0 ? uint(k) : 0xFFFFFFFFu; // the largest float below 2^32
}

// Poisson(mean): inversion below OPBR_PTRS_MIN_MEAN, Hoermann's PTRS above (see cell_sampler.hpp).
uint poissonCount(float mean, inout RandomStream rng) {
  if (!(mean > 0.0)) return 0u;
  if (isinf(mean)) return 0xFFFFFFFFu; // no finite draw: saturate, drawing nothing
  if (mean < OPBR_PTRS_MIN_MEAN) {
    float u = uniform01(rng);
    float p = exp(-mean);
    float cumulative = p;
    int k = 0;
    while (u >= cumulative && k < OPBR_INVERSION_LIMIT) {
      ++k;
      p *= mean / float(k);
      cumulative += p;
    }
    return uint(k);
  }
  float slam = sqrt(mean), loglam = log(mean);
  float b = 0.931 + 2.53 * slam;
  float a = -0.059 + 0.02483 * b;
  float invAlpha = 1.1239 + 1.1328 / (b - 3.4);
  float vr = 0.9277 - 3.6224 / (b - 2.0);
  for (int i = 0; i < OPBR_PTRS_TRIES; ++i) {
    float u = uniform01(rng) - 0.5;
    float v = uniform01(rng);
    float us = 0.5 - abs(u);
    if (!(us > 0.0)) continue;
    float k = floor((2.0 * a / us + b) * u + mean + 0.43);
    if (us >= 0.07 && v <= vr) return saturatingCount(k);
    if (k < 0.0 || (us < 0.013 && v > us)) continue;
    if (log(v) + log(invAlpha) - log(a / (us * us) + b) <= -mean + k * loglam - logFactorial(k)) return saturatingCount(k);
  }
  return saturatingCount(floor(mean + 0.5));
}

// generation_plan.hpp's cellKey: the 64-bit linear cell index as two words.
uint cellKey(ivec3 cell, uint layer, uint ensemble, uint seed) {
  uint inner = uint(cell.z) * uint(gridDims.y) + uint(cell.y); // < 2^32: checked by makeGenerationPlan
  uint high, low;
  umulExtended(inner, uint(gridDims.x), high, low);
  uint carry;
  low = uaddCarry(low, uint(cell.x), carry);
  high += carry;
  return hashKey(low, high ^ (layer << 24), ensemble, seed);
}
