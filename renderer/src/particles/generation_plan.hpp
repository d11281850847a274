#pragma once
// What both particle generators (the CPU one in particle_generator.cpp, the compute shader
// gl/shaders/opbr_generate.comp) need to agree on: the per-layer plan of a render, the padded
// float bricks they sample, and the RNG key of a cell. Keep the constants and the order of draws
// here and in opbr_sampling.glsl identical; the CPU/GPU agreement test checks it.
#include "apbr/renderer/particles.hpp"
#include "core/random.hpp"

#include <glm/glm.hpp>

#include <cstdint>
#include <optional>
#include <string>
#include <vector>

namespace apbr::renderer::particles {

/// Ghost voxels around a padded brick: a cell's samples reach +-0.5 voxel, their gradient +-1
/// more, and trilinear interpolation one voxel up: cell c reads voxels c-2 .. c+2.
inline constexpr int kPadding = 2;
/// Poisson sampling (see poissonCount): inversion below this mean, PTRS from it on (Hoermann's
/// PTRS is valid for means >= 10).
inline constexpr float kPtrsMinMean = 10.0f;
/// Bounds on the loops of poissonCount. Inversion with mean < 10 passes k = 100 with probability
/// below 1e-60; only float rounding of the cumulative sum can reach it. PTRS accepts a try with
/// probability about 0.9, so 64 failures in a row do not happen.
inline constexpr int kInversionLimit = 100;
inline constexpr int kPtrsTries = 64;
/// A cell examines at most this many candidates per allowed particle. It bounds the work where
/// a majorant is loose (a TF spike inside the cell's value range) and the count huge (a radius
/// far below the cell size); a cell that reaches it is counted as capped.
inline constexpr std::int64_t kCandidatesPerKept = 16;

struct LayerPlan {
  std::size_t field = 0;
  const TransferFunction* tf = nullptr;
  ScalarQuantisation quantisation;
  float infLow = 0.0f, infHigh = 0.0f; // where -inf / +inf voxels go: the TF's end values
  std::optional<double> missingValue;  // integer fields: the stored value meaning "no data"
  std::vector<Index3> bricks;          // occupied for this layer, in BrickGrid::linear order
};

struct GenerationPlan {
  Index3 dims{1, 1, 1};
  BrickGrid brickGrid;
  int level = 0;                      // of detail its source presents (the cache view to read: BrickCache::level)
  /// The box's far corner in index space (GridGeometry::indexBoxMax): a coarse level whose
  /// voxels overhang level 0's box there keeps no candidate beyond it (the near corner is -0.5
  /// on every level).
  glm::vec3 boxHigh{0.5f};
  float meanScale = 0.0f;             // V_cell / (pi r^2): candidates per unit of majorant
  glm::mat4 worldFromIndex{1.0f};
  glm::mat3 gradientToWorld{1.0f};    // inverse transpose of the index-to-world Jacobian
  std::uint32_t maxPerCell = 64;
  std::uint32_t maxCandidates = 1024; // kCandidatesPerKept * maxPerCell
  std::int64_t maxParticles = 0;
  std::vector<LayerPlan> layers;

  int paddedEdge() const { return static_cast<int>(brickGrid.brickSize) + 2 * kPadding; }
  std::size_t paddedVoxels() const {
    const auto e = static_cast<std::size_t>(paddedEdge());
    return e * e * e;
  }
};

/// Validates and resolves one render's generation (throws RequestError naming the problem).
GenerationPlan makeGenerationPlan(const BrickSource& source, std::int64_t step, const std::vector<FieldLayer>& layers,
                                  const BrickOccupancy& occupancy, double radius, std::int64_t maxPerCell,
                                  std::int64_t maxParticles);

/// Fills `out` (paddedVoxels() floats) with brick `brick` of the layer's field plus kPadding ghost
/// voxels, x fastest: element (x, y, z) holds global voxel brickBegin - kPadding + (x, y, z),
/// clamped into the grid. Missing voxels (NaN, the missing value) become NaN, infinities the
/// TF's end values, so both generators interpolate plain floats.
void loadPaddedBrick(BrickCache& cache, std::int64_t step, const GenerationPlan& plan, const LayerPlan& layer,
                     const Index3& brick, float* out);

/// Set `ensemble` of every layer of a plan on the CPU (generateParticles without the plan step).
ParticleSet generateSet(BrickCache& bricks, std::int64_t step, const GenerationPlan& plan, int ensemble, std::uint32_t seed,
                        int threads);

/// Sets firstEnsemble .. firstEnsemble + count - 1 of a plan in one pass over the bricks (each
/// brick's voxels and cell majorants found once for all of them); set i is the one
/// generateSet(firstEnsemble + i) makes. Throws RequestError for a negative index or count < 1.
std::vector<ParticleSet> generateSets(BrickCache& bricks, std::int64_t step, const GenerationPlan& plan, int firstEnsemble,
                                      int count, std::uint32_t seed, int threads);

/// The RNG key of a cell: (cell index low 32 bits, high 32 bits ^ (layer << 24), ensemble, seed).
inline std::uint32_t cellKey(std::uint64_t cell, std::uint32_t layer, std::uint32_t ensemble, std::uint32_t seed) {
  return hashKey(static_cast<std::uint32_t>(cell), static_cast<std::uint32_t>(cell >> 32) ^ (layer << 24), ensemble, seed);
}

} // namespace apbr::renderer::particles
