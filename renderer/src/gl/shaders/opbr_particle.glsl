// The O-PBR particle: the GLSL twin of apbr::renderer::Particle (renderer/include/apbr/renderer/
// particles.hpp, where the layout is justified); std430 packs vec3 + uint into 16 bytes.
struct ParticleGpu {
  vec3 position;   // world
  uint attributes; // bits 0..15 scalar (unorm16 over the layer's quantisation), 16..31 octahedral normal (2 x snorm8)
};

// The scalar's 16-bit code, as ScalarQuantisation::encode / decode (q = (low, scale)).
uint quantiseScalar(float value, vec2 q) {
  float x = floor((value - q.x) * q.y + 0.5);
  return x > 0.0 ? (x < 65535.0 ? uint(x) : 65535u) : 0u;
}

float particleScalar(uint attributes, vec2 q) {
  return q.y > 0.0 ? q.x + float(attributes & 0xffffu) / q.y : q.x;
}

// Octahedral map (Cigolle et al. 2014) to two snorm8, as packParticleAttributes.
uint encodeOctahedral(vec3 n) {
  vec2 p = n.xy / (abs(n.x) + abs(n.y) + abs(n.z));
  if (n.z < 0.0) p = (1.0 - abs(p.yx)) * vec2(p.x >= 0.0 ? 1.0 : -1.0, p.y >= 0.0 ? 1.0 : -1.0);
  ivec2 i = ivec2(floor(clamp(p, -1.0, 1.0) * 127.0 + 0.5));
  return (uint(i.x) & 0xffu) | ((uint(i.y) & 0xffu) << 8);
}

const uint kNoNormal = 0x80u; // snorm8 -128, the spare code for -1

uint packParticleAttributes(uint scalarCode, bool hasNormal, vec3 unitNormal) {
  return (scalarCode & 0xffffu) | ((hasNormal ? encodeOctahedral(unitNormal) : kNoNormal) << 16);
}

// The unit normal, or false where the particle had no gradient.
bool particleNormal(uint attributes, out vec3 normal) {
  int x8 = int(attributes << 8) >> 24;
  int y8 = int(attributes) >> 24;
  normal = vec3(0.0);
  if (x8 == -128) return false;
  vec3 v = vec3(float(x8) / 127.0, float(y8) / 127.0, 0.0);
  v.z = 1.0 - abs(v.x) - abs(v.y);
  if (v.z < 0.0) v.xy = (1.0 - abs(v.yx)) * vec2(v.x >= 0.0 ? 1.0 : -1.0, v.y >= 0.0 ? 1.0 : -1.0);
  normal = normalize(v);
  return true;
}
