#include "adaptive/particle_sets.hpp"

#include "apbr/renderer/transfer_function.hpp"

#include <algorithm>
#include <bit>
#include <nlohmann/json.hpp>

namespace apbr::renderer {

std::string layersSignature(const std::vector<FieldLayer>& layers) {
  nlohmann::json j = nlohmann::json::array();
  for (const FieldLayer& layer : layers) j.push_back({layer.field, transferFunctionToJson(layer.tf)});
  return j.dump();
}

ParticleSetSpec makeParticleSetSpec(const std::vector<FieldLayer>& layers, double radius, int sets, std::uint32_t seed,
                                    std::int64_t maxPerCell, std::int64_t maxParticles, int level) {
  ParticleSetSpec spec;
  spec.layers = layers;
  spec.radius = radius;
  spec.sets = sets;
  spec.seed = seed;
  spec.maxPerCell = maxPerCell;
  spec.maxParticles = maxParticles;
  spec.level = level;
  spec.signature =
      nlohmann::json{
          layersSignature(layers), std::bit_cast<std::uint64_t>(spec.radius), spec.sets, spec.seed, spec.maxPerCell,
          spec.maxParticles, spec.level}
          .dump();
  return spec;
}

CachedParticleSets::CachedParticleSets(BrickCache& bricks, const ParticleCacheSettings& settings)
    : bricks_(bricks), cache_(settings) {
  for (int l = 0; l < bricks.levelCount(); ++l) datasetIds_.push_back(particleDatasetIdentity(bricks.level(l).source()));
}

ParticleSetKey CachedParticleSets::key(int level, std::size_t field, std::size_t layer, const TransferFunction& tf,
                                       const ScalarQuantisation& quantisation, std::int64_t step, int ensemble,
                                       std::uint32_t seed, double radius, std::int64_t maxPerCell,
                                       std::int64_t maxParticles) const {
  ParticleSetKey k;
  k.dataset = datasetIds_.at(static_cast<std::size_t>(level));
  k.step = step;
  k.field = field;
  k.layer = static_cast<std::uint32_t>(layer);
  k.tf = particleLayerHash(FieldLayer{field, tf}, quantisation);
  k.radius = radius;
  k.ensemble = static_cast<std::uint32_t>(ensemble);
  k.seed = seed;
  k.maxPerCell = maxPerCell;
  k.maxParticles = maxParticles;
  return k;
}

ParticleSetKey CachedParticleSets::key(const particles::GenerationPlan& plan, std::size_t layer, std::int64_t step,
                                       int ensemble, std::uint32_t seed, double radius) const {
  const particles::LayerPlan& lp = plan.layers[layer];
  return key(plan.level, lp.field, layer, *lp.tf, lp.quantisation, step, ensemble, seed, radius, plan.maxPerCell,
             plan.maxParticles);
}

// Generated alone, the plan's other layers have no bricks, so the layer keeps its own RNG stream
// (cellKey includes the layer index) and the particles are those the whole plan would give it.
std::shared_ptr<const ParticleSet> CachedParticleSets::layerSet(const particles::GenerationPlan& plan,
                                                                std::size_t layer, std::int64_t step, int ensemble,
                                                                std::uint32_t seed, double radius) {
  return cache_.getOrCreate(key(plan, layer, step, ensemble, seed, radius), [&] {
    particles::GenerationPlan single = plan;
    single.layers.resize(layer + 1);
    for (std::size_t j = 0; j < layer; ++j) single.layers[j].bricks.clear();
    ParticleSet all = particles::generateSet(bricks_.level(plan.level), step, single, ensemble, seed, 0);
    ParticleSet one;
    one.particles.assign(all.particles.begin() + all.layerBegin[layer],
                         all.particles.begin() + all.layerBegin[layer + 1]);
    one.layerBegin = {0, static_cast<std::int64_t>(one.particles.size())};
    one.quantisation = {all.quantisation[layer]};
    one.candidates = all.candidates;
    one.cappedCells = all.cappedCells;
    one.capReached = all.capReached;
    return one;
  });
}

ParticleSet CachedParticleSets::merged(const particles::GenerationPlan& plan, std::int64_t step, int ensemble,
                                       std::uint32_t seed, double radius) {
  ParticleSet set;
  set.layerBegin.push_back(0);
  for (std::size_t l = 0; l < plan.layers.size(); ++l) {
    const std::shared_ptr<const ParticleSet> part = layerSet(plan, l, step, ensemble, seed, radius);
    set.particles.insert(set.particles.end(), part->particles.begin(), part->particles.end());
    set.layerBegin.push_back(static_cast<std::int64_t>(set.particles.size()));
    set.quantisation.push_back(part->quantisation.at(0));
    set.candidates += part->candidates;
    set.cappedCells += part->cappedCells;
    set.capReached = set.capReached || part->capReached;
  }
  if (static_cast<std::int64_t>(set.particles.size()) > plan.maxParticles) {
    set.particles.resize(static_cast<std::size_t>(plan.maxParticles));
    for (std::int64_t& b : set.layerBegin) b = std::min(b, plan.maxParticles);
    set.capReached = true;
  }
  return set;
}

bool CachedParticleSets::cached(const ParticleSetSpec& spec, std::int64_t step) const {
  for (std::size_t l = 0; l < spec.layers.size(); ++l) {
    const FieldLayer& layer = spec.layers[l];
    const ScalarQuantisation q = particleScalarQuantisation(bricks_.level(spec.level).source(), step, layer);
    for (int e = 0; e < spec.sets; ++e)
      if (!cache_.contains(
              key(spec.level, layer.field, l, layer.tf, q, step, e, spec.seed, spec.radius, spec.maxPerCell, spec.maxParticles)))
        return false;
  }
  return true;
}

void CachedParticleSets::generateStep(const ParticleSetSpec& spec, std::int64_t step, const std::atomic<bool>& stale) {
  const BrickSource& source = bricks_.level(spec.level).source();
  const BrickOccupancy occupancy(source, step, spec.layers);
  particles::GenerationPlan plan = particles::makeGenerationPlan(source, step, spec.layers, occupancy,
                                                                 spec.radius, spec.maxPerCell, spec.maxParticles);
  for (int e = 0; e < spec.sets; ++e)
    for (std::size_t l = 0; l < plan.layers.size(); ++l) {
      if (stale) return;
      if (!cache_.contains(key(plan, l, step, e, spec.seed, spec.radius)))
        (void)layerSet(plan, l, step, e, spec.seed, spec.radius);
    }
}

} // namespace apbr::renderer
