#pragma once
// The per-frame uniforms and per-scene TF buffers every GL pass binds.
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/dataset.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "gl/gl_objects.hpp"
#include "gl/shader_shared.hpp"

#include <vector>

namespace apbr::renderer::gl {

struct FrameKeys {
  std::uint32_t seed = 1;
  std::uint32_t frame = 0;
  std::uint32_t step = 0;
  int ensembleBase = 0;
};

/// The uniforms for one camera, grid and settings. clipFromWorld flips y so that rasterised row 0
/// is the image's top row, as in every compute pass and in Image.
FrameUniforms makeFrameUniforms(const Camera& camera, const GridGeometry& grid, const RenderSettings& settings,
                                int layerCount, const FrameKeys& keys);

/// A UBO holding FrameUniforms, updated per pass (the ensemble index changes).
class FrameUniformBuffer {
public:
  explicit FrameUniformBuffer(GpuMemoryAccount& account);
  void update(const FrameUniforms& uniforms);
  void bind() const;

private:
  Buffer buffer_;
};

/// The layers' TFs as SSBOs (LayerGpu, colour points, opacity points), bound at their bindings.
class TransferFunctionBuffers {
public:
  TransferFunctionBuffers(GpuMemoryAccount& account, const std::vector<FieldLayer>& layers);
  void bind() const;

private:
  Buffer layers_;
  Buffer colours_;
  Buffer opacities_;
};

} // namespace apbr::renderer::gl
