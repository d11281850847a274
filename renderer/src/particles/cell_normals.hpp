#pragma once
// worldNormalAt and interpolateAt (cell_sampler.hpp) for many points of one padded brick at once, in SIMD lanes
// through Highway with dynamic dispatch: the six interpolations of the central differences as
// gathers. For bricks without missing voxels only (there every corner is valid, so the scalar
// function takes its all-valid branch, which this one mirrors operation for operation).
#include <cstddef>
#include <cstdint>
#include <glm/glm.hpp>

namespace apbr::renderer::particles {

struct NormalBatch {
  const float* voxels = nullptr; // the padded brick, no NaN in it
  std::int64_t origin[3] = {0, 0, 0};
  std::int64_t edge = 0;
  std::int64_t dims[3] = {1, 1, 1};
  float gradientToWorld[9] = {}; // column-major, as glm::mat3
};

/// For points[i] (index space, x y z interleaved): normals[3 i ..] the unit world gradient and
/// has[i] 1, or has[i] 0 where it is zero or not finite: worldNormalAt's results.
void cellNormals(const NormalBatch& batch, const float* points, std::size_t count, float* normals, std::uint8_t* has);

/// For points[i] (index space, x y z interleaved): values[i] = interpolateAt's value there (its
/// weight is 1: the brick has no missing voxel).
void cellSamples(const NormalBatch& batch, const float* points, std::size_t count, float* values);

} // namespace apbr::renderer::particles
