#pragma once
// The per-ensemble draw loop both GL frame drivers share (GpuRenderer: one finished image per
// call; AdaptiveRenderer: a few ensembles per frame into an accumulator kept across frames).
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/dataset.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "gl/ensemble_accumulator.hpp"
#include "gl/mesh_pass.hpp"
#include "gl/scene_buffers.hpp"

#include <functional>

namespace apbr::renderer::gl {

/// Adds ensembles [first, first + count) into `accumulator`: per ensemble the frame UBO with its
/// ensemble index (the RNG key), the mesh pass, then `methodPass(e)` (the I-PBR or O-PBR pass
/// for ensemble e). The TF buffers are bound by the caller. `beforeEnsemble(e)`, when given,
/// runs before each ensemble's passes (the mesh pass included): where a caller that may be
/// cancelled throws, so that a cancellation costs no pass of the ensemble it stops.
void drawEnsembles(EnsembleAccumulator& accumulator, FrameUniformBuffer& uniforms, MeshPass& meshes,
                   const Camera& camera, const GridGeometry& grid, const RenderSettings& base, int layerCount,
                   FrameKeys keys, int first, int count, const std::function<void(int ensemble)>& methodPass,
                   const std::function<void(int ensemble)>& beforeEnsemble = {});

} // namespace apbr::renderer::gl
