// I-PBR (DESIGN.md 2): one invocation per pixel marches the pixel's ray through the resident
// bricks with the CPU reference's sampling rule (renderer/src/reference/reference_renderer.cpp,
// rules 1-9) and adds this ensemble's premultiplied RGBA into the accumulator's sum.
// IPBR_EXPECTED selects the expected estimator (the samples composited front to back: no volume
// variance); without it, the stochastic one (the first Bernoulli birth gives the pixel).
// Composed after shared.glsl, random.glsl and shading.glsl.
layout(local_size_x = 8, local_size_y = 8) in;

layout(rgba32f, binding = 0) uniform image2D sumImage;
layout(r32f, binding = 1) writeonly uniform image2D depthImage;
layout(rgba32f, binding = 2) readonly uniform image2D surfaceColourImage;   // MeshPass colour
layout(r32f, binding = 3) readonly uniform image2D surfaceDistanceImage;    // MeshPass ray distance
layout(binding = 0) uniform sampler3D atlases[8];                          // kMaxAtlases

// The C++ twin is BrickTableHeader in renderer/src/gl/brick_residency.hpp.
layout(std430, binding = 5) readonly buffer BrickTableBlock {
  ivec4 brickGrid;            // bricks per axis, brick size
  ivec4 slotExtent;           // texels per slot per axis, atlas count
  vec4 atlasScale[8];         // x: voxel value of a texel of 1.0
  uint layerSlotBase[32];     // per layer: start of its field's slot entries in `entries`
  vec4 layerValueRange[32];   // per layer: the TF's value range (where -Inf / +Inf voxels go)
  ivec4 entries[];            // per brick: x the occupied-and-resident layer mask; then per field and brick:
                              // (atlas or -1, texel offset from a grid voxel to its slot texel)
} bricks;

#ifndef IPBR_ATLAS_COUNT
#define IPBR_ATLAS_COUNT 8
#endif
const int kEmptySlot = -1;
#define IPBR_INFINITY uintBitsToFloat(0x7F800000u)

// Bit tests rather than isnan/isinf, which fast-math compilers may fold away.
bool isMissing(float v) { return (floatBitsToUint(v) & 0x7FFFFFFFu) > 0x7F800000u; }
bool isInfinite(float v) { return (floatBitsToUint(v) & 0x7FFFFFFFu) == 0x7F800000u; }

// One layer's field in one brick: where its slot is and how to read it.
struct SlotRef {
  uint atlas;
  ivec3 origin;     // texel of grid voxel 0 as if the slot were a whole-grid texture
  float scale;      // texel -> voxel value
  float infLow;     // where -Inf and +Inf voxels clamp to: the TF's value range (as the reference)
  float infHigh;
};

struct FieldSample {
  float value;
  float weight;     // trilinear weight of the valid corners (1: all hold data, 0: none)
};

// Corner c = dx + 2 dy + 4 dz of the 2x2x2 block at texel t. Samplers may be indexed only by a
// dynamically uniform expression, and the atlas may differ between pixels: hence the tests.
#define IPBR_FETCH_CORNERS(s)                              \
  v[0] = texelFetch(s, t, 0).r;                            \
  v[1] = texelFetch(s, t + ivec3(1, 0, 0), 0).r;           \
  v[2] = texelFetch(s, t + ivec3(0, 1, 0), 0).r;           \
  v[3] = texelFetch(s, t + ivec3(1, 1, 0), 0).r;           \
  v[4] = texelFetch(s, t + ivec3(0, 0, 1), 0).r;           \
  v[5] = texelFetch(s, t + ivec3(1, 0, 1), 0).r;           \
  v[6] = texelFetch(s, t + ivec3(0, 1, 1), 0).r;           \
  v[7] = texelFetch(s, t + ivec3(1, 1, 1), 0).r

