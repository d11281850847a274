// GpuRenderer: validates a request, prepares the method's GPU data, and runs the ensemble loop
// (mesh pass, then the method's pass, per ensemble) into the float accumulator.
#include "apbr/renderer/gpu_renderer.hpp"

#include "apbr/renderer/frustum.hpp"
#include "gl/ensemble_accumulator.hpp"
#include "gl/ensemble_loop.hpp"
#include "gl/ipbr_pass.hpp"
#include "gl/mesh_pass.hpp"
#include "gl/opbr_pass.hpp"
#include "gl/scene_buffers.hpp"

#include <chrono>
#include <cmath>
#include <exception>
#include <optional>

namespace apbr::renderer {

namespace {

void validate(const GpuRenderSettings& s, const std::vector<FieldLayer>& layers, const DatasetInfo& info) {
  if (s.base.width < 1 || s.base.height < 1 || s.base.width > 16384 || s.base.height > 16384)
    throw RequestError("image size must be 1..16384 on each side");
  // 4096 ensembles keep the float sum of values in [0, 1] exact to about 2^-12 relative.
  if (s.ensembles < 1 || s.ensembles > 4096) throw RequestError("ensembles must be 1..4096");
  if (!(s.base.stepFraction >= 1e-3 && s.base.stepFraction <= 16.0))
    throw RequestError("step fraction must be in [0.001, 16]");
  if (!(s.particles.radius >= 0.0) || !std::isfinite(s.particles.radius))
    throw RequestError("particle radius must be finite and >= 0");
  if (s.particles.maxPerCell < 1 || s.particles.maxParticles < 1)
    throw RequestError("particle caps must be positive");
  if (layers.size() > 32) throw RequestError("at most 32 field layers");
  for (const auto& layer : layers)
    if (layer.field >= info.fields.size()) throw RequestError("field layer names field " + std::to_string(layer.field) + ", which the dataset lacks");
}

} // namespace

struct GpuRenderer::Impl {
  GpuContext& context;
  GpuMemoryAccount& account;
  gl::IpbrPass ipbr{account};
  gl::OpbrPass opbr{account};
  std::optional<gl::EnsembleAccumulator> accumulator;

  Impl(GpuContext& c, GpuMemoryAccount& a) : context(c), account(a) {}
};

GpuRenderer::GpuRenderer(GpuContext& context, GpuMemoryAccount& account)
    : impl_(std::make_unique<Impl>(context, account)) {}

GpuRenderer::~GpuRenderer() = default;

Image GpuRenderer::render(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                          const std::vector<TriangleMesh>& meshes, const Camera& camera,
                          const GpuRenderSettings& settings, GpuRenderStats* statsOut) {
  const auto start = std::chrono::steady_clock::now();
  const DatasetInfo& info = bricks.source().info();
  validate(settings, layers, info);
  camera.validate();
  if (step < 0 || step >= info.stepCount()) throw RequestError("step " + std::to_string(step) + " is out of range");
  GpuRenderStats stats;
  stats.method = settings.method;

  auto& acc = impl_->accumulator;
  if (!acc || acc->width() != settings.base.width || acc->height() != settings.base.height) {
    acc.reset(); // release the old targets before charging new ones
    acc.emplace(impl_->account, settings.base.width, settings.base.height);
  }
  acc->clear();
  const BrickOccupancy occupancy(bricks.source(), step, layers);
  stats.skippedBricks = occupancy.grid().count() - occupancy.occupiedCount();
  gl::TransferFunctionBuffers tfBuffers(impl_->account, layers);
  gl::FrameUniformBuffer uniforms(impl_->account);
  gl::MeshPass meshPass(impl_->account, meshes);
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
  } releaseOnThrow{*impl_};

  if (settings.method == GpuMethod::Ipbr) {
    impl_->opbr.release();
    // Only the bricks inside the view frustum: every sample a pixel's ray takes lies inside it.
    const FrustumQuery frustum(camera, settings.base.width, settings.base.height, info.grid);
    impl_->ipbr.prepareVisible(bricks, step, layers, occupancy, frustum.visibleBricks(occupancy), -1, stats);
  } else {
    impl_->ipbr.release();
    const double radius = settings.particles.radius > 0.0
                              ? settings.particles.radius
                              : defaultParticleRadius(camera, settings.base.width, settings.base.height, info.grid);
    const auto genStart = std::chrono::steady_clock::now();
    ParticleSettings particles = settings.particles;
    if (particles.generator == ParticleGenerator::Auto)
      particles.generator = impl_->context.info().software ? ParticleGenerator::Cpu : ParticleGenerator::Gpu;
    impl_->opbr.prepare(bricks, step, layers, occupancy, particles, radius, settings.ensembles, settings.seed, stats);
    stats.generationSeconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - genStart).count();
  }
  tfBuffers.bind();
  gl::drawEnsembles(*acc, uniforms, meshPass, camera, info.grid, settings.base, static_cast<int>(layers.size()), keys, 0,
                    settings.ensembles, [&](int e) {
                      if (settings.method == GpuMethod::Ipbr) impl_->ipbr.renderEnsemble(*acc, meshPass, settings.estimator);
                      else impl_->opbr.renderEnsemble(*acc, meshPass, e);
                    });
  Image image = acc->resolve(); // waits for the GPU
  stats.ensembles = acc->ensembles();
  stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (statsOut) *statsOut = stats;
  return image;
}

namespace gl {

void drawEnsembles(EnsembleAccumulator& accumulator, FrameUniformBuffer& uniforms, MeshPass& meshes, const Camera& camera,
                   const GridGeometry& grid, const RenderSettings& base, int layerCount, FrameKeys keys, int first, int count,
                   const std::function<void(int ensemble)>& methodPass) {
  for (int e = first; e < first + count; ++e) {
    keys.ensembleBase = e;
    uniforms.update(makeFrameUniforms(camera, grid, base, layerCount, keys));
    uniforms.bind();
    meshes.render(base.width, base.height);
    methodPass(e);
    accumulator.addedEnsembles(1);
  }
}

} // namespace gl

double defaultParticleRadius(const Camera& camera, int width, int height, const GridGeometry& grid) {
  // One pixel's world footprint at the volume's centre: a particle of that radius covers about
  // one pixel there (its disc's area pi r^2 is about the pixel's area times pi / 4 ... 1).
  glm::dvec3 lo, hi;
  grid.worldBounds(lo, hi);
  const glm::dvec3 centre = 0.5 * (lo + hi);
  double worldPerPixel;
  if (camera.projection == Projection::Orthographic) {
    worldPerPixel = camera.orthoHeight / height;
  } else {
    const double distance = std::max(glm::length(centre - camera.eye), camera.nearPlane);
    worldPerPixel = 2.0 * distance * std::tan(glm::radians(camera.fovYDegrees) * 0.5) / height;
  }
  (void)width;
  return 0.5 * worldPerPixel;
}

} // namespace apbr::renderer
