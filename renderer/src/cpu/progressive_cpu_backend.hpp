#pragma once
// The CPU implementation of the adaptive controller's back end (adaptive/progressive_backend.hpp):
// CpuRenderer's kernels (cpu/ray_caster, cpu/opbr_projector, the steps of cpu/frame_steps.hpp)
// over data kept across frames: the visible occupied bricks as resident voxel blocks (built in
// bounded chunks per frame), the Lr O-PBR particle sets, the meshes' Embree scene and a float
// accumulation. Every byte it holds is charged to the account, so budgets, S_D / S_GPU and
// admission read the same figures as on the GL back end. Any thread, one at a time; the slice
// boundaries (betweenSlices) run on the thread that called accumulate, never inside a oneTBB task.
#include "adaptive/progressive_backend.hpp"

#include <memory>

namespace apbr::renderer::cpu {

class ProgressiveCpuBackend final : public ProgressiveBackend {
public:
  /// `threads`: oneTBB workers for every frame (0: all cores). `sliceSeconds` (0: none): the
  /// deadline of an I-PBR strip where a batch hands over between slices (EnsembleBatch::
  /// betweenSlices): strips of whole tile rows sized by their measured time to it
  /// (core/strip_planner.hpp), each one parallel loop over its tiles; between them, and between
  /// O-PBR particle sets and their projection, the batch's slice boundary on the calling thread.
  /// The image is the same bit for bit however the frame is cut.
  ProgressiveCpuBackend(GpuMemoryAccount& account, int threads, double sliceSeconds = 0.0);
  ~ProgressiveCpuBackend() override; // releases every charge

  Backend backend() const override { return Backend::Cpu; }
  GpuMemoryAccount& account() override;
  std::int64_t deviceFreeBytes() const override { return -1; } // host memory: the budget is the limit
  ParticleGenerator automaticGenerator() const override { return ParticleGenerator::Cpu; }
  /// No device limit: a set is a host vector, bounded by the plan's maxParticles alone.
  std::int64_t maxParticlesPerSet() const override;
  /// The set's 16 bytes a particle and the projection's scratch for it (32).
  std::int64_t bytesToHoldParticle() const override;

  /// The wanted (field, brick) blocks are those of `visible` where a layer drawing the field is
  /// occupied; blocks of bricks that left the view are freed (rebuilding one from the host cache
  /// costs a copy, not a transfer).
  std::int64_t prepareBricks(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                             const BrickOccupancy& occupancy, const std::vector<std::int64_t>& visible,
                             std::int64_t maxUploads, FrameStats& stats) override;
  void releaseBricks() override;
  std::int64_t brickBytes() const override;
  BrickLayout brickLayout() const override;
  std::int64_t residentBricks() const override;
  std::int64_t uploadedBricks() const override;

  /// Set 0 is made now, set e when ensemble e is first drawn. When the Lr sets do not fit
  /// together, only the set being drawn is held (each made again when drawn again).
  void prepareParticles(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                        const BrickOccupancy& occupancy, const ParticleSettings& particles, double radius, int sets,
                        std::uint32_t seed, FrameStats& stats) override;
  void releaseParticles() override;
  void setParticleProvider(ParticleSetProvider provider) override;

  void setMeshes(const std::vector<TriangleMesh>& meshes) override;
  void accumulate(const EnsembleBatch& batch) override;
  int accumulatedEnsembles() const override;
  Image resolve() override;

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::renderer::cpu