// Programs are built for the number of atlases in use (IPBR_ATLAS_COUNT), so the usual single
// atlas costs no test at all.
void fetchCorners(uint atlas, ivec3 t, out float v[8]) {
#if IPBR_ATLAS_COUNT > 1
  if (atlas == 1u) { IPBR_FETCH_CORNERS(atlases[1]); return; }
#endif
#if IPBR_ATLAS_COUNT > 2
  if (atlas == 2u) { IPBR_FETCH_CORNERS(atlases[2]); return; }
#endif
#if IPBR_ATLAS_COUNT > 3
  if (atlas == 3u) { IPBR_FETCH_CORNERS(atlases[3]); return; }
#endif
#if IPBR_ATLAS_COUNT > 4
  if (atlas == 4u) { IPBR_FETCH_CORNERS(atlases[4]); return; }
#endif
#if IPBR_ATLAS_COUNT > 5
  if (atlas == 5u) { IPBR_FETCH_CORNERS(atlases[5]); return; }
#endif
#if IPBR_ATLAS_COUNT > 6
  if (atlas == 6u) { IPBR_FETCH_CORNERS(atlases[6]); return; }
#endif
#if IPBR_ATLAS_COUNT > 7
  if (atlas == 7u) { IPBR_FETCH_CORNERS(atlases[7]); return; }
#endif
  IPBR_FETCH_CORNERS(atlases[0]);
}

// Trilinear interpolation at index point q with float weights (hardware filtering uses 8-bit
// weights on many GPUs), missing corners dropped and the rest renormalised, as
// reference::interpolate. The slot's apron repeats the edge voxels, which gives the reference's
// clamp of q to [0, dims - 1]: beyond the last voxel centre both corners hold the edge value.
FieldSample interpolate(SlotRef s, vec3 q, out float v[8]) {
  vec3 base = floor(q);
  vec3 f = q - base;
  fetchCorners(s.atlas, s.origin + ivec3(base), v);
  bool allValid = true;
  float lo = IPBR_INFINITY, hi = -IPBR_INFINITY;
  for (int c = 0; c < 8; ++c) {
    float x = v[c] * s.scale;
    if (isMissing(x)) {
      allValid = false;
    } else {
      if (isInfinite(x)) x = x > 0.0 ? s.infHigh : s.infLow;
      lo = min(lo, x);
      hi = max(hi, x);
    }
    v[c] = x;
  }
  float value = 0.0, weight = 0.0;
  if (allValid) {
    // a + f (b - a), as the reference: equal corners give exactly their value, so a constant
    // field has exactly zero gradient.
    float c00 = v[0] + f.x * (v[1] - v[0]), c10 = v[2] + f.x * (v[3] - v[2]);
    float c01 = v[4] + f.x * (v[5] - v[4]), c11 = v[6] + f.x * (v[7] - v[6]);
    float c0 = c00 + f.y * (c10 - c00), c1 = c01 + f.y * (c11 - c01);
    value = c0 + f.z * (c1 - c0);
    weight = 1.0;
  } else {
    float sum = 0.0;
    for (int c = 0; c < 8; ++c) {
      if (isMissing(v[c])) continue;
      float w = ((c & 1) != 0 ? f.x : 1.0 - f.x) * ((c & 2) != 0 ? f.y : 1.0 - f.y) * ((c & 4) != 0 ? f.z : 1.0 - f.z);
      sum += w * v[c];
      weight += w;
    }
    if (!(weight > 0.0)) return FieldSample(0.0, 0.0);
    value = sum / weight;
  }
  return FieldSample(clamp(value, lo, hi), min(weight, 1.0));
}

FieldSample interpolate(SlotRef s, vec3 q) {
  float v[8];
  return interpolate(s, q, v);
}

// Rule 5: central differences of the interpolated field at -+1 voxel per index axis, one-sided
// where a side has no valid voxel. Every read stays in the slot's apron.
vec3 indexGradient(SlotRef s, vec3 p, float centre) {
  vec3 g = vec3(0.0);
  for (int a = 0; a < 3; ++a) {
    vec3 e = vec3(0.0);
    e[a] = 1.0;
    FieldSample fp = interpolate(s, p + e), fm = interpolate(s, p - e);
    bool vp = fp.weight > 0.0, vm = fm.weight > 0.0;
    g[a] = vp && vm ? 0.5 * (fp.value - fm.value) : vp ? fp.value - centre : vm ? centre - fm.value : 0.0;
  }
  return g;
}

