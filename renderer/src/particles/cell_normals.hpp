#pragma once
// worldNormalAt and interpolateAt (cell_sampler.hpp) for many points of one padded brick at
// once, in SIMD lanes through Highway with dynamic dispatch: the six interpolations of the
// central differences as gathers, and the particles packed in the same pass. For bricks without missing voxels only (there every corner is valid, so the scalar
// function takes its all-valid branch, which this one mirrors operation for operation).
#include <cstddef>
#include <cstdint>
#include <glm/glm.hpp>

namespace apbr::renderer::particles {

struct NormalBatch {
  const float* voxels = nullptr; // the padded brick, no NaN in it, and one float of room past its end
  std::int64_t origin[3] = {0, 0, 0};
  std::int64_t edge = 0;
  std::int64_t dims[3] = {1, 1, 1};
  float gradientToWorld[9] = {}; // column-major, as glm::mat3
};


/// What packs a particle (particle_generator.cpp): the index-to-world matrix (column-major, as
/// glm::mat4) and the layer's ScalarQuantisation.
struct ParticlePacking {
  float worldFromIndex[16] = {};
  float low = 0.0f, scale = 0.0f;
};

/// packParticleAttributes' normal code for "no normal" (snorm8 -128).
inline constexpr std::uint32_t kNoNormalCode = 0x80u;

/// For points[i] (index space, x y z interleaved) with scalar values[i]: the packed particle
/// (world position, then the attributes' bits; four floats, Particle's layout) into out[4 i ..],
/// what worldNormalAt, packParticleAttributes and the index-to-world map give, to the bit.
void cellParticles(const NormalBatch& batch, const ParticlePacking& pack, const float* points, const float* values,
                   std::size_t count, float* out);

/// For points[i] (index space, x y z interleaved): values[i] = interpolateAt's value there (its
/// weight is 1: the brick has no missing voxel).
void cellSamples(const NormalBatch& batch, const float* points, std::size_t count, float* values);

} // namespace apbr::renderer::particles
