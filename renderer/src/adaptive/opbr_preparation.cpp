// O-PBR particle sets that fit the session's budget: bricks released first, then particles
// coarsened, a radius predicted not to fit skipped from the density measured, and a refused
// projection retried coarser (AdaptiveRenderer::Impl, adaptive_renderer_impl.hpp).
#include "adaptive/adaptive_renderer_impl.hpp"
#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <string>

namespace apbr::renderer {

void AdaptiveRenderer::Impl::prepareOpbr(const AdaptiveFrameRequest& r, FrameViews& views, FrameStats& stats,
                                         std::string& fallback, bool keepRadius) {
  const double radius = keepRadius && residentRadius ? *residentRadius : resolvedRadius(r);
  // The level matching the radius asked for (a radius coarsened below keeps it: the budget's
  // fallback, not the view, made it larger).
  const int level = keepRadius && residentRadius ? residentOpbrLevel : opbrLevelFor(radius);
  const FrameView& view = views.at(level);
  ParticleSettings particles = r.render.particles;
  // CPU sets go through the particle cache (the back end's provider); playback generates on
  // the CPU in the background, so it must draw the CPU sets. A hardware GPU generates faster
  // than the cache pays back otherwise.
  if (particles.generator == ParticleGenerator::Auto) particles.generator = backend->automaticGenerator();
  if (r.playing) particles.generator = ParticleGenerator::Cpu;
  opbrShown.reset();
  // What does not fit falls back: first the bricks go, then the particles get coarser (each
  // doubling of the radius makes a quarter of the particles), at most kCoarserTries times.
  // Each try generates a whole set before its charge is refused, so a radius that the density
  // measured for these layers predicts will not fit is skipped without a try. The density is
  // that of any level: the particles per unit of volume do not depend on the cell size (the
  // box means of a coarser level change it a little), so a zoom to a finer level predicts
  // from the coarser one it leaves.
  const std::string& densityKey = layersNow;
  const bool held = residentRadius && *residentRadius == radius && residentOpbrLevel == level;
  double used = radius;
  int coarser = 0;
  auto skipWhatCannotFit = [&] {
    while (coarser < kCoarserTries && used < minimumRadius) {
      ++coarser;
      used *= 2.0;
    }
    if (held || !density || density->key != densityKey) return;
    const std::int64_t room = account.available() + account.used(GpuMemoryUse::Particles) + backend->brickBytes();
    const double perParticle = double(std::max(backend->bytesToHoldParticle(), learnedBytesToHoldParticle));
    while (coarser < kCoarserTries && density->particlesTimesRadius2 / (used * used) * perParticle > double(room)) {
      ++coarser;
      used *= 2.0;
    }
  };
  skipWhatCannotFit();
  for (;;) {
    preparingRadius = used;
    providedParticles.reset();
    try {
      backend->prepareParticles(view.bricks, r.step, r.layers, view.occupancy, particles, used, r.render.ensembles,
                                r.render.seed, stats);
      measureDensity(densityKey, used);
      break;
    } catch (const GpuBudgetExceeded&) {
      measureDensity(densityKey, used);
      if (backend->brickBytes() > 0) {
        backend->releaseBricks();
        fallback = "I-PBR bricks released to make room for the O-PBR particles";
        continue;
      }
      if (coarser++ == kCoarserTries) throw;
      used *= 2.0;
      skipWhatCannotFit();
    }
  }
  if (used != radius)
    appendFallback(fallback, "O-PBR particles coarsened from radius " + std::to_string(radius) + " to " +
                                 std::to_string(used) + " to fit the budget");
  residentRadius = used;
  residentOpbrLevel = level;
  if (r.playing && used == radius) opbrShown = Shown{r.step, specFor(r).signature};
}

bool AdaptiveRenderer::Impl::coarsenAfterRefusedProjection(int tries) {
  if (tries >= kCoarserTries || !residentRadius || account.used(GpuMemoryUse::Particles) == 0) return false;
  const std::int64_t particles = account.used(GpuMemoryUse::Particles) / std::int64_t(sizeof(Particle));
  const std::int64_t room = account.available() + account.used(GpuMemoryUse::Particles);
  learnedBytesToHoldParticle = std::max(learnedBytesToHoldParticle, room / std::max<std::int64_t>(particles, 1) + 1);
  minimumRadius = 2.0 * *residentRadius;
  releaseParticles();
  return true;
}

void AdaptiveRenderer::Impl::measureDensity(const std::string& key, double radius) {
  if (providedParticles && *providedParticles > 0) density = Density{key, double(*providedParticles) * radius * radius};
}

void AdaptiveRenderer::Impl::releaseParticles() {
  backend->releaseParticles();
  opbrShown.reset();
  residentRadius.reset();
}

} // namespace apbr::renderer
