#pragma once
// O-PBR on the CPU: the Lr particle sets from the existing generator (particles.hpp), kept
// between frames while what they depend on is unchanged, and their projection by binning into
// screen tiles and a depth test per tile (no atomics: each tile is one task's alone), with the
// GL splat's footprint rule (renderer/src/gl/shaders/opbr_splat.comp) and its resolve.
#include "apbr/renderer/particles.hpp"
#include "apbr/renderer/renderer.hpp"
#include "cpu/ray_caster.hpp"

#include <list>
#include <memory>
#include <optional>
#include <vector>

namespace apbr::renderer::cpu {

/// The particle sets of the last few O-PBR keys (what the sets depend on: source, step, each
/// layer's field, opacity and dtRef, radius, seed and caps; the TF's colour is applied at
/// projection), so that a camera path which comes back to a step or a radius finds its sets
/// again. At most kMaxKeys keys and maxBytes bytes are kept, the least recently used key dropped
/// first, and every particle is charged to the account as GpuMemoryUse::Particles: a set that
/// does not fit (the account or maxBytes) drops the other keys' sets first; the current key's
/// sets are bounded by the account alone, whose charge fails (holding nothing) only when they
/// do not fit in it alone. The projection's scratch is charged to the same account for the
/// frame: where it does not fit, the renderer drops the other keys' sets (dropOtherKeys) too.
class ParticleSets {
public:
  static constexpr std::size_t kMaxKeys = 4;
  /// The default byte limit: three keys of the brain MRI (181 x 217 x 181) at Lr 16 and the
  /// automatic radius (323 MB each), which a camera path crossing radius buckets comes back to;
  /// more than that is memory the session's account would otherwise lend to bricks.
  static constexpr std::int64_t kDefaultMaxBytes = std::int64_t{1} << 30;

  explicit ParticleSets(GpuMemoryAccount& account, std::int64_t maxBytes = kDefaultMaxBytes);
  ~ParticleSets();
  ParticleSets(const ParticleSets&) = delete;
  ParticleSets& operator=(const ParticleSets&) = delete;

  /// Makes `count` sets resident for the request (generating, in one pass over the bricks, the
  /// ones not there yet); the stats get the particle count, bytes, caps and the generation time.
  void prepare(const FrameRequest& request, const BrickOccupancy& occupancy, double radius, int count, int threads,
               FrameStats& stats);
  /// The sets of the last prepare.
  const std::vector<ParticleSet>& sets() const;
  /// Keys whose sets are held, and their bytes.
  std::size_t keys() const { return entries_.size(); }
  std::int64_t bytes() const;
  /// Drops the sets of every key but the last prepare's (the projection's buffers did not fit
  /// beside them); false where there were none.
  bool dropOtherKeys();
  void release();

private:
  struct Key;
  struct Entry;
  void dropLeastRecent(); // the last entry's sets, released from the account
  GpuMemoryAccount& account_;
  std::int64_t maxBytes_;
  std::list<Entry> entries_; // most recently used first
};

/// Renders the request's O-PBR image from `sets`, ensemble e drawing sets[e] for the `ensembles`
/// from setup.firstEnsemble on: per set, the nearest particle covering each pixel (ties to the
/// lowest index), its TF colour shaded with its normal, else the set's surviving mesh surface,
/// else the background; the mean over the sets. Its buffers (the pixels' rays, about 24 bytes a
/// pixel; the resolve's 28; the fragment bins, about 28 bytes a fragment of a set; the colour
/// tables) are charged to `account` as GpuMemoryUse::Scratch for the call: a charge that does
/// not fit throws GpuBudgetExceeded and holds nothing.
Image projectParticles(const FrameSetup& setup, const std::vector<ParticleSet>& sets, double radius,
                       GpuMemoryAccount& account, std::int64_t* projected);

} // namespace apbr::renderer::cpu