// The 24 voxels the six difference stencils add to the 2x2x2 block at texel t: along x the
// slices x = -1 and 2 (entry c: x side c & 1, y (c >> 1) & 1, z c >> 2), along y the rows
// y = -1 and 2 (x c & 1, side (c >> 1) & 1, z c >> 2), along z the layers z = -1 and 2 (x c & 1,
// y (c >> 1) & 1, side c >> 2).
#define IPBR_FETCH_APRON(s)                                                                            \
  for (int c = 0; c < 8; ++c) {                                                                       \
    ivec3 bit = ivec3(c & 1, (c >> 1) & 1, c >> 2), side = 3 * bit - 1;                             \
    ex[c] = texelFetch(s, t + ivec3(side.x, bit.y, bit.z), 0).r;                                      \
    ey[c] = texelFetch(s, t + ivec3(bit.x, side.y, bit.z), 0).r;                                      \
    ez[c] = texelFetch(s, t + ivec3(bit.x, bit.y, side.z), 0).r;                                      \
  }

void fetchApron(uint atlas, ivec3 t, out float ex[8], out float ey[8], out float ez[8]) {
#if IPBR_ATLAS_COUNT > 1
  if (atlas == 1u) { IPBR_FETCH_APRON(atlases[1]); return; }
#endif
#if IPBR_ATLAS_COUNT > 2
  if (atlas == 2u) { IPBR_FETCH_APRON(atlases[2]); return; }
#endif
#if IPBR_ATLAS_COUNT > 3
  if (atlas == 3u) { IPBR_FETCH_APRON(atlases[3]); return; }
#endif
#if IPBR_ATLAS_COUNT > 4
  if (atlas == 4u) { IPBR_FETCH_APRON(atlases[4]); return; }
#endif
#if IPBR_ATLAS_COUNT > 5
  if (atlas == 5u) { IPBR_FETCH_APRON(atlases[5]); return; }
#endif
#if IPBR_ATLAS_COUNT > 6
  if (atlas == 6u) { IPBR_FETCH_APRON(atlases[6]); return; }
#endif
#if IPBR_ATLAS_COUNT > 7
  if (atlas == 7u) { IPBR_FETCH_APRON(atlases[7]); return; }
#endif
  IPBR_FETCH_APRON(atlases[0]);
}

float lerp1(float a, float b, float t) { return a + t * (b - a); }
float lerp2(float a00, float a10, float a01, float a11, vec2 t) { return lerp1(lerp1(a00, a10, t.x), lerp1(a01, a11, t.x), t.y); }

// The same central differences from the 32 voxels they share (the block's corners v, as
// interpolate() left them, and the 24 apron voxels) instead of six separate interpolations of
// eight: each side value is a bilinear slice mix with the sample's own fractions. False where a
// voxel is missing: the caller then takes indexGradient(), which handles one-sided differences.
bool sharedGradient(SlotRef s, vec3 p, float v[8], out vec3 g) {
  vec3 base = floor(p), f = p - base;
  float ex[8], ey[8], ez[8];
  fetchApron(s.atlas, s.origin + ivec3(base), ex, ey, ez);
  bool valid = true;
  for (int c = 0; c < 8; ++c) {
    float x = ex[c] * s.scale, y = ey[c] * s.scale, z = ez[c] * s.scale;
    valid = valid && !isMissing(x) && !isMissing(y) && !isMissing(z) && !isMissing(v[c]);
    ex[c] = isInfinite(x) ? (x > 0.0 ? s.infHigh : s.infLow) : x;
    ey[c] = isInfinite(y) ? (y > 0.0 ? s.infHigh : s.infLow) : y;
    ez[c] = isInfinite(z) ? (z > 0.0 ? s.infHigh : s.infLow) : z;
  }
  g = vec3(0.0);
  if (!valid) return false;
  // Along x: bilinear in (y, z) at the slices x = -1, 0, 1, 2, then the two lerps in x.
  float xm = lerp2(ex[0], ex[2], ex[4], ex[6], f.yz), x0 = lerp2(v[0], v[2], v[4], v[6], f.yz);
  float x1 = lerp2(v[1], v[3], v[5], v[7], f.yz), x2 = lerp2(ex[1], ex[3], ex[5], ex[7], f.yz);
  g.x = 0.5 * (lerp1(x1, x2, f.x) - lerp1(xm, x0, f.x));
  float ym = lerp2(ey[0], ey[1], ey[4], ey[5], f.xz), y0 = lerp2(v[0], v[1], v[4], v[5], f.xz);
  float y1 = lerp2(v[2], v[3], v[6], v[7], f.xz), y2 = lerp2(ey[2], ey[3], ey[6], ey[7], f.xz);
  g.y = 0.5 * (lerp1(y1, y2, f.y) - lerp1(ym, y0, f.y));
  float zm = lerp2(ez[0], ez[1], ez[2], ez[3], f.xy), z0 = lerp2(v[0], v[1], v[2], v[3], f.xy);
  float z1 = lerp2(v[4], v[5], v[6], v[7], f.xy), z2 = lerp2(ez[4], ez[5], ez[6], ez[7], f.xy);
  g.z = 0.5 * (lerp1(z1, z2, f.z) - lerp1(zm, z0, f.z));
  return true;
}

