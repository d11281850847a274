// Declarations shared by every program; the C++ twins are in renderer/src/gl/shader_shared.hpp.
layout(std140, binding = 0) uniform FrameUniformBlock {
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
layout(std430, binding = 1) readonly buffer LayerBlock { LayerGpu layers[]; };
layout(std430, binding = 2) readonly buffer ColourPointBlock { vec4 colourPoints[]; };
layout(std430, binding = 3) readonly buffer OpacityPointBlock { vec2 opacityPoints[]; };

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
vec3 tfColour(uint layer, float value) {
  uint b = layers[layer].colourBegin, n = layers[layer].colourCount;
  if (value < colourPoints[b].x) return colourPoints[b].yzw;
  for (uint i = 1u; i < n; ++i) {
    vec4 p1 = colourPoints[b + i];
    if (value < p1.x) {
      vec4 p0 = colourPoints[b + i - 1u];
      float w = p1.x > p0.x ? (value - p0.x) / (p1.x - p0.x) : 1.0;
      return mix(p0.yzw, p1.yzw, w);
    }
  }
  return colourPoints[b + n - 1u].yzw;
}

float tfAlpha(uint layer, float value) {
  if (isnan(value)) return 0.0;
  uint b = layers[layer].opacityBegin, n = layers[layer].opacityCount;
  if (value < opacityPoints[b].x) return opacityPoints[b].y;
  for (uint i = 1u; i < n; ++i) {
    vec2 p1 = opacityPoints[b + i];
    if (value < p1.x) {
      vec2 p0 = opacityPoints[b + i - 1u];
      float w = p1.x > p0.x ? (value - p0.x) / (p1.x - p0.x) : 1.0;
      return mix(p0.y, p1.y, w);
    }
  }
  return opacityPoints[b + n - 1u].y;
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
