#pragma once
// O-PBR on the CPU: the Lr particle sets from the existing generator (particles.hpp), kept
// between frames while what they depend on is unchanged, and their projection by binning into
// screen tiles and a depth test per tile (no atomics: each tile is one task's alone), with the
// GL splat's footprint rule (renderer/src/gl/shaders/opbr_splat.comp) and its resolve.
#include "apbr/renderer/particles.hpp"
#include "apbr/renderer/renderer.hpp"
#include "cpu/ray_caster.hpp"

#include <memory>
#include <optional>
#include <vector>

namespace apbr::renderer::cpu {

/// The Lr sets of the last O-PBR frame, charged to the account as GpuMemoryUse::Particles.
class ParticleSets {
public:
  explicit ParticleSets(GpuMemoryAccount& account);
  ~ParticleSets();
  ParticleSets(const ParticleSets&) = delete;
  ParticleSets& operator=(const ParticleSets&) = delete;

  /// Makes `count` sets resident for the request (generating what is not there yet); the
  /// stats get the particle count, bytes, caps and the generation time.
  void prepare(const FrameRequest& request, const BrickOccupancy& occupancy, double radius, int count, int threads,
               FrameStats& stats);
  const std::vector<ParticleSet>& sets() const { return sets_; }
  void release();

private:
  struct Key;
  GpuMemoryAccount& account_;
  std::unique_ptr<Key> key_;
  std::vector<ParticleSet> sets_;
  std::int64_t bytes_ = 0;
};

/// Renders the request's O-PBR image from `sets`, ensemble e drawing sets[e] for the `ensembles`
/// from setup.firstEnsemble on: per set, the nearest particle covering each pixel (ties to the
/// lowest index), its TF colour shaded with its normal, else the set's surviving mesh surface,
/// else the background; the mean over the sets.
Image projectParticles(const FrameSetup& setup, const std::vector<ParticleSet>& sets, double radius,
                       std::int64_t* projected);

} // namespace apbr::renderer::cpu
