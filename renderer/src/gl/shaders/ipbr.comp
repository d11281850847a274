// I-PBR (DESIGN.md 2): one invocation per pixel marches the pixel's ray through the resident
// bricks with the CPU reference's sampling rule (renderer/src/reference/reference_renderer.cpp,
// rules 1-9) and adds this ensemble's premultiplied RGBA into the accumulator's sum.
// IPBR_EXPECTED selects the expected estimator (marchExpected: the samples composited front to
// back, no volume variance); without it, the stochastic one (marchStochastic: the first Bernoulli
// birth gives the pixel). Both visit the same samples (volumeRay, startMarch, nextSample) and
// sample them alike (sampleLayer, shadedColour).
// Composed after shared.glsl, random.glsl and shading.glsl.
layout(local_size_x = APBR_PIXEL_GROUP, local_size_y = APBR_PIXEL_GROUP) in;
// A dispatch covers one slice of rows (IpbrPass): its first pixel. The pixel, not the
// invocation, keys the RNG, so an image cut into slices is the uncut one bit for bit.
layout(location = APBR_IPBR_TILE_ORIGIN_LOCATION) uniform ivec2 tileOrigin;

layout(rgba32f, binding = APBR_IMAGE_SUM) uniform image2D sumImage;
layout(r32f, binding = APBR_IMAGE_DEPTH) writeonly uniform image2D depthImage;
// MeshPass's colour and ray distance of the surviving surface
layout(rgba32f, binding = APBR_IMAGE_SURFACE_COLOUR) readonly uniform image2D surfaceColourImage;
layout(r32f, binding = APBR_IMAGE_SURFACE_DISTANCE) readonly uniform image2D surfaceDistanceImage;
layout(binding = APBR_FIRST_ATLAS_UNIT) uniform sampler3D atlases[APBR_MAX_ATLASES];

// The C++ twin is BrickTableHeader in renderer/src/gl/shader_shared.hpp.
layout(std430, binding = APBR_BINDING_BRICK_TABLE) readonly buffer BrickTableBlock {
  ivec4 brickGrid;                        // bricks per axis, brick size
  ivec4 slotExtent;                       // texels per slot per axis, atlas count
  vec4 atlasScale[APBR_MAX_ATLASES];      // x: voxel value of a texel of 1.0
  uint layerSlotBase[APBR_MAX_LAYERS];    // per layer: start of its field's slot entries in `entries`
  vec4 layerValueRange[APBR_MAX_LAYERS];  // per layer: the TF's value range (where -Inf / +Inf go)
  ivec4 entries[];  // per brick: x the occupied-and-resident layer mask; then per field and brick:
                    // (atlas or kEmptySlot, texel offset from a grid voxel to its slot texel)
} bricks;

#ifndef IPBR_ATLAS_COUNT
#define IPBR_ATLAS_COUNT APBR_MAX_ATLASES
#endif
const int kEmptySlot = APBR_EMPTY_SLOT;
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
// atlas costs no test at all. The tests below name atlases 1 .. 7.
#if APBR_MAX_ATLASES > 8
#error "fetchCorners and fetchApron test at most 8 atlases"
#endif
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

// The pixel's ray in index space and the stretch of it the volume fills (rule 2: the box
// [-0.5, dims - 0.5] in index space; the map is affine, so t is unchanged).
struct VolumeRay {
  ivec2 pixel;
  vec3 direction;          // world, unit
  vec3 o, d;               // origin and direction in index space
  vec3 boxLow, boxHigh;
  float from, to;          // ray distances where the volume starts and ends
  float tSurface;          // the mesh pass's surviving surface (+inf: none)
  bool hasSurface;
  mat3 gradientToWorld;    // f_world(x) = f_index(M^-1 x) => grad_world = M^-T grad_index
};

