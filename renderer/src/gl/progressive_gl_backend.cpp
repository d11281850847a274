#include "gl/progressive_gl_backend.hpp"

#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/errors.hpp"
#include "gl/ensemble_loop.hpp"
#include "gl/gl_objects.hpp"
#include "gl/scene_buffers.hpp"

#include <limits>

namespace apbr::renderer {

namespace gl {

ProgressiveGlBackend::ProgressiveGlBackend(GpuContext& context, GpuMemoryAccount& account, double sliceSeconds)
    : context_(context), account_(account),
      ipbr_(account_, 0, 0, sliceSeconds, context.info().software ? StripClock::Fence : StripClock::TimerQuery) {}

ParticleGenerator ProgressiveGlBackend::automaticGenerator() const {
  return context_.info().software ? ParticleGenerator::Cpu : ParticleGenerator::Gpu;
}

std::int64_t ProgressiveGlBackend::maxParticlesPerSet() const {
  GLint64 largestBlock = 0;
  glGetInteger64v(GL_MAX_SHADER_STORAGE_BLOCK_SIZE, &largestBlock);
  return largestBlock > 0 ? largestBlock / std::int64_t(sizeof(Particle)) : std::numeric_limits<std::int64_t>::max();
}

std::int64_t ProgressiveGlBackend::prepareBricks(BrickCache& bricks, std::int64_t step,
                                                 const std::vector<FieldLayer>& layers, const BrickOccupancy& occupancy,
                                                 const std::vector<std::int64_t>& visible, std::int64_t maxUploads,
                                                 FrameStats& stats) {
  return ipbr_.prepareVisible(bricks, step, layers, occupancy, visible, maxUploads, stats);
}

void ProgressiveGlBackend::prepareParticles(BrickCache& bricks, std::int64_t step,
                                            const std::vector<FieldLayer>& layers, const BrickOccupancy& occupancy,
                                            const ParticleSettings& particles, double radius, int sets,
                                            std::uint32_t seed, FrameStats& stats) {
  opbr_.prepare(bricks, step, layers, occupancy, particles, radius, sets, seed, stats);
}

void ProgressiveGlBackend::setMeshes(const std::vector<TriangleMesh>& meshes) {
  meshes_.reset(); // free the old meshes before charging the new ones
  meshes_.emplace(account_, meshes);
}

void ProgressiveGlBackend::accumulate(const EnsembleBatch& batch) {
  APBR_CHECK(meshes_.has_value(), "accumulate() before setMeshes()");
  const RenderSettings& base = batch.settings.base;
  if (!accumulator_ || accumulator_->width() != base.width || accumulator_->height() != base.height) {
    accumulator_.reset(); // release the old targets before charging new ones
    accumulator_.emplace(account_, base.width, base.height);
  }
  if (batch.restart) accumulator_->clear();
  TransferFunctionBuffers tfBuffers(account_, batch.layers);
  FrameUniformBuffer uniforms(account_);
  const FrameKeys keys{batch.settings.seed, batch.settings.frame, static_cast<std::uint32_t>(batch.step), 0};
  tfBuffers.bind();
  drawEnsembles(*accumulator_, uniforms, *meshes_, batch.camera, batch.grid, base,
                static_cast<int>(batch.layers.size()), keys, batch.first, batch.count,
                [&](int e) {
                  // After the mesh pass too: the method's pass is the longer one of an ensemble.
                  if (batch.cancelRequested()) throw FrameCancelled();
                  if (batch.method == Method::Ipbr)
                    ipbr_.renderEnsemble(*accumulator_, *meshes_, batch.settings.estimator, [&] {
                      // Between slices of rows: the pass binds its own state again, the frame's
                      // buffers are bound here.
                      if (!batch.sliceBoundary()) return;
                      tfBuffers.bind();
                      uniforms.bind();
                    });
                  else
                    opbr_.renderEnsemble(*accumulator_, *meshes_, e);
                },
                [&](int) {
                  // Between ensembles, before the mesh pass (which binds the frame UBO): the
                  // slice boundary of both methods. A frame that stops here leaves part of the
                  // batch in the accumulator, which the controller discards by restarting the
                  // next frame.
                  if (batch.sliceBoundary()) tfBuffers.bind();
                });
}

int ProgressiveGlBackend::accumulatedEnsembles() const { return accumulator_ ? accumulator_->ensembles() : 0; }

Image ProgressiveGlBackend::resolve() {
  APBR_CHECK(accumulator_.has_value(), "resolve() before accumulate()");
  return accumulator_->resolve();
}

} // namespace gl

// The GL back end's constructor of the controller: here, as the controller itself is GL-free.
// The settings are checked before any GL object is made for them.
AdaptiveRenderer::AdaptiveRenderer(GpuContext& context, GpuMemoryAccount& account, BrickCache& bricks,
                                   const AdaptiveRendererSettings& settings)
    : AdaptiveRenderer((settings.validate(),
                        std::make_unique<gl::ProgressiveGlBackend>(context, account, settings.sliceSeconds)),
                       bricks, settings) {}

} // namespace apbr::renderer
