// O-PBR projection, steps 2 and 3, one invocation per particle (DESIGN.md 6: depth atomics in a
// compute shader are 10x GL_POINTS on llvmpipe). winnerPass 0: atomicMin of the particle's depth
// key on every pixel of its footprint; winnerPass 1: a particle whose key equals the pixel's
// minimum atomicMin's its index, so ties go to the lowest index, whatever the thread order.
//
// Footprint: a particle is an opaque ball of world radius r, so it covers the pixels whose rays
// pass within r of its centre: the estimator of DESIGN.md 2 needs exactly that (a ray meets a
// particle of a Poisson process of density rho with probability 1 - exp(-rho pi r^2 L)). In
// pixels that is an ellipse of area pi r^2 f^2 / (z^2 cos theta) (view depth z, angle theta off
// the axis; the 1 / cos theta matters: 22% in the corners of a 60 degree view). Under a pixel
// (area < 1) the particle hits the pixel holding its centre with probability equal to the area,
// which keeps the expected coverage; otherwise every pixel whose ray passes within r is covered.
// The footprint's reach is clamped at OPBR_MAX_FOOTPRINT pixels (r shrunk to fit): a particle
// that close to the eye is drawn smaller than it is, which bounds one invocation's work.
layout(local_size_x = APBR_SPLAT_GROUP) in;
layout(std430, binding = APBR_BINDING_PARTICLES) readonly buffer ParticleBlock { ParticleGpu particles[]; };
layout(r32ui, binding = APBR_IMAGE_DEPTH_KEYS) uniform uimage2D depthKeys;
layout(r32ui, binding = APBR_IMAGE_WINNERS) uniform uimage2D winners;
uniform uint particleCount;
uniform uint dispatchWidth;
uniform float radius;
uniform uint winnerPass;

void visit(ivec2 px, uint key, uint index) {
  if (winnerPass == 0u) imageAtomicMin(depthKeys, px, key);
  else if (imageLoad(depthKeys, px).r == key) imageAtomicMin(winners, px, index);
}

void main() {
  uint i = (gl_WorkGroupID.y * dispatchWidth + gl_WorkGroupID.x) * gl_WorkGroupSize.x + gl_LocalInvocationIndex;
  if (i >= particleCount) return;
  vec3 p = particles[i].position;
  if (any(isnan(p))) return; // an unfilled slot
  vec4 clip = frame.clipFromWorld * vec4(p, 1.0);
  if (!(clip.w > 0.0) || clip.z < -clip.w || clip.z > clip.w) return; // outside near .. far
  vec2 size = vec2(frame.image.xy);
  // right.w: tan(fovY / 2) or half the ortho height, so focal is pixels per world unit at view
  // depth 1 (perspective) or at any depth (orthographic).
  float focal = size.y / (2.0 * frame.right.w);
  float t, area, reach; // ray distance from the near plane (as mesh.frag); footprint area and reach in pixels
  if (frame.eye.w == 0.0) {
    vec3 toParticle = p - frame.eye.xyz;
    float s = length(toParticle);
    float cosTheta = dot(toParticle / s, frame.forward.xyz);
    t = s - frame.forward.w / cosTheta;
    float scale = radius * focal / (s * cosTheta); // r f / z
    area = 3.14159265 * scale * scale / cosTheta;
    reach = scale / cosTheta;
  } else {
    t = dot(p - frame.eye.xyz, frame.forward.xyz) - frame.forward.w;
    reach = radius * focal;
    area = 3.14159265 * reach * reach;
  }
  if (!(t >= 0.0)) return;
  uint key = floatBitsToUint(t);
  vec2 centre = (clip.xy / clip.w * 0.5 + 0.5) * size;
  if (area < 1.0) {
    RandomStream s = randomStream(hashKey(i, uint(frame.image.z), frame.keys.x, 0x6f706272u));
    if (uniform01(s) >= area) return;
    ivec2 px = ivec2(floor(centre));
    if (all(greaterThanEqual(px, ivec2(0))) && all(lessThan(px, frame.image.xy))) visit(px, key, i);
    return;
  }
  float r = radius * min(1.0, OPBR_MAX_FOOTPRINT / reach);
  reach = min(reach, OPBR_MAX_FOOTPRINT) + 1.0;
  ivec2 lo = max(ivec2(floor(centre - reach)), ivec2(0));
  ivec2 hi = min(ivec2(ceil(centre + reach)), frame.image.xy - 1);
  for (int y = lo.y; y <= hi.y; ++y)
    for (int x = lo.x; x <= hi.x; ++x) {
      vec3 origin, direction;
      pixelRay(vec2(x, y) + 0.5, origin, direction);
      // |v x d| for a unit d: the distance to the ray without the cancellation of |v|^2 - (v.d)^2.
      if (length(cross(p - origin, direction)) <= r) visit(ivec2(x, y), key, i);
    }
}
