#pragma once
// What the host and the shaders must agree on, declared once here (STYLE.md habit 9): the structs
// shaders read, with their layout checked, and the constants (array sizes, binding points, work
// group sizes). composeShader hands every program the constants as #defines (kShaderConstants),
// so no number is written twice between host and GLSL. The GLSL twins of the structs are in
// shaders/shared.glsl, BrickTableBlock in ipbr.comp and BatchBlock in opbr_generate.comp; a
// struct and its twin must change together.
#include "apbr/renderer/render_limits.hpp"

#include <glm/glm.hpp>

#include <cstddef>
#include <cstdint>

namespace apbr::renderer::gl {

/// Field layers a shader addresses: the per-layer arrays of the brick table and of the O-PBR
/// resolve pass, and one bit per layer in the brick table's 32-bit layer masks.
inline constexpr int kMaxLayers = 32;
static_assert(static_cast<std::size_t>(kMaxLayers) == kMaxFieldLayers, "the renderer's layer limit is the shaders'");
/// Atlas textures a shader can see at once (texture units kFirstAtlasUnit ..). With slots of
/// 68^3 voxels (64^3 bricks) and 2048^3 atlases that is 8 x 27,000 bricks, far beyond any budget.
inline constexpr int kMaxAtlases = 8;
inline constexpr unsigned kFirstAtlasUnit = 0;

/// Buffer binding points: the UBO kFrameUniforms and SSBOs. Every program that draws binds the
/// first block; the particle generation's programs run on their own and reuse numbers (GL
/// guarantees only 8 SSBO bindings to a compute shader).
enum Binding : unsigned {
  kFrameUniforms = 0,   // UBO: FrameUniforms
  kLayers = 1,          // SSBO: LayerGpu[]
  kColourPoints = 2,    // SSBO: vec4 (value, r, g, b)[]
  kOpacityPoints = 3,   // SSBO: vec2 (value, alpha)[]
  kMeshColours = 4,     // SSBO: vec4 (r, g, b, opacity) per mesh (mesh.frag)
  kBrickTable = 5,      // SSBO: BrickTableHeader, then the entries (ipbr.comp)
  kParticles = 6,       // SSBO: Particle[] (the O-PBR projection reads it, generation writes it)
  kPaddedVoxels = 0,    // SSBO, generation: padded float bricks
  kGenerationBatch = 4, // SSBO, generation: GenerationBatchHeader, then one ivec4 origin per slot
  kCellCounts = 5,      // SSBO, generation and scan: per-cell counts, then exclusive offsets
  kScanBlockSums = 0,   // SSBO, scan: block totals, then the grand total
};

/// Image units of the passes that fuse volume and meshes (ipbr.comp, opbr_clear / splat / resolve).
enum ImageUnit : unsigned {
  kSumImage = 0,             // RGBA32F ensemble sum (EnsembleAccumulator)
  kDepthKeysImage = 1,       // R32UI nearest particle depth per pixel (O-PBR)
  kWinnersImage = 2,         // R32UI winning particle per pixel (O-PBR)
  kDepthImage = 3,           // R32F ensemble depth (EnsembleAccumulator)
  kSurfaceColourImage = 4,   // RGBA32F surviving surface colour (MeshPass)
  kSurfaceDistanceImage = 5, // R32F its ray distance (MeshPass)
};

/// The mesh pass's vertex attributes and colour outputs (mesh.vert, mesh.frag).
enum MeshLocation : unsigned {
  kMeshPositionAttribute = 0, // vec4: world xyz, mesh index
  kMeshNormalAttribute = 1,   // vec4: face normal xyz
  kMeshColourOutput = 0,      // shaded colour
  kMeshDistanceOutput = 1,    // ray distance
};

/// Uniform locations of plain (non-block) uniforms.
enum UniformLocation : unsigned {
  kIpbrTileOrigin = 0, // ivec2 (ipbr.comp): the first pixel of the slice a dispatch covers
};

/// The pixels of one I-PBR dispatch (IpbrPass's slice): about 512x512, so a slice of a large
/// frame costs about what one ensemble of a 512x512 one does (0.37 s stochastic on llvmpipe,
/// DESIGN.md 6), and a frame of the largest size yields its turn on a shared context between
/// slices instead of once per ensemble.
inline constexpr std::int64_t kIpbrSlicePixels = 512 * 512;

/// Work group sizes. Per-pixel programs use square groups; one scan group scans a block of
/// kScanGroupSize * kScanValuesPerInvocation counts.
inline constexpr unsigned kPixelGroupSize = 8;     // per axis: ipbr.comp, opbr_clear.comp, opbr_resolve.comp
inline constexpr unsigned kSplatGroupSize = 64;    // opbr_splat.comp: particles
inline constexpr unsigned kGenerateGroupSize = 64; // opbr_generate.comp: cells
inline constexpr unsigned kScanGroupSize = 256;    // opbr_scan.comp
inline constexpr unsigned kScanValuesPerInvocation = 4;
inline constexpr unsigned kScanBlock = kScanGroupSize * kScanValuesPerInvocation;

/// Work groups of kPixelGroupSize along an image side of `pixels`.
constexpr unsigned pixelGroups(int pixels) {
  return (static_cast<unsigned>(pixels) + kPixelGroupSize - 1) / kPixelGroupSize;
}

/// Slot entry of a brick that is not resident for that layer's field (the shader reads it as int -1).
inline constexpr std::uint32_t kEmptySlot = 0xFFFFFFFFu;

/// One #define given to every program: `#define name value`.
struct ShaderConstant {
  const char* name;
  std::int64_t value;
};
inline constexpr ShaderConstant kShaderConstants[] = {
    {"APBR_MAX_LAYERS", kMaxLayers},
    {"APBR_MAX_ATLASES", kMaxAtlases},
    {"APBR_FIRST_ATLAS_UNIT", kFirstAtlasUnit},
    {"APBR_EMPTY_SLOT", static_cast<std::int32_t>(kEmptySlot)},
    {"APBR_BINDING_FRAME_UNIFORMS", kFrameUniforms},
    {"APBR_BINDING_LAYERS", kLayers},
    {"APBR_BINDING_COLOUR_POINTS", kColourPoints},
    {"APBR_BINDING_OPACITY_POINTS", kOpacityPoints},
    {"APBR_BINDING_MESH_COLOURS", kMeshColours},
    {"APBR_BINDING_BRICK_TABLE", kBrickTable},
    {"APBR_BINDING_PARTICLES", kParticles},
    {"APBR_BINDING_PADDED_VOXELS", kPaddedVoxels},
    {"APBR_BINDING_GENERATION_BATCH", kGenerationBatch},
    {"APBR_BINDING_CELL_COUNTS", kCellCounts},
    {"APBR_BINDING_SCAN_BLOCK_SUMS", kScanBlockSums},
    {"APBR_IMAGE_SUM", kSumImage},
    {"APBR_IMAGE_DEPTH_KEYS", kDepthKeysImage},
    {"APBR_IMAGE_WINNERS", kWinnersImage},
    {"APBR_IMAGE_DEPTH", kDepthImage},
    {"APBR_IMAGE_SURFACE_COLOUR", kSurfaceColourImage},
    {"APBR_IMAGE_SURFACE_DISTANCE", kSurfaceDistanceImage},
    {"APBR_MESH_POSITION_ATTRIBUTE", kMeshPositionAttribute},
    {"APBR_MESH_NORMAL_ATTRIBUTE", kMeshNormalAttribute},
    {"APBR_MESH_COLOUR_OUTPUT", kMeshColourOutput},
    {"APBR_MESH_DISTANCE_OUTPUT", kMeshDistanceOutput},
    {"APBR_IPBR_TILE_ORIGIN_LOCATION", kIpbrTileOrigin},
    {"APBR_PIXEL_GROUP", kPixelGroupSize},
    {"APBR_SPLAT_GROUP", kSplatGroupSize},
    {"APBR_GENERATE_GROUP", kGenerateGroupSize},
    {"APBR_SCAN_GROUP", kScanGroupSize},
    {"APBR_SCAN_VALUES_PER_INVOCATION", kScanValuesPerInvocation},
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
  glm::vec4 gridDims;        // xyz: the box's end + 0.5 (dims; less on a coarse level, GridGeometry::boxEnd); w: world sample step dt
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

/// Header of the brick table SSBO (std430); the GLSL twin is BrickTableBlock in ipbr.comp. After
/// it come ivec4 entries: [0, brickCount) with x the bit mask of occupied, resident layers per brick
/// (BrickGrid linear order), then one run of brickCount slot entries per resident field:
/// (atlas or kEmptySlot, then the texel offset that turns a grid voxel index into the slot's
/// texel, xyz). The offsets are precomputed on the host so the shader does no integer division.
struct BrickTableHeader {
  glm::ivec4 brickGrid;                    // bricks per axis xyz, brick size in voxels
  glm::ivec4 slotExtent;                   // texels per slot along xyz, atlas count
  glm::vec4 atlasScale[kMaxAtlases];       // x: value of a texel of 1.0 (255 R8, 65535 R16, 1 R32F)
  std::uint32_t layerSlotBase[kMaxLayers]; // per layer: index of its field's slot run in entries
  glm::vec4 layerValueRange[kMaxLayers];   // per layer: x, y = TF valueLow, valueHigh (where
                                           // -Inf / +Inf voxels clamp to, as the reference)
};
static_assert(sizeof(BrickTableHeader) == 32 + kMaxAtlases * 16 + kMaxLayers * 4 + kMaxLayers * 16);
static_assert(sizeof(BrickTableHeader) % 16 == 0, "the ivec4 entries follow");
static_assert(offsetof(BrickTableHeader, atlasScale) == 32);
static_assert(offsetof(BrickTableHeader, layerSlotBase) == 32 + kMaxAtlases * 16);
static_assert(offsetof(BrickTableHeader, layerValueRange) == 32 + kMaxAtlases * 16 + kMaxLayers * 4);

/// The fixed part of BatchBlock in opbr_generate.comp (std430): the batch's statistics.
struct GenerationBatchHeader {
  std::uint32_t cappedCells;
  std::uint32_t candidatesLow; // 64-bit count of examined candidates, carried by hand
  std::uint32_t candidatesHigh;
  std::uint32_t unused;
};
static_assert(sizeof(GenerationBatchHeader) == 16, "the ivec4 slot origins follow");

} // namespace apbr::renderer::gl
