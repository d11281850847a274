// AdaptiveRenderer: the APBR frame loop (see the header), GL-free. It decides; the back end
// (ProgressiveBackend) holds the data and draws. Unlike Renderer::render (one finished image per
// call, the other method released), the accumulation here lives across frames for progressive
// refinement, and both methods' data may stay resident together.
#include "adaptive/adaptive_renderer_impl.hpp"
#include "apbr/renderer/errors.hpp"

#include <chrono>
#include <string>

namespace apbr::renderer {

void AdaptiveRendererSettings::validate() const {
  policy.validate();
  refinement.validate();
  cost.validate();
  if (uploadsPerFrame < 1) throw RequestError("adaptive renderer: uploads per frame must be >= 1");
  if (prefetchQueueLimit < 1) throw RequestError("adaptive renderer: prefetch queue limit must be >= 1");
  if (particleCacheBytes < 0) throw RequestError("adaptive renderer: particle cache bytes must be >= 0");
  if (!particleCacheDirectory.empty() && particleDiskCacheBytes < 1)
    throw RequestError("adaptive renderer: particle disk cache bytes must be >= 1");
  if (prefetchSteps < 1 || prefetchSteps > PlaybackSettings::kMaxPrefetch)
    throw RequestError("adaptive renderer: prefetch steps must be 1.." +
                       std::to_string(PlaybackSettings::kMaxPrefetch));
  lod.validate();
}

AdaptiveRenderer::Impl::Impl(std::unique_ptr<ProgressiveBackend> b, BrickCache& bc, const AdaptiveRendererSettings& s)
    : backend(std::move(b)), account(backend->account()), bricks(bc), settings(s), policy(s.policy), costModel(s.cost),
      ipbrRefinement(s.refinement),
      particleSets(bc, ParticleCacheSettings{s.particleCacheBytes, s.particleCacheDirectory, s.particleDiskCacheBytes}),
      maxSetParticles(backend->maxParticlesPerSet()), prefetcher(bc, s.prefetchQueueLimit),
      ipbrPlayback(bc, prefetcher),
      stepGenerator([this](const ParticleSetSpec& spec, std::int64_t step, const std::atomic<bool>& stale) {
        particleSets.generateStep(spec, step, stale);
      }) {
  backend->setParticleProvider(
      [this](const particles::GenerationPlan& plan, std::int64_t step, int e, std::uint32_t seed) {
        ParticleSet set;
        const auto make = [&] { set = particleSets.merged(plan, step, e, seed, preparingRadius); };
        // CPU work: where the device is shared, other frames may use it meanwhile.
        if (requestNow && requestNow->withoutDevice)
          requestNow->withoutDevice(make);
        else
          make();
        providedParticles = static_cast<std::int64_t>(set.particles.size());
        return set;
      });
}

void AdaptiveRenderer::Impl::measure(const AdaptiveFrameRequest& r, const FrameView& view,
                                     AdaptiveFrameStats& s) const {
  s.deviceFreeBytes = backend->deviceFreeBytes();
  const ResidencyEstimate estimate =
      estimateResidency(view.bricks.source().info(), r.layers, view.occupancy, view.frustum, account, s.deviceFreeBytes,
                        backend->brickLayout());
  // The particles count as free room too: they are released when the bricks need it, so the
  // policy compares S_D with everything I-PBR could have, as the paper's rule frees the other
  // method's data on a switch.
  const std::int64_t particles = account.used(GpuMemoryUse::Particles);
  s.gpuBytes = estimate.gpuBytes + particles;
  if (s.deviceFreeBytes >= 0)
    s.gpuBytes = std::min(s.gpuBytes, s.deviceFreeBytes + estimate.chargedBrickBytes + particles);
  s.dataBytes = estimate.dataBytes;
  s.visibleBricks = estimate.visibleBricks;
}

void AdaptiveRenderer::Impl::advanceSwitch(const AdaptiveFrameRequest& r, FrameViews& views, double now,
                                           FrameStats& passStats, AdaptiveFrameStats& s) {
  policy.setMode(r.mode);
  const SwitchDecision decision = policy.update(s.dataBytes, s.gpuBytes, now, predictTimes(r));
  if (decision.cancelled) prefetcher.cancel();
  const Method heading = decision.prepare.value_or(decision.render);
  bool streamed = false;
  ipbrDrawnLevel = heading == Method::Ipbr ? streamLevel(r, views, ipbrLevelNow, streamed) : ipbrLevelNow;
  const FrameView& view = views.at(ipbrDrawnLevel);
  if (decision.prepare == Method::Ipbr) {
    // Asked before this frame's read-ahead is queued: what the host cache held already.
    const bool atOnce = uploadAtOnce(r, views);
    if (decision.requested && !streamed) prefetcher.request(levelKeys(r, views, ipbrDrawnLevel));
    try {
      s.bricksMissing = prepareIpbr(r, view, atOnce ? -1 : settings.uploadsPerFrame, true, passStats, s.fallback);
      if (s.bricksMissing == 0) policy.reportReady(Method::Ipbr, now);
    } catch (const GpuBudgetExceeded& e) {
      policy.reportFailed(Method::Ipbr, now);
      prefetcher.cancel();
      s.fallback = std::string("I-PBR preparation refused, staying on O-PBR: ") + e.what();
    }
  } else if (decision.prepare == Method::Opbr) {
    // Immediate: the particle sets are kept while the budget allows, else made again now.
    try {
      prepareOpbr(r, views, passStats, s.fallback);
      policy.reportReady(Method::Opbr, now);
    } catch (const GpuBudgetExceeded& e) {
      policy.reportFailed(Method::Opbr, now);
      s.fallback = std::string("O-PBR preparation refused, staying on I-PBR: ") + e.what();
    }
  }
}

bool AdaptiveRenderer::Impl::uploadAtOnce(const AdaptiveFrameRequest& r, FrameViews& views) {
  if (r.playing) return true;
  if (residentRadius || backend->automaticGenerator() != ParticleGenerator::Cpu) return false;
  return bricks.holdsAll(levelKeys(r, views, ipbrDrawnLevel));
}

Method AdaptiveRenderer::Impl::methodThisFrame(const AdaptiveFrameRequest& r, const FrameView& view,
                                               FrameStats& passStats, AdaptiveFrameStats& s) {
  if (policy.current() == Method::Opbr) return Method::Opbr;
  try {
    // The view may show bricks not yet resident: all of them now, as the image needs them.
    prepareIpbr(r, view, -1, true, passStats, s.fallback);
    return Method::Ipbr;
  } catch (const GpuBudgetExceeded& e) {
    s.fallback = std::string("I-PBR bricks refused, this frame in O-PBR: ") + e.what();
    return Method::Opbr;
  }
}

void AdaptiveRenderer::Impl::render(const AdaptiveFrameRequest& r, FrameViews& views, Method method,
                                    FrameStats& passStats, AdaptiveFrameStats& s) {
  try {
    if (method == Method::Opbr) prepareOpbr(r, views, passStats, s.fallback, policy.pending() == Method::Ipbr);
    const int level = method == Method::Ipbr ? ipbrDrawnLevel : residentOpbrLevel;
    s.level = level;
    // Coarse first: a coarser level than the view's is not its final image.
    s.streaming = method == Method::Ipbr && level != ipbrLevelNow;
    const std::uint64_t revisionBefore = revision;
    trackRevision(r);
    refreshMeshes(r);
    // The camera (and step, and scene) of the frame before: the view is still, whatever size
    // this frame is (the server's moving frames are reduced, the still ones full size).
    const bool still = lastSeen && sameCamera(lastSeen->camera, r.camera) && lastSeen->step == r.step &&
                       lastSeen->revision == revision;
    lastSeen = Seen{r.camera, r.step, revision};
    // Playing, an I-PBR step shown again (the next one's bricks are still being read) is not
    // refined: its still frames would take the cores from the steps to come (each adds more
    // ensembles than the last), and a paused step refines as any still view does.
    if (r.playing && still && method == Method::Ipbr && lastImage && lastMethod == method) {
      s.method = method;
      s.unchanged = true;
      s.ensembles = backend->accumulatedEnsembles();
      return;
    }
    const EstimatorChoice estimator = chooseEstimator(r, method, still);
    s.estimator = estimator;
    // What was measured before a scene change or a switch (caches, warm-up) does not carry over.
    if (revision != revisionBefore) {
      costModel.markChange(Method::Ipbr, IpbrEstimator::Stochastic);
      costModel.markChange(Method::Ipbr, IpbrEstimator::Expected);
      costModel.markChange(Method::Opbr);
    } else if (lastMethod && lastMethod != method) {
      costModel.markChange(method, estimator.estimator);
    }
    ProgressiveRefinement& refinement = refinementFor(method, r.render.ensembles);
    const RefinementView refinementView{r.camera, r.render.base.width, r.render.base.height, r.step, method, revision};
    // A method change, or a failed frame before, starts the other method's accumulation
    // afresh; so does another estimator (their noise differs: one error estimate each).
    if (lastMethod != method || !lastImage) refinement.restart();
    if (method == Method::Ipbr && lastEstimator != estimator.estimator) refinement.restart();
    if (method == Method::Ipbr && accumulatedLevel != level) refinement.restart(); // a level streamed in
    const bool exact =
        method == Method::Ipbr && estimator.estimator == IpbrEstimator::Expected && surfacesExact(r.meshes);
    const RefinementStep plan =
        refinement.plan(refinementView, still && !exact ? stillHint(r, method, estimator.estimator) : 0, exact);
    s.method = method;
    if (plan.ensembles == 0 && lastImage) {
      s.unchanged = true;
      s.ensembles = plan.accumulated;
      s.refined = !s.streaming;
      return;
    }
    AdaptiveFrameRequest drawn = r;
    drawn.render.estimator = estimator.estimator;
    accumulate(drawn, views.at(level).grid(), method, refinement, plan, passStats, s);
    if (method == Method::Ipbr) {
      lastEstimator = estimator.estimator;
      accumulatedLevel = level;
    }
  } catch (const GpuBudgetExceeded& e) {
    forgetAccumulation();
    s.fallback = std::string("frame refused by the budget, previous image returned: ") + e.what();
    s.refused = true;
  } catch (const FrameCancelled&) {
    // The refinement counted ensembles the back end did not finish: the next frame restarts.
    forgetAccumulation();
    s.cancelled = true;
  }
}

void AdaptiveRenderer::Impl::forgetAccumulation() {
  ipbrRefinement.restart();
  if (opbrRefinement) opbrRefinement->restart();
  lastMethod.reset();
  lastEstimator.reset();
  accumulatedLevel.reset();
}

void AdaptiveRenderer::Impl::trackRevision(const AdaptiveFrameRequest& r) {
  if (layersNow != lastLayers || r.sceneRevision != callerRevision) {
    lastLayers = layersNow;
    callerRevision = r.sceneRevision;
    ++revision;
  }
}

void AdaptiveRenderer::Impl::refreshMeshes(const AdaptiveFrameRequest& r) {
  if (meshRevision == revision) return;
  meshRevision.reset(); // until the new ones are held: a refusal leaves none
  backend->setMeshes(r.meshes);
  meshRevision = revision;
}

void AdaptiveRenderer::Impl::accumulate(const AdaptiveFrameRequest& r, const GridGeometry& grid, Method method,
                                        ProgressiveRefinement& refinement, const RefinementStep& plan,
                                        const FrameStats& passStats, AdaptiveFrameStats& s) {
  const double started = workSeconds();
  backend->accumulate(EnsembleBatch{.method = method,
                                    .camera = r.camera,
                                    .grid = grid,
                                    .layers = r.layers,
                                    .step = r.step,
                                    .settings = r.render,
                                    .first = plan.accumulated - plan.ensembles,
                                    .count = plan.ensembles,
                                    .restart = plan.restart,
                                    .cancelled = &r.cancelled,
                                    .betweenSlices = &r.betweenSlices});
  Image refined = backend->resolve(); // waits for the device
  const double worked = workSeconds() - started;
  std::optional<Image> previous;
  if (!plan.restart && lastMethod == method) previous = std::move(lastImage);
  lastImage = std::move(refined);
  lastMethod = method;
  reportQuality(r, method, plan, previous, *lastImage, refinement);
  // A coarser level streamed in for the view's costs less than the view's own: the model,
  // which predicts the view's frames, learns only from those.
  if (!s.streaming) recordCost(r, method, r.render.estimator, plan.ensembles, worked, refinement);
  s.ensemblesThisFrame = plan.ensembles;
  if (method == Method::Opbr) s.particles = passStats.particles;
  s.ensembles = backend->accumulatedEnsembles();
  // The error estimate just reported may meet an RMSE target: this image is then the final one.
  s.refined = (plan.done || refinement.done()) && !s.streaming;
}

Image AdaptiveRenderer::Impl::currentImage(const AdaptiveFrameRequest& r) const {
  if (lastImage) return *lastImage;
  Image image(r.render.base.width, r.render.base.height);
  for (std::size_t i = 0; i < image.pixelCount(); ++i)
    for (int c = 0; c < 4; ++c)
      image.rgba[4 * i + static_cast<std::size_t>(c)] = static_cast<float>(r.render.base.background[c]);
  return image;
}

void AdaptiveRenderer::Impl::report(std::int64_t uploadedBefore, std::int64_t step, AdaptiveFrameStats& s) const {
  s.budget = account.limit();
  s.used = account.used();
  s.particleBytes = account.used(GpuMemoryUse::Particles);
  s.brickBytes = backend->brickBytes();
  s.residentBricks = backend->residentBricks();
  s.uploadedBricks = backend->uploadedBricks() - uploadedBefore;
  s.preparing = policy.pending();
  s.switchCount = policy.switchCount();
  if (!policy.history().empty()) s.lastSwitch = policy.history().back();
  s.choice = policy.choice();
  if (playbackChoice) // playing: the policy saw the method the choice forced
    s.choice = SwitchChoice{playbackChoice->method, playbackChoice->reason,
                            PredictedTimes{playbackTimes.of(Method::Opbr), playbackTimes.of(Method::Ipbr)}};
  s.cache = bricks.stats();
  s.step = step;
  s.stepsSkipped = stepsSkipped;
  s.particleCache = particleSets.stats();
  s.particleCacheHits = s.particleCache.memoryHits + s.particleCache.diskHits;
  s.particleCacheMisses = s.particleCache.misses;
}

std::int64_t AdaptiveRenderer::Impl::prepareIpbr(const AdaptiveFrameRequest& r, const FrameView& view,
                                                 std::int64_t maxUploads, bool mayReleaseParticles, FrameStats& stats,
                                                 std::string& fallback) {
  try {
    return backend->prepareBricks(view.bricks, r.step, r.layers, view.occupancy, view.visible, maxUploads, stats);
  } catch (const GpuBudgetExceeded&) {
    if (!mayReleaseParticles || account.used(GpuMemoryUse::Particles) == 0) throw;
    releaseParticles();
    fallback = "O-PBR particles released to make room for the I-PBR bricks";
    return backend->prepareBricks(view.bricks, r.step, r.layers, view.occupancy, view.visible, -1, stats);
  }
}

ProgressiveRefinement& AdaptiveRenderer::Impl::refinementFor(Method method, int sets) {
  if (method == Method::Ipbr) return ipbrRefinement;
  if (!opbrRefinement || opbrSets != sets) {
    RefinementSettings r = settings.refinement;
    r.maxEnsembles = sets;
    r.targetEnsembles = std::min(r.targetEnsembles == 0 ? sets : r.targetEnsembles, sets);
    r.movingEnsembles = std::min(r.movingEnsembles, sets);
    r.stillEnsemblesPerFrame = std::min(r.stillEnsemblesPerFrame, sets);
    opbrRefinement.emplace(r);
    opbrSets = sets;
  }
  return *opbrRefinement;
}

AdaptiveRenderer::AdaptiveRenderer(std::unique_ptr<ProgressiveBackend> backend, BrickCache& bricks,
                                   const AdaptiveRendererSettings& settings) {
  settings.validate();
  APBR_CHECK(backend != nullptr, "an adaptive renderer needs a back end");
  impl_ = std::make_unique<Impl>(std::move(backend), bricks, settings);
}

AdaptiveRenderer::~AdaptiveRenderer() = default;

const SwitchPolicy& AdaptiveRenderer::policy() const { return impl_->policy; }
std::int64_t AdaptiveRenderer::uploadedBricks() const { return impl_->backend->uploadedBricks(); }

bool AdaptiveRenderer::stepReady(const AdaptiveFrameRequest& request, std::int64_t step) const {
  const Impl& m = *impl_;
  if (m.playbackMethod == Method::Ipbr) return m.ipbrPlayback.ready(request, step, m.ipbrPlayback.level());
  return m.ready(m.specFor(request), step);
}

Image AdaptiveRenderer::frame(const AdaptiveFrameRequest& request, double now, AdaptiveFrameStats* statsOut) {
  const auto start = std::chrono::steady_clock::now();
  Impl& m = *impl_;
  const double workStart = m.workSeconds();
  m.validate(request);
  m.requestNow = &request;
  struct Done {
    Impl& m;
    ~Done() { m.requestNow = nullptr; }
  } done{m};
  AdaptiveFrameStats s;
  s.backend = m.backend->backend();
  m.layersNow = layersSignature(request.layers);
  // While playing, the method and the step shown (playbackRequest); else the request.
  const std::optional<AdaptiveFrameRequest> played = m.playbackRequest(request);
  const AdaptiveFrameRequest& r = played ? *played : request;
  const std::int64_t uploadedBefore = m.backend->uploadedBricks();

  // Level 0's visible bricks choose I-PBR's level of detail; S_D and the switch count that level.
  FrameViews views(m.bricks, r);
  m.ipbrLevelNow = m.ipbrLevelFor(r, views);
  s.ipbrLevel = m.ipbrLevelNow;
  s.levelCount = m.bricks.levelCount();
  m.measure(r, views.at(m.ipbrLevelNow), s);
  FrameStats passStats;  // the back end's counts: alive until the ensembles are drawn
  m.minimumRadius = 0.0; // a coarsening this frame's retry asks for (below), none yet
  m.advanceSwitch(r, views, now, passStats, s);
  const Method method = m.methodThisFrame(r, views.at(m.ipbrDrawnLevel), passStats, s);
  const auto seenBefore = m.lastSeen;
  const std::string fallbackBefore = s.fallback;
  m.render(r, views, method, passStats, s);
  // O-PBR sets that fit but left too little for their projection: the frame again with coarser
  // particles, rather than a refusal.
  for (int tries = 0; s.refused && method == Method::Opbr && m.coarsenAfterRefusedProjection(tries); ++tries) {
    m.lastSeen = seenBefore;
    s.refused = false;
    s.fallback = fallbackBefore;
    appendFallback(s.fallback, "O-PBR projection refused by the budget; particles coarsened");
    passStats = FrameStats{};
    m.render(r, views, method, passStats, s);
  }

  Image image = s.cancelled ? Image{} : m.currentImage(r);
  m.report(uploadedBefore, r.step, s);
  if (request.playing) m.playedFrame(r, s, m.workSeconds() - workStart);
  s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (statsOut) *statsOut = s;
  return image;
}

} // namespace apbr::renderer