// Rule 4 for one layer at index point p of a segment of length h: false where it adds nothing
// (unoccupied brick: alpha exactly 0, BrickOccupancy; no valid corner; zero alpha). The
// extinction is computed only when `withSigma` (the stochastic march needs it only at a birth).
bool sampleLayer(uint layer, uint mask, int brick, vec3 p, float h, bool withSigma, out float a, out float sigma,
                 out float value, out SlotRef slot, out float corners[8]) {
  a = 0.0;
  sigma = 0.0;
  value = 0.0;
  if ((mask & (1u << layer)) == 0u) return false;
  ivec4 entry = bricks.entries[int(bricks.layerSlotBase[layer]) + brick];
  // Not reached: BrickResidency clears the layer's mask bit where its field's brick is not
  // resident, which happens only outside the frustum, where no sample of a pixel's ray lies.
  if (entry.x == kEmptySlot) return false;
  slot.atlas = uint(entry.x);
  slot.origin = entry.yzw;
  slot.scale = bricks.atlasScale[entry.x].x;
  slot.infLow = bricks.layerValueRange[layer].x;
  slot.infHigh = bricks.layerValueRange[layer].y;
  FieldSample fs = interpolate(slot, p, corners);
  if (!(fs.weight > 0.0)) return false;
  float alphaTf = tfAlpha(layer, fs.value);
  // The valid weight scales the extinction (the medium thins towards missing voxels).
  a = correctedAlpha(layer, alphaTf, fs.weight * h);
  if (!(a > 0.0)) return false;
  if (withSigma) sigma = extinction(layer, alphaTf) * fs.weight;
  value = fs.value;
  return true;
}

vec3 shadedColour(uint layer, SlotRef slot, vec3 p, float value, float corners[8], mat3 gradientToWorld, vec3 direction) {
  vec3 c = tfColour(layer, value);
  if (frame.keys.w == 0u) return c;
  vec3 g;
  if (!sharedGradient(slot, p, corners, g)) g = indexGradient(slot, p, value);
  return shade(c, gradientToWorld * g, direction);
}

