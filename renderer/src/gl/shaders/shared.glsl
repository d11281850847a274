// Declarations shared by every program; the C++ twins are in renderer/src/gl/shader_shared.hpp,
// which also defines the APBR_* constants (composeShader puts them ahead of every program).
layout(std140, binding = APBR_BINDING_FRAME_UNIFORMS) uniform FrameUniformBlock {
  mat4 indexFromWorld;
  mat4 worldFromIndex;
  mat4 clipFromWorld;
  vec4 eye;
  vec4 forward;
  vec4 right;
  vec4 up;
  vec4 gridDims;
  vec4 shadingTerms;
  vec4 background;
  ivec4 image;
  uvec4 keys;
  vec4 limits;
} frame;

struct LayerGpu {
  uint colourBegin;
  uint colourCount;
  uint opacityBegin;
  uint opacityCount;
  float dtRef;
  uint field;
  float maxAlpha;
  uint unused;
};
layout(std430, binding = APBR_BINDING_LAYERS) readonly buffer LayerBlock { LayerGpu layers[]; };
layout(std430, binding = APBR_BINDING_COLOUR_POINTS) readonly buffer ColourPointBlock { vec4 colourPoints[]; };
layout(std430, binding = APBR_BINDING_OPACITY_POINTS) readonly buffer OpacityPointBlock { vec2 opacityPoints[]; };

// The ray through pixel centre (px, py), as Camera::pixelRay: origin on the near plane.
void pixelRay(vec2 pixel, out vec3 origin, out vec3 direction) {
  vec2 ndc = vec2(2.0 * pixel.x / float(frame.image.x) - 1.0, 1.0 - 2.0 * pixel.y / float(frame.image.y));
  if (frame.eye.w == 0.0) {
    float tanY = frame.right.w;
    direction = normalize(frame.forward.xyz + (ndc.x * tanY * frame.up.w) * frame.right.xyz + (ndc.y * tanY) * frame.up.xyz);
    origin = frame.eye.xyz + direction * (frame.forward.w / dot(direction, frame.forward.xyz));
  } else {
    float h = frame.right.w;
    direction = frame.forward.xyz;
    origin = frame.eye.xyz + frame.forward.w * frame.forward.xyz + (ndc.x * h * frame.up.w) * frame.right.xyz + (ndc.y * h) * frame.up.xyz;
  }
}

// Piecewise-linear TF, clamped at the end points, exactly as TransferFunction on the CPU:
// right-continuous, so at a step (two points at one value) the value takes the later point.
// The body of both lookups: `points` holds one `Point` (value, channels) per control point,
// `begin` and `count` name the layer's range of them (GLSL cannot pass a buffer array).
#define APBR_TF_LOOKUP(points, Point, begin, count, channels)      \
  uint b = layers[layer].begin, n = layers[layer].count;           \
  if (value < points[b].x) return points[b].channels;              \
  for (uint i = 1u; i < n; ++i) {                                  \
    Point p1 = points[b + i];                                      \
    if (value < p1.x) {                                            \
      Point p0 = points[b + i - 1u];                               \
      float w = p1.x > p0.x ? (value - p0.x) / (p1.x - p0.x) : 1.0; \
      return mix(p0.channels, p1.channels, w);                     \
    }                                                              \
  }                                                                \
  return points[b + n - 1u].channels

vec3 tfColour(uint layer, float value) { APBR_TF_LOOKUP(colourPoints, vec4, colourBegin, colourCount, yzw); }

float tfAlpha(uint layer, float value) {
  if (isnan(value)) return 0.0;
  APBR_TF_LOOKUP(opacityPoints, vec2, opacityBegin, opacityCount, y);
}

// a = 1 - (1 - a_tf)^(dt / dtRef); exactly 1 for a_tf = 1 and 0 for a_tf = 0.
float correctedAlpha(uint layer, float alpha, float dt) {
  if (alpha >= 1.0) return 1.0;
  if (alpha <= 0.0) return 0.0;
  return 1.0 - exp(log(1.0 - alpha) * (dt / layers[layer].dtRef));
}

// sigma = -ln(1 - a) / dtRef with a bounded by maxAlpha, so it is finite for a_tf = 1.
float extinction(uint layer, float alpha) {
  return -log(1.0 - min(alpha, layers[layer].maxAlpha)) / layers[layer].dtRef;
}