VolumeRay volumeRay(ivec2 pixel) {
  VolumeRay r;
  r.pixel = pixel;
  vec3 origin;
  pixelRay(vec2(pixel) + 0.5, origin, r.direction);
  float tFar = (frame.limits.x - frame.forward.w) / dot(r.direction, frame.forward.xyz); // Camera::farDistance
  r.tSurface = imageLoad(surfaceDistanceImage, pixel).r; // +inf: no surviving surface
  r.hasSurface = !isInfinite(r.tSurface);

  r.o = (frame.indexFromWorld * vec4(origin, 1.0)).xyz;
  r.d = mat3(frame.indexFromWorld) * r.direction;
  r.boxLow = vec3(-0.5);
  r.boxHigh = frame.gridDims.xyz - 0.5;
  float tIn = -IPBR_INFINITY, tOut = IPBR_INFINITY;
  for (int a = 0; a < 3; ++a) {
    if (r.d[a] == 0.0) {
      if (r.o[a] < r.boxLow[a] || r.o[a] > r.boxHigh[a]) tOut = -IPBR_INFINITY;
      continue;
    }
    float t1 = (r.boxLow[a] - r.o[a]) / r.d[a], t2 = (r.boxHigh[a] - r.o[a]) / r.d[a];
    tIn = max(tIn, min(t1, t2));
    tOut = min(tOut, max(t1, t2));
  }
  r.from = max(tIn, 0.0);
  // The surviving surface is opaque in this ensemble: the volume ends there.
  r.to = min(min(tOut, tFar), r.hasSurface ? r.tSurface : IPBR_INFINITY);
  r.gradientToWorld = transpose(mat3(frame.indexFromWorld));
  return r;
}

// Rule 3: n equal segments of length h, one sample at each midpoint standing for its segment,
// visited in order (k) with the brick the sample lies in.
struct RayMarch {
  int n;
  float h;
  int k;
  float tMid;              // sample k's ray distance
  vec3 p;                  // and its index point
  // The current brick and the region of points p whose clamped lower corner lies in it
  // (open towards the grid's faces): a sample inside it needs no new look-up.
  int brick;
  uint mask;               // its occupied, resident layers
  vec3 regionLow, regionHigh;
  float exitT;             // where the ray leaves the region (set for an empty brick only)
};

RayMarch startMarch(VolumeRay r) {
  RayMarch m;
  m.n = 0;
  m.h = 0.0;
  if (frame.image.w > 0 && r.to > r.from) {
    float dt = frame.gridDims.w;
    m.n = max(1, int(ceil((r.to - r.from) / dt)));
    m.h = (r.to - r.from) / float(m.n);
  }
  m.k = 0;
  m.tMid = 0.0;
  m.p = vec3(0.0);
  m.brick = -1;
  m.mask = 0u;
  m.regionLow = vec3(0.0);
  m.regionHigh = vec3(-1.0);
  m.exitT = 0.0;
  return m;
}

// The brick of point m.p, its layer mask and region; for an empty brick also where the ray
// leaves the region.
void lookUpBrick(VolumeRay r, inout RayMarch m) {
  int brickSize = bricks.brickGrid.w;
  ivec3 counts = bricks.brickGrid.xyz;
  vec3 brickScale = vec3(1.0 / float(brickSize));
  vec3 lastVoxel = frame.gridDims.xyz - 1.0;
  // floor((v + 0.5) / S) for an integer voxel v: the half keeps the float product off the
  // integer boundaries, so no integer division is needed.
  vec3 b = floor((clamp(floor(m.p), vec3(0.0), lastVoxel) + 0.5) * brickScale);
  ivec3 ib = ivec3(b);
  m.brick = (ib.z * counts.y + ib.y) * counts.x + ib.x;
  m.mask = uint(bricks.entries[m.brick].x);
  vec3 low = b * float(brickSize), high = low + float(brickSize);
  bvec3 first = equal(ib, ivec3(0)), last = equal(ib, counts - 1);
  m.regionLow = mix(low, vec3(-1e30), first);
  m.regionHigh = mix(high, vec3(1e30), last);
  if (m.mask != 0u) return;
  m.exitT = IPBR_INFINITY;
  for (int a = 0; a < 3; ++a) {
    if (r.d[a] > 0.0 && !last[a]) m.exitT = min(m.exitT, (high[a] - r.o[a]) / r.d[a]);
    if (r.d[a] < 0.0 && !first[a]) m.exitT = min(m.exitT, (low[a] - r.o[a]) / r.d[a]);
  }
}

// Moves the march to its next sample, from m.k on, in a brick occupied under some layer; false
// past the last sample. Empty under every layer, every sample has alpha exactly 0
// (BrickOccupancy): the march jumps in whole segments, so sample positions (and the RNG
// counters) stay those of a full march; to the last midpoint before the exit, so rounding can
// make it re-test one sample but never drop one.
bool nextSample(VolumeRay r, inout RayMarch m) {
  while (m.k < m.n) {
    m.tMid = r.from + (float(m.k) + 0.5) * m.h;
    m.p = clamp(r.o + m.tMid * r.d, r.boxLow, r.boxHigh);
    if (any(lessThan(m.p, m.regionLow)) || any(greaterThanEqual(m.p, m.regionHigh))) lookUpBrick(r, m);
    if (m.mask != 0u) return true;
    int next = isInfinite(m.exitT) ? m.n : int(min(floor((m.exitT - r.from) / m.h - 0.5), float(m.n)));
    m.k = max(m.k + 1, next);
  }
  return false;
}

