#pragma once
// The adaptive controller's O-PBR particle sets, CPU-generated through the particle cache, one
// entry per (layer, set): a TF change of one layer regenerates only that layer's sets, and a zoom
// back or a replayed step finds its sets again. Used from the frame thread (the back end's
// ParticleSetProvider) and the step generator's thread: ParticleCache is thread-safe.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp" // FieldLayer
#include "apbr/renderer/particle_cache.hpp"
#include "apbr/renderer/particles.hpp"
#include "particles/generation_plan.hpp"

#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <vector>

namespace apbr::renderer {

/// What a step's O-PBR particle sets depend on besides the step: one playback job's parameters.
/// A plan made from it points at `layers`, so a job is copied whole to the generator thread.
struct ParticleSetSpec {
  std::vector<FieldLayer> layers;
  double radius = 1.0;
  int sets = 1; // Lr
  std::uint32_t seed = 1;
  std::int64_t maxPerCell = 64;
  std::int64_t maxParticles = 1;
  int level = 0; // of detail the sets are generated from (level_of_detail.hpp's opbrLevel)
  std::string signature; // all of the above as text: equal specs make equal sets
};

/// The layers as text (field and TF): a TF or field edit restarts the refinement without the
/// caller saying so, and makes a new spec.
std::string layersSignature(const std::vector<FieldLayer>& layers);

/// The spec of the other members, with its signature.
ParticleSetSpec makeParticleSetSpec(const std::vector<FieldLayer>& layers, double radius, int sets, std::uint32_t seed,
                                    std::int64_t maxPerCell, std::int64_t maxParticles, int level);

/// Sets of any level of detail: a plan's level (GenerationPlan::level) picks the cache's level
/// view to generate from, and the cache keys name the level's own dataset identity.
class CachedParticleSets {
public:
  /// `bricks`: the whole cache (level 0), whose level views the plans' levels select.
  CachedParticleSets(BrickCache& bricks, const ParticleCacheSettings& settings);

  /// Set `ensemble` of all the plan's layers from their cached parts: what generateSet gives,
  /// except that the set cap clips the concatenation (as it clips the whole set at its end there).
  ParticleSet merged(const particles::GenerationPlan& plan, std::int64_t step, int ensemble, std::uint32_t seed,
                     double radius);
  /// Whether every set of `step` under `spec` is in the RAM cache.
  bool cached(const ParticleSetSpec& spec, std::int64_t step) const;
  /// The generator thread's work: the sets of one step into the cache, stopping between sets
  /// when a newer job makes this one stale.
  void generateStep(const ParticleSetSpec& spec, std::int64_t step, const std::atomic<bool>& stale);

  ParticleCacheStats stats() const { return cache_.stats(); }

private:
  ParticleSetKey key(int level, std::size_t field, std::size_t layer, const TransferFunction& tf,
                     const ScalarQuantisation& quantisation, std::int64_t step, int ensemble, std::uint32_t seed,
                     double radius, std::int64_t maxPerCell, std::int64_t maxParticles) const;
  ParticleSetKey key(const particles::GenerationPlan& plan, std::size_t layer, std::int64_t step, int ensemble,
                     std::uint32_t seed, double radius) const;
  /// Layer `layer`'s part of set `ensemble`, from the cache or generated alone.
  std::shared_ptr<const ParticleSet> layerSet(const particles::GenerationPlan& plan, std::size_t layer,
                                              std::int64_t step, int ensemble, std::uint32_t seed, double radius);

  BrickCache& bricks_;
  ParticleCache cache_;
  std::vector<std::uint64_t> datasetIds_; // particleDatasetIdentity of each level's source
};

} // namespace apbr::renderer
