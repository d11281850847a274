#pragma once
// The GL implementation of the adaptive controller's back end (adaptive/progressive_backend.hpp):
// the I-PBR and O-PBR passes with their resident data, the mesh pass and the float accumulator,
// all kept across frames. Construct, call and destroy it where its GpuContext is current.
#include "adaptive/progressive_backend.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "gl/ensemble_accumulator.hpp"
#include "gl/ipbr_pass.hpp"
#include "gl/mesh_pass.hpp"
#include "gl/opbr_pass.hpp"

#include <optional>

namespace apbr::renderer::gl {

class ProgressiveGlBackend final : public ProgressiveBackend {
public:
  /// `sliceSeconds`: the I-PBR strips' deadline where a frame may hand over (IpbrPass); 0: fixed
  /// slices of kIpbrSlicePixels.
  ProgressiveGlBackend(GpuContext& context, GpuMemoryAccount& account, double sliceSeconds = 0.0);

  Backend backend() const override { return Backend::Gl; }
  GpuMemoryAccount& account() override { return account_; }
  std::int64_t deviceFreeBytes() const override { return context_.freeDeviceMemory(); }
  /// The CPU generator on a software rasteriser (about 5x faster on llvmpipe), else the GPU's.
  ParticleGenerator automaticGenerator() const override;
  /// One SSBO per set: GL_MAX_SHADER_STORAGE_BLOCK_SIZE over the particle size, as OpbrPass
  /// clamps its plans.
  std::int64_t maxParticlesPerSet() const override;
  /// A set's 16 bytes a particle: the projection draws into per-pixel images only.
  std::int64_t bytesToHoldParticle() const override { return std::int64_t(sizeof(Particle)); }

  std::int64_t prepareBricks(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                             const BrickOccupancy& occupancy, const std::vector<std::int64_t>& visible,
                             std::int64_t maxUploads, FrameStats& stats) override;
  void releaseBricks() override { ipbr_.release(); }
  std::int64_t brickBytes() const override { return ipbr_.bytes(); }
  BrickLayout brickLayout() const override { return BrickLayout::gl(); }
  std::int64_t residentBricks() const override { return ipbr_.residentBricks(); }
  std::int64_t uploadedBricks() const override { return ipbr_.uploadedBricks(); }

  void prepareParticles(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                        const BrickOccupancy& occupancy, const ParticleSettings& particles, double radius, int sets,
                        std::uint32_t seed, FrameStats& stats) override;
  void releaseParticles() override { opbr_.release(); }
  void setParticleProvider(ParticleSetProvider provider) override { opbr_.setProvider(std::move(provider)); }

  void setMeshes(const std::vector<TriangleMesh>& meshes) override;
  void accumulate(const EnsembleBatch& batch) override;
  int accumulatedEnsembles() const override;
  Image resolve() override;

private:
  GpuContext& context_;
  GpuMemoryAccount& account_;
  IpbrPass ipbr_;
  OpbrPass opbr_{account_};
  std::optional<EnsembleAccumulator> accumulator_;
  std::optional<MeshPass> meshes_;
};

} // namespace apbr::renderer::gl