// The layers at one sample as independent media in one segment: alpha = 1 - prod(1 - a_i).
struct Segment {
  float transmittance;     // prod(1 - a_i)
  float singleAlpha;       // the latest a_i
  int contributing;        // layers with a_i > 0
};

Segment emptySegment() { return Segment(1.0, 0.0, 0); }

void addLayer(inout Segment s, float a) {
  s.transmittance *= 1.0 - a;
  s.singleAlpha = a;
  ++s.contributing;
}

// One layer keeps its own a_i without the rounding of 1 - (1 - a).
float segmentAlpha(Segment s) { return s.contributing == 1 ? s.singleAlpha : 1.0 - s.transmittance; }

// The ray passes the segment; true where early termination (rule 7) ends it: what is left
// changes the pixel by less than the threshold.
bool passSegment(inout float transmittance, Segment s) {
  transmittance *= s.transmittance;
  return transmittance <= 0.0 || transmittance < frame.limits.y;
}

// ---- The stochastic estimator: the first Bernoulli birth gives the pixel.

Segment sampleAlphas(RayMarch m) {
  Segment s = emptySegment();
  for (int i = 0; i < frame.image.w; ++i) {
    float a, sigma, value, corners[8];
    SlotRef slot;
    if (sampleLayer(uint(i), m.mask, m.brick, m.p, m.h, false, a, sigma, value, slot, corners)) addLayer(s, a);
  }
  return s;
}

// The colour of a birth at the march's sample, where `contributing` layers add alpha: the birth
// belongs to layer i with probability sigma_i / sum sigma (equal shares when every sigma rounds
// to 0), so in expectation the colour is the reference's mix.
vec3 birthColour(VolumeRay r, RayMarch m, int contributing, uint key) {
  RandomStream pickStream = RandomStream(key, 2u * uint(m.k) + 1u);
  float u = uniform01(pickStream), sumSigma = 0.0;
  for (int i = 0; i < frame.image.w && contributing > 1; ++i) {
    float a, sigma, value, corners[8];
    SlotRef slot;
    if (sampleLayer(uint(i), m.mask, m.brick, m.p, m.h, true, a, sigma, value, slot, corners)) sumSigma += sigma;
  }
  float pick = u * (sumSigma > 0.0 ? sumSigma : float(contributing)), cumulative = 0.0;
  for (int i = 0; i < frame.image.w; ++i) {
    float a, sigma, value, corners[8];
    SlotRef slot;
    if (!sampleLayer(uint(i), m.mask, m.brick, m.p, m.h, true, a, sigma, value, slot, corners)) continue;
    cumulative += sumSigma > 0.0 ? sigma : 1.0;
    if (pick < cumulative || --contributing == 0)
      return shadedColour(uint(i), slot, m.p, value, corners, r.gradientToWorld, r.direction);
  }
  return vec3(0.0);
}

vec4 marchStochastic(VolumeRay r, out float depth) {
  uint key = hashKey(uint(r.pixel.x), uint(r.pixel.y), uint(frame.image.z) ^ (frame.keys.y << 16), frame.keys.x);
  float transmittance = 1.0;
  bool terminated = false, born = false;
  int bornLayers = 0;
  RayMarch m = startMarch(r);
  for (; nextSample(r, m); ++m.k) {
    Segment s = sampleAlphas(m);
    if (s.contributing == 0) continue;
    // Counters 2k and 2k + 1: keyed on the sample, not on how many were tested, so skipping
    // empty bricks draws the same numbers as a full march.
    RandomStream birth = RandomStream(key, 2u * uint(m.k));
    if (uniform01(birth) < segmentAlpha(s)) {
      born = true; // m stays at the birth's sample
      bornLayers = s.contributing;
      break;
    }
    if (passSegment(transmittance, s)) {
      terminated = true;
      break;
    }
  }
  depth = IPBR_INFINITY;
  if (born) {
    // The colour is found after the loop, once per ray rather than inside the march.
    depth = m.tMid;
    return vec4(birthColour(r, m, bornLayers, key), 1.0);
  }
  if (!terminated && r.hasSurface) {
    depth = r.tSurface;
    return vec4(imageLoad(surfaceColourImage, r.pixel).rgb, 1.0);
  }
  return frame.background;
}

