#pragma once
// The CPU back end (DESIGN.md 3): I-PBR (expected and stochastic estimators) and O-PBR, with
// meshes fused, on oneTBB threads, for machines without a GPU. It follows the reference's sampling rule
// (renderer/src/reference/reference_renderer.cpp) in float and the GL back end's RNG keys, so its
// images agree with both within the estimators' variance.
#include "apbr/renderer/gpu_memory.hpp"
#include "apbr/renderer/renderer.hpp"

#include <memory>
#include <string_view>

namespace apbr::renderer {

/// Renders FrameRequests on the CPU. I-PBR's resident voxel copies (one block per occupied brick
/// and field, with a margin, in the field's stored type) are charged to the account as
/// GpuMemoryUse::Bricks and kept between frames of the same source and step, so a camera orbit
/// converts each brick once; O-PBR's Lr particle sets are charged as GpuMemoryUse::Particles and
/// kept while the source, step, opacity TFs, radius, seed and caps stay the same. Only the
/// current method's data is held. Not thread-safe (renderer.hpp); uses threads inside.
class CpuRenderer final : public Renderer {
public:
  /// `threads`: worker threads for a request whose settings ask for 0 (0 here: all cores).
  /// `simd` false keeps every sample on the scalar path (the SIMD path's reference in tests).
  CpuRenderer(GpuMemoryAccount& account, int threads = 0, bool simd = true);
  ~CpuRenderer() override;

  Backend backend() const override { return Backend::Cpu; }
  Image render(const FrameRequest& request, FrameStats* stats = nullptr) override;

  /// Frees the resident voxel copies and particle sets (and their charges). A caller that changes
  /// the voxels behind the same brick source and step calls this, since the copies are keyed on
  /// those alone.
  void releaseResident();

  /// A coarser step for the expected estimator, a speed for accuracy trade that is off by default
  /// (0). Where set, the expected estimator samples at the larger of the request's stepFraction
  /// and this one (a fraction of the smallest voxel side, as RenderSettings::stepFraction), with
  /// the same opacity correction: its image is then the reference's at that step, whose distance
  /// from the reference at the request's step is the rule's own discretization error
  /// (bench/RESULTS.md gives time and PSNR on ch2). Stochastic frames and O-PBR keep the
  /// request's step. RequestError for a negative or non-finite fraction.
  void setCoarsestExpectedStep(double stepFraction);

  /// The instruction set the SIMD path runs on this CPU ("AVX3" is AVX-512, "AVX2", "SSE4", ...).
  static std::string_view simdTarget();

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::renderer
