#pragma once
// Structs read by shaders, declared once here with their layout checked (STYLE.md habit 9). The
// GLSL declarations are in shaders/shared.glsl; both must change together.
#include <glm/glm.hpp>

#include <cstddef>
#include <cstdint>

namespace apbr::renderer::gl {

/// Binding points, shared by every program.
enum Binding : unsigned {
  kFrameUniforms = 0,   // UBO: FrameUniforms
  kLayers = 1,          // SSBO: LayerGpu[]
  kColourPoints = 2,    // SSBO: vec4 (value, r, g, b)[]
  kOpacityPoints = 3,   // SSBO: vec2 (value, alpha)[]
};

/// Per-frame constants (std140). World-space camera as in Camera::pixelRay: rays start on the
/// near plane; t is the world distance from there.
struct FrameUniforms {
  glm::mat4 indexFromWorld;
  glm::mat4 worldFromIndex;
  glm::mat4 clipFromWorld;   // GL clip space of Camera::projectionMatrix * viewMatrix
  glm::vec4 eye;             // xyz; w: 0 perspective, 1 orthographic
  glm::vec4 forward;         // unit; w: near plane distance
  glm::vec4 right;           // unit; w: tan(fovY / 2) (perspective) or half the ortho height
  glm::vec4 up;              // unit; w: aspect (width / height)
  glm::vec4 gridDims;        // voxels xyz; w: world sample step dt
  glm::vec4 shading;         // ambient, diffuse, specular, shininess
  glm::vec4 background;      // premultiplied RGBA
  glm::ivec4 image;          // width, height, first ensemble index of this pass, layer count
  glm::uvec4 keys;           // seed, frame, step, shading enabled (0/1)
  glm::vec4 limits;          // far plane distance, termination transmittance, unused, unused
};
static_assert(sizeof(FrameUniforms) == 3 * 64 + 10 * 16);
static_assert(offsetof(FrameUniforms, eye) == 192);
static_assert(offsetof(FrameUniforms, image) == 192 + 7 * 16);
static_assert(offsetof(FrameUniforms, limits) == 192 + 9 * 16);

/// One field layer's TF (std430): control points are ranges of the point arrays.
struct LayerGpu {
  std::uint32_t colourBegin;
  std::uint32_t colourCount;
  std::uint32_t opacityBegin;
  std::uint32_t opacityCount;
  float dtRef;
  std::uint32_t field;
  float maxAlpha;  // TransferFunction::kMaxAlpha, for the bounded extinction
  std::uint32_t unused;
};
static_assert(sizeof(LayerGpu) == 32);
static_assert(offsetof(LayerGpu, dtRef) == 16);

} // namespace apbr::renderer::gl