// ---- The expected estimator: the samples composited front to back.

// The shaded colours of the contributing layers at one sample, summed for the mix.
struct ColourMix {
  float sumSigma;
  vec3 sumSigmaColour, sumColour, singleColour;
};

// The extinctions weigh the colours only where several layers meet, so only then are they found.
Segment sampleColours(VolumeRay r, RayMarch m, out ColourMix c) {
  Segment s = emptySegment();
  c = ColourMix(0.0, vec3(0.0), vec3(0.0), vec3(0.0));
  int layerCount = frame.image.w;
  for (int i = 0; i < layerCount; ++i) {
    float a, sigma, value, corners[8];
    SlotRef slot;
    if (!sampleLayer(uint(i), m.mask, m.brick, m.p, m.h, layerCount > 1, a, sigma, value, slot, corners)) continue;
    addLayer(s, a);
    c.sumSigma += sigma;
    vec3 colour = shadedColour(uint(i), slot, m.p, value, corners, r.gradientToWorld, r.direction);
    c.sumSigmaColour += sigma * colour;
    c.sumColour += colour;
    c.singleColour = colour;
  }
  return s;
}

// The reference's mix: weighted by extinction, equal shares when every sigma rounds to 0.
vec3 mixedColour(ColourMix c, int contributing) {
  return contributing == 1 ? c.singleColour
         : c.sumSigma > 0.0 ? c.sumSigmaColour / c.sumSigma : c.sumColour / float(contributing);
}

// Rule 8: where the opacity reaches 0.5 inside the march's segment, which it enters at opacity
// `before` and transmittance t0; inside it T falls as T0 exp(-sigma s) with exp(-sigma h) = 1 - alpha.
float halfOpacityDepth(VolumeRay r, RayMarch m, float alpha, float before, float t0) {
  float s = 0.0;
  if (alpha < 1.0) {
    s = m.h * log(1.0 - (0.5 - before) / t0) / log(1.0 - alpha);
    s = isMissing(s) || isInfinite(s) ? 0.0 : clamp(s, 0.0, m.h);
  }
  return r.from + float(m.k) * m.h + s;
}

vec4 marchExpected(VolumeRay r, out float depth) {
  float transmittance = 1.0;
  bool terminated = false;
  depth = IPBR_INFINITY;
  vec3 colourSum = vec3(0.0);
  float opacity = 0.0; // summed directly, as the reference: 1 - T cancels for thin media
  for (RayMarch m = startMarch(r); nextSample(r, m); ++m.k) {
    ColourMix colours;
    Segment s = sampleColours(r, m, colours);
    if (s.contributing == 0) continue;
    float alpha = segmentAlpha(s);
    vec3 colour = mixedColour(colours, s.contributing);
    float before = opacity, t0 = transmittance;
    float w = t0 * alpha;
    colourSum += w * colour;
    opacity += w;
    if (isInfinite(depth) && before < 0.5 && opacity >= 0.5) depth = halfOpacityDepth(r, m, alpha, before, t0);
    if (passSegment(transmittance, s)) {
      terminated = true;
      break;
    }
  }
  if (!terminated && r.hasSurface) { // the surviving surface is opaque in this ensemble
    vec3 surface = imageLoad(surfaceColourImage, r.pixel).rgb;
    if (isInfinite(depth) && opacity < 0.5) depth = r.tSurface;
    return vec4(colourSum + transmittance * surface, opacity + transmittance);
  }
  // The reference composites only the background behind a terminated ray.
  return vec4(colourSum, opacity) + transmittance * frame.background;
}

void main() {
  ivec2 pixel = ivec2(gl_GlobalInvocationID.xy) + tileOrigin;
  if (pixel.x >= frame.image.x || pixel.y >= frame.image.y) return;
  VolumeRay r = volumeRay(pixel);
  float depth;
#ifdef IPBR_EXPECTED
  vec4 rgba = marchExpected(r, depth);
#else
  vec4 rgba = marchStochastic(r, depth);
#endif
  imageStore(sumImage, pixel, imageLoad(sumImage, pixel) + rgba);
  imageStore(depthImage, pixel, vec4(depth));
}
