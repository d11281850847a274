#pragma once
// O-PBR (DESIGN.md 2): Lr independent sets of opaque particles generated cell by cell from the
// TF (Poisson, rho = sigma / (pi r^2), mean rho * V_cell), projected with a depth atomic per
// pixel and a resolve pass, fused with the mesh pass's surviving surface.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "gl/ensemble_accumulator.hpp"
#include "gl/mesh_pass.hpp"
#include "particles/generation_plan.hpp"

#include <functional>
#include <memory>

namespace apbr::renderer::gl {

class OpbrPass {
public:
  explicit OpbrPass(GpuMemoryAccount& account);
  ~OpbrPass();
  /// Generates (or keeps, when step, layers, radius, Lr and seed are unchanged) the Lr particle
  /// sets: set 0 now, set e when ensemble e is first drawn, so a first image waits for one set.
  /// Throws GpuBudgetExceeded (holding nothing new) when set 0 does not fit the account.
  /// The sets stay resident when all Lr fit the account; otherwise each is generated when its
  /// ensemble is drawn, into one reused buffer (logged), and renderEnsemble adds its particles
  /// and generation time to `stats`, which must outlive this render's renderEnsemble calls. Only
  /// the opacity TFs matter here: particles keep their scalar, colour is applied at projection.
  void prepare(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
               const BrickOccupancy& occupancy, const ParticleSettings& particles, double radius, int repetitions,
               std::uint32_t seed, GpuRenderStats& stats);
  /// Projects particle set `ensemble` (0..Lr-1) and adds it into the accumulator. The frame UBO
  /// and TF buffers are bound; `meshes` has been rendered for this ensemble.
  void renderEnsemble(EnsembleAccumulator& accumulator, const MeshPass& meshes, int ensemble);
  /// Frees the particle sets (switching to I-PBR).
  void release();
  /// Where CPU generation takes set `ensemble` of `plan` (for `step`) from: particles::generateSet when none
  /// is given (the default), else `provider` (a particle-set cache). The provider must return
  /// what generateSet would for the same plan, ensemble and seed. GPU generation ignores it.
  using SetProvider =
      std::function<ParticleSet(const particles::GenerationPlan& plan, std::int64_t step, int ensemble, std::uint32_t seed)>;
  void setProvider(SetProvider provider);

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::renderer::gl