void main() {
  ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
  if (pixel.x >= frame.image.x || pixel.y >= frame.image.y) return;
  vec3 origin, direction;
  pixelRay(vec2(pixel) + 0.5, origin, direction);
  float tFar = (frame.limits.x - frame.forward.w) / dot(direction, frame.forward.xyz); // Camera::farDistance
  float tSurface = imageLoad(surfaceDistanceImage, pixel).r; // +inf: no surviving surface
  bool hasSurface = !isInfinite(tSurface);

  // Rule 2: the box [-0.5, dims - 0.5] in index space; the map is affine, so t is unchanged.
  vec3 o = (frame.indexFromWorld * vec4(origin, 1.0)).xyz;
  vec3 d = mat3(frame.indexFromWorld) * direction;
  vec3 boxLow = vec3(-0.5), boxHigh = frame.gridDims.xyz - 0.5;
  float tIn = -IPBR_INFINITY, tOut = IPBR_INFINITY;
  for (int a = 0; a < 3; ++a) {
    if (d[a] == 0.0) {
      if (o[a] < boxLow[a] || o[a] > boxHigh[a]) tOut = -IPBR_INFINITY;
      continue;
    }
    float t1 = (boxLow[a] - o[a]) / d[a], t2 = (boxHigh[a] - o[a]) / d[a];
    tIn = max(tIn, min(t1, t2));
    tOut = min(tOut, max(t1, t2));
  }
  float from = max(tIn, 0.0);
  // The surviving surface is opaque in this ensemble: the volume ends there.
  float to = min(min(tOut, tFar), hasSurface ? tSurface : IPBR_INFINITY);
  // f_world(x) = f_index(M^-1 x) => grad_world = M^-T grad_index.
  mat3 gradientToWorld = transpose(mat3(frame.indexFromWorld));

  float transmittance = 1.0;
  bool terminated = false;
  float depth = IPBR_INFINITY;
#ifdef IPBR_EXPECTED
  vec3 colourSum = vec3(0.0);
  float opacity = 0.0; // summed directly, as the reference: 1 - T cancels for thin media
#else
  bool born = false;
  int bornSample = 0, bornBrick = 0, bornLayers = 0;
  uint bornMask = 0u;
  vec3 bornPoint = vec3(0.0), bornColour = vec3(0.0);
  uint key = hashKey(uint(pixel.x), uint(pixel.y), uint(frame.image.z) ^ (frame.keys.y << 16), frame.keys.x);
#endif

  int layerCount = frame.image.w;
  float h = 0.0; // the segment length
  if (layerCount > 0 && to > from) {
    // Rule 3: n equal segments, one sample at each midpoint standing for its segment.
    float dt = frame.gridDims.w;
    int n = max(1, int(ceil((to - from) / dt)));
    h = (to - from) / float(n);
    int brickSize = bricks.brickGrid.w;
    ivec3 counts = bricks.brickGrid.xyz;
    vec3 brickScale = vec3(1.0 / float(brickSize));
    vec3 lastVoxel = frame.gridDims.xyz - 1.0;
    // The current brick and the region of points p whose clamped lower corner lies in it
    // (open towards the grid's faces): a sample inside it needs no new look-up.
    int brick = -1;
    uint mask = 0u;
    vec3 regionLow = vec3(0.0), regionHigh = vec3(-1.0);
    float exitT = 0.0;
    for (int k = 0; k < n;) {
      float tMid = from + (float(k) + 0.5) * h;
      vec3 p = clamp(o + tMid * d, boxLow, boxHigh);
      if (any(lessThan(p, regionLow)) || any(greaterThanEqual(p, regionHigh))) {
        // floor((v + 0.5) / S) for an integer voxel v: the half keeps the float product off the
        // integer boundaries, so no integer division is needed.
        vec3 b = floor((clamp(floor(p), vec3(0.0), lastVoxel) + 0.5) * brickScale);
        ivec3 ib = ivec3(b);
        brick = (ib.z * counts.y + ib.y) * counts.x + ib.x;
        mask = uint(bricks.entries[brick].x);
        vec3 low = b * float(brickSize), high = low + float(brickSize);
        bvec3 first = equal(ib, ivec3(0)), last = equal(ib, counts - 1);
        regionLow = mix(low, vec3(-1e30), first);
        regionHigh = mix(high, vec3(1e30), last);
        if (mask == 0u) {
          // Where the ray leaves the region.
          exitT = IPBR_INFINITY;
          for (int a = 0; a < 3; ++a) {
            if (d[a] > 0.0 && !last[a]) exitT = min(exitT, (high[a] - o[a]) / d[a]);
            if (d[a] < 0.0 && !first[a]) exitT = min(exitT, (low[a] - o[a]) / d[a]);
          }
        }
      }
      if (mask == 0u) {
        // Empty under every layer: every sample here has alpha exactly 0 (BrickOccupancy). Jump
        // in whole segments, so sample positions (and the RNG counters) stay those of a full
        // march; to the last midpoint before the exit, so rounding can make us re-test one
        // sample but never drop one.
        int next = isInfinite(exitT) ? n : int(min(floor((exitT - from) / h - 0.5), float(n)));
        k = max(k + 1, next);
        continue;
      }
      float segmentTransmittance = 1.0, singleAlpha = 0.0;
      int contributing = 0;
#ifdef IPBR_EXPECTED
      float sumSigma = 0.0;
      vec3 sumSigmaColour = vec3(0.0), sumColour = vec3(0.0), singleColour = vec3(0.0);
#endif
      for (int i = 0; i < layerCount; ++i) {
        float a, sigma, value, corners[8];
        SlotRef slot;
#ifdef IPBR_EXPECTED
        if (!sampleLayer(uint(i), mask, brick, p, h, layerCount > 1, a, sigma, value, slot, corners)) continue;
#else
        if (!sampleLayer(uint(i), mask, brick, p, h, false, a, sigma, value, slot, corners)) continue;
#endif
        segmentTransmittance *= 1.0 - a;
        singleAlpha = a;
        ++contributing;
#ifdef IPBR_EXPECTED
        sumSigma += sigma;
        vec3 c = shadedColour(uint(i), slot, p, value, corners, gradientToWorld, direction);
        sumSigmaColour += sigma * c;
        sumColour += c;
        singleColour = c;
#endif
      }
      if (contributing > 0) {
        // Independent media in one segment: alpha = 1 - prod(1 - a_i); one layer keeps its own
        // a_i without the rounding of 1 - (1 - a).
        float alpha = contributing == 1 ? singleAlpha : 1.0 - segmentTransmittance;
#ifdef IPBR_EXPECTED
        vec3 colour = contributing == 1 ? singleColour
                      : sumSigma > 0.0 ? sumSigmaColour / sumSigma : sumColour / float(contributing);
        float before = opacity, t0 = transmittance;
        float w = t0 * alpha;
        colourSum += w * colour;
        opacity += w;
        if (isInfinite(depth) && before < 0.5 && opacity >= 0.5) {
          // Rule 8: inside the segment T falls as T0 exp(-sigma s) with exp(-sigma h) = 1 - alpha.
          float s = 0.0;
          if (alpha < 1.0) {
            s = h * log(1.0 - (0.5 - before) / t0) / log(1.0 - alpha);
            s = isMissing(s) || isInfinite(s) ? 0.0 : clamp(s, 0.0, h);
          }
          depth = from + float(k) * h + s;
        }
#else
        // Counters 2k and 2k + 1: keyed on the sample, not on how many were tested, so skipping
        // empty bricks draws the same numbers as a full march.
        RandomStream birth = RandomStream(key, 2u * uint(k));
        if (uniform01(birth) < alpha) {
          // The colour is found after the loop, once per ray rather than inside the march.
          born = true;
          bornSample = k;
          bornPoint = p;
          bornBrick = brick;
          bornMask = mask;
          bornLayers = contributing;
          depth = tMid;
          break;
        }
#endif
        transmittance *= segmentTransmittance;
        // Early termination (rule 7): what is left changes the pixel by less than the threshold.
        if (transmittance <= 0.0 || transmittance < frame.limits.y) {
          terminated = true;
          break;
        }
      }
      ++k;
    }
  }

#ifndef IPBR_EXPECTED
  if (born) {
    // The birth belongs to layer i with probability sigma_i / sum sigma (equal shares when every
    // sigma rounds to 0): in expectation the colour is the reference's mix.
    RandomStream pickStream = RandomStream(key, 2u * uint(bornSample) + 1u);
    float u = uniform01(pickStream), sumSigma = 0.0;
    for (int i = 0; i < layerCount && bornLayers > 1; ++i) {
      float a, sigma, value, corners[8];
      SlotRef slot;
      if (sampleLayer(uint(i), bornMask, bornBrick, bornPoint, h, true, a, sigma, value, slot, corners)) sumSigma += sigma;
    }
    float pick = u * (sumSigma > 0.0 ? sumSigma : float(bornLayers)), cumulative = 0.0;
    for (int i = 0; i < layerCount; ++i) {
      float a, sigma, value, corners[8];
      SlotRef slot;
      if (!sampleLayer(uint(i), bornMask, bornBrick, bornPoint, h, true, a, sigma, value, slot, corners)) continue;
      cumulative += sumSigma > 0.0 ? sigma : 1.0;
      if (pick < cumulative || --bornLayers == 0) {
        bornColour = shadedColour(uint(i), slot, bornPoint, value, corners, gradientToWorld, direction);
        break;
      }
    }
  }
#endif

  vec4 rgba;
#ifdef IPBR_EXPECTED
  if (!terminated && hasSurface) { // the surviving surface is opaque in this ensemble
    vec3 surface = imageLoad(surfaceColourImage, pixel).rgb;
    if (isInfinite(depth) && opacity < 0.5) depth = tSurface;
    rgba = vec4(colourSum + transmittance * surface, opacity + transmittance);
  } else { // the reference composites only the background behind a terminated ray
    rgba = vec4(colourSum, opacity) + transmittance * frame.background;
  }
#else
  if (born) {
    rgba = vec4(bornColour, 1.0);
  } else if (!terminated && hasSurface) {
    rgba = vec4(imageLoad(surfaceColourImage, pixel).rgb, 1.0);
    depth = tSurface;
  } else {
    rgba = frame.background;
  }
#endif
  imageStore(sumImage, pixel, imageLoad(sumImage, pixel) + rgba);
  imageStore(depthImage, pixel, vec4(depth));
}
