// GpuRenderer, the GL back end of the Renderer interface: checks a request (validateFrameRequest),
// prepares the method's GPU data, and runs the ensemble loop (mesh pass, then the method's pass,
// per ensemble) into the float accumulator.
#include "apbr/renderer/gpu_renderer.hpp"

#include "apbr/renderer/frustum.hpp"
#include "gl/ensemble_accumulator.hpp"
#include "gl/ensemble_loop.hpp"
#include "gl/ipbr_pass.hpp"
#include "gl/mesh_pass.hpp"
#include "gl/opbr_pass.hpp"
#include "gl/scene_buffers.hpp"

#include <chrono>
#include <exception>
#include <optional>

namespace apbr::renderer {

struct GpuRenderer::Impl {
  GpuContext& context;
  GpuMemoryAccount& account;
  gl::IpbrPass ipbr{account};
  gl::OpbrPass opbr{account};
  std::optional<gl::EnsembleAccumulator> accumulator;

  Impl(GpuContext& c, GpuMemoryAccount& a) : context(c), account(a) {}

  /// A validated request: the accumulator for the size, the frame's buffers, the method's data,
  /// then the ensembles.
  Image render(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
               const std::vector<TriangleMesh>& meshes, const Camera& camera, const FrameSettings& settings,
               std::chrono::steady_clock::time_point start, FrameStats* statsOut) {
    const DatasetInfo& info = bricks.source().info();
    FrameStats stats;
    stats.backend = Backend::Gl;
    stats.method = settings.method;

    if (!accumulator || accumulator->width() != settings.base.width || accumulator->height() != settings.base.height) {
      accumulator.reset(); // release the old targets before charging new ones
      accumulator.emplace(account, settings.base.width, settings.base.height);
    }
    accumulator->clear();
    const BrickOccupancy occupancy(bricks.source(), step, layers);
    stats.skippedBricks = occupancy.grid().count() - occupancy.occupiedCount();
    gl::TransferFunctionBuffers tfBuffers(account, layers);
    gl::FrameUniformBuffer uniforms(account);
    gl::MeshPass meshPass(account, meshes);
    gl::FrameKeys keys{settings.seed, settings.frame, static_cast<std::uint32_t>(step), 0};
    // Whatever runs out of the budget below (a pass's data, or the mesh targets after the
    // particles took the room), nothing stays allocated, as render() promises: the method's
    // data goes with the exception.
    struct ReleaseOnThrow {
      Impl& impl;
      int pending = std::uncaught_exceptions();
      ~ReleaseOnThrow() {
        if (std::uncaught_exceptions() <= pending) return;
        impl.opbr.release();
        impl.ipbr.release();
      }
    } releaseOnThrow{*this};

    prepareMethod(bricks, step, layers, occupancy, camera, settings, stats);
    tfBuffers.bind();
    gl::drawEnsembles(*accumulator, uniforms, meshPass, camera, info.grid, settings.base,
                      static_cast<int>(layers.size()), keys, 0, settings.ensembles, [&](int e) {
                        if (settings.method == Method::Ipbr)
                          ipbr.renderEnsemble(*accumulator, meshPass, settings.estimator);
                        else
                          opbr.renderEnsemble(*accumulator, meshPass, e);
                      });
    Image image = accumulator->resolve(); // waits for the GPU
    stats.ensembles = accumulator->ensembles();
    stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    if (statsOut) *statsOut = stats;
    return image;
  }

  /// The method's data resident, the other method's released.
  void prepareMethod(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                     const BrickOccupancy& occupancy, const Camera& camera, const FrameSettings& settings,
                     FrameStats& stats) {
    const GridGeometry& grid = bricks.source().info().grid;
    if (settings.method == Method::Ipbr) {
      opbr.release();
      // Only the bricks inside the view frustum: every sample a pixel's ray takes lies inside it.
      const FrustumQuery frustum(camera, settings.base.width, settings.base.height, grid);
      ipbr.prepareVisible(bricks, step, layers, occupancy, frustum.visibleBricks(occupancy), -1, stats);
      return;
    }
    ipbr.release();
    const double radius = settings.particles.radius > 0.0
                              ? settings.particles.radius
                              : defaultParticleRadius(camera, settings.base.width, settings.base.height, grid);
    const auto generationStart = std::chrono::steady_clock::now();
    ParticleSettings particles = settings.particles;
    if (particles.generator == ParticleGenerator::Auto)
      particles.generator = context.info().software ? ParticleGenerator::Cpu : ParticleGenerator::Gpu;
    opbr.prepare(bricks, step, layers, occupancy, particles, radius, settings.ensembles, settings.seed, stats);
    stats.generationSeconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - generationStart).count();
  }
};

GpuRenderer::GpuRenderer(GpuContext& context, GpuMemoryAccount& account)
    : impl_(std::make_unique<Impl>(context, account)) {}

GpuRenderer::~GpuRenderer() = default;

Image GpuRenderer::render(const FrameRequest& request, FrameStats* stats) {
  const auto start = std::chrono::steady_clock::now();
  validateFrameRequest(request);
  const FrameScene& scene = request.scene;
  return impl_->render(*scene.bricks, scene.step, scene.layers, scene.meshes, request.camera, request.settings, start,
                       stats);
}

Image GpuRenderer::render(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                          const std::vector<TriangleMesh>& meshes, const Camera& camera,
                          const GpuRenderSettings& settings, GpuRenderStats* stats) {
  const auto start = std::chrono::steady_clock::now();
  validateFrameSettings(settings);
  validateFrameScene(bricks.source().info(), step, layers);
  camera.validate();
  return impl_->render(bricks, step, layers, meshes, camera, settings, start, stats);
}

namespace gl {

void drawEnsembles(EnsembleAccumulator& accumulator, FrameUniformBuffer& uniforms, MeshPass& meshes, const Camera& camera,
                   const GridGeometry& grid, const RenderSettings& base, int layerCount, FrameKeys keys, int first, int count,
                   const std::function<void(int ensemble)>& methodPass,
                   const std::function<void(int ensemble)>& beforeEnsemble) {
  for (int e = first; e < first + count; ++e) {
    if (beforeEnsemble) beforeEnsemble(e);
    keys.ensembleBase = e;
    uniforms.update(makeFrameUniforms(camera, grid, base, layerCount, keys));
    uniforms.bind();
    meshes.render(base.width, base.height);
    methodPass(e);
    accumulator.addedEnsembles(1);
  }
}

} // namespace gl

} // namespace apbr::renderer
