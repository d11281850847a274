#pragma once
// O-PBR particle sets (DESIGN.md 2): opaque, emissive particles of radius r forming a Poisson
// process of density rho(x) = sigma(s(x)) / (pi r^2) over each field layer, generated cell by cell
// from the bricks. The CPU generator here needs no GPU; the GL back end has a compute-shader twin
// (renderer/src/gl/opbr_generator.*) that draws the same random numbers in the same order, so both
// make the same particles up to float rounding.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp"

#include <glm/glm.hpp>

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <optional>
#include <vector>

namespace apbr::renderer {

/// One particle, 16 bytes: the GPU reads millions per ensemble, so the layout is as small as
/// keeps every quantity the projection needs.
///  - position: world xyz as float32 (12 bytes). A 16-bit brick-relative position would halve it
///    but ties the set to the brick layout; float keeps the projection a plain clipFromWorld.
///  - attributes (32 bits): bits 0..15 the scalar as unorm16 over the layer's ScalarQuantisation
///    (the step's value range, independent of the TF), so the TF colour is applied at projection
///    and a colour-only TF edit needs no regeneration; 16 bits over the data range are exact for
///    uint8 and uint16 fields and 1.5e-5 of the range for float fields, where float16 would lose
///    uint16 values above 2048. Bits 16..31 the unit gradient-normal, octahedral (Cigolle et al.,
///    "A Survey of Efficient Representations for Independent Unit Vectors", JCGT 3(2), 2014) as two
///    snorm8: under 1 degree of error, far below what the headlight shading shows. snorm8 has two
///    codes for -1; -128 in the first byte marks "no normal" (zero or non-finite gradient).
/// The particle's field layer is not stored: a set keeps its layers in contiguous ranges
/// (ParticleSet::layerBegin). The GLSL twin is renderer/src/gl/shaders/opbr_particle.glsl.
struct Particle {
  glm::vec3 position{0.0f};
  std::uint32_t attributes = 0;
};
static_assert(sizeof(Particle) == 16, "the GPU particle layout (std430 vec3 + uint) is 16 bytes");
static_assert(offsetof(Particle, attributes) == 12);

/// The map of a layer's scalar to 16 bits: q = round((value - low) * scale), clamped to 0..65535.
struct ScalarQuantisation {
  float low = 0.0f;
  float scale = 0.0f; // 65535 / (high - low); 0 for a constant field

  std::uint32_t encode(float value) const {
    const float q = std::floor((value - low) * scale + 0.5f);
    return q > 0.0f ? (q < 65535.0f ? static_cast<std::uint32_t>(q) : 65535u) : 0u;
  }
  float decode(std::uint32_t q) const { return scale > 0.0f ? low + static_cast<float>(q) / scale : low; }
  bool operator==(const ScalarQuantisation&) const = default;
};

/// Packs the scalar code and an optional unit normal into Particle::attributes (layout above).
std::uint32_t packParticleAttributes(std::uint32_t scalarCode, const std::optional<glm::vec3>& unitNormal);
std::uint32_t particleScalarCode(std::uint32_t attributes);
/// The decoded unit normal, or nothing where the particle had no gradient.
std::optional<glm::vec3> particleNormal(std::uint32_t attributes);

struct ParticleGenerationSettings {
  double radius = 1.0;                           // world units, > 0
  std::int64_t maxPerCell = 64;                  // kept particles per cell and layer
  std::int64_t maxParticles = std::int64_t{1} << 26; // per set, all layers together
  std::uint32_t seed = 1;
  int threads = 0;                               // CPU generator; 0: hardware concurrency
};

/// One ensemble's particles over all layers. particles[layerBegin[l], layerBegin[l + 1]) belong to
/// layer l, ordered by occupied brick (BrickGrid::linear), then cell (x fastest), then draw.
struct ParticleSet {
  std::vector<Particle> particles;
  std::vector<std::int64_t> layerBegin;           // layers + 1 entries
  std::vector<ScalarQuantisation> quantisation;   // per layer
  std::int64_t candidates = 0;  // Poisson candidates examined (before thinning) in the cells generated
  std::int64_t cappedCells = 0; // cells where maxPerCell clipped the kept particles
  bool capReached = false;      // maxParticles clipped the set (at its end)
};

/// The quantisation of a layer's scalar for one step: the hull of the step's finite brick ranges
/// (BrickSource::brickRange metadata, no voxel read), with infinite voxels counted as the TF's end
/// values, as the reference renderer samples them.
ScalarQuantisation particleScalarQuantisation(const BrickSource& source, std::int64_t step, const FieldLayer& layer);

/// Expected particles of a layer with extinction sigma over a world volume: sigma V / (pi r^2)
/// (DESIGN.md eq. 5 integrated).
inline double expectedParticleCount(double sigma, double worldVolume, double radius) {
  return sigma * worldVolume / (3.14159265358979323846 * radius * radius);
}

/// Generates set `ensemble` (0..Lr-1) of every layer on the CPU, multi-threaded over bricks; the
/// result does not depend on the thread count. Per cell (voxel box [i - 0.5, i + 0.5]^3 in index
/// space) of each occupied brick: a majorant sigma_max = sigma(maxAlpha over the voxels the
/// cell's samples interpolate), a Poisson count of candidates with mean sigma_max V_cell / (pi r^2),
/// uniform positions, each kept with probability sigma(s(x)) / sigma_max (thinning: the kept
/// points are exactly a Poisson process of density rho). Throws RequestError for bad settings,
/// DataError for unreadable bricks.
ParticleSet generateParticles(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                              const BrickOccupancy& occupancy, int ensemble, const ParticleGenerationSettings& settings);

} // namespace apbr::renderer
