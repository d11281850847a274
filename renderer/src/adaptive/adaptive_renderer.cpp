// AdaptiveRenderer: the APBR frame loop (see the header), GL-free. It decides; the back end
// (ProgressiveBackend) holds the data and draws. Unlike Renderer::render (one finished image per
// call, the other method released), the accumulation here lives across frames for progressive
// refinement, and both methods' data may stay resident together.
#include "apbr/renderer/adaptive_renderer.hpp"

#include "adaptive/brick_prefetcher.hpp"
#include "adaptive/particle_sets.hpp"
#include "adaptive/playback_step.hpp"
#include "adaptive/progressive_backend.hpp"
#include "adaptive/same_camera.hpp"
#include "adaptive/step_generator.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/level_of_detail.hpp"

#include <algorithm>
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

namespace {

/// Radius doublings tried when the particle sets do not fit the budget (64x fewer particles).
constexpr int kCoarserTries = 3;

/// What one frame sees of one level of detail: the occupied bricks, those in the view frustum,
/// and both together; `bricks` is the cache's view of that level.
struct FrameView {
  FrameView(BrickCache& levelBricks, const AdaptiveFrameRequest& r)
      : bricks(levelBricks), occupancy(levelBricks.source(), r.step, r.layers),
        frustum(r.camera, r.render.base.width, r.render.base.height, levelBricks.source().info().grid),
        visible(frustum.visibleBricks(occupancy)) {}
  BrickCache& bricks;
  BrickOccupancy occupancy;
  FrustumQuery frustum;
  std::vector<std::int64_t> visible;
  const GridGeometry& grid() const { return bricks.source().info().grid; }
};

/// The frame's views of the levels it draws, each made when first asked for (level 0's always:
/// its visible bricks choose I-PBR's level).
class FrameViews {
public:
  FrameViews(BrickCache& whole, const AdaptiveFrameRequest& r)
      : whole_(whole), request_(r), views_(static_cast<std::size_t>(whole.levelCount())) {}
  const FrameView& at(int level) {
    std::optional<FrameView>& v = views_.at(static_cast<std::size_t>(level));
    if (!v) v.emplace(whole_.level(level), request_);
    return *v;
  }

private:
  BrickCache& whole_;
  const AdaptiveFrameRequest& request_;
  std::vector<std::optional<FrameView>> views_; // per level
};

/// Whether every surface is drawn the same in every ensemble (opacity 1): then I-PBR's expected
/// estimator has no variance, and one ensemble is the exact image.
bool surfacesExact(const std::vector<TriangleMesh>& meshes) {
  return std::all_of(meshes.begin(), meshes.end(), [](const TriangleMesh& m) { return m.opacity >= 1.0f; });
}

void appendFallback(std::string& fallback, const std::string& why) {
  fallback = (fallback.empty() ? "" : fallback + "; ") + why;
}

} // namespace

struct AdaptiveRenderer::Impl {
  Impl(std::unique_ptr<ProgressiveBackend> b, BrickCache& bc, const AdaptiveRendererSettings& s)
      : backend(std::move(b)), account(backend->account()), bricks(bc), settings(s), policy(s.policy),
        costModel(s.cost), ipbrRefinement(s.refinement),
        particleSets(bc,
                     ParticleCacheSettings{s.particleCacheBytes, s.particleCacheDirectory, s.particleDiskCacheBytes}),
        maxSetParticles(backend->maxParticlesPerSet()), prefetcher(bc, s.prefetchQueueLimit),
        stepGenerator([this](const ParticleSetSpec& spec, std::int64_t step, const std::atomic<bool>& stale) {
          particleSets.generateStep(spec, step, stale);
        }) {
    backend->setParticleProvider(
        [this](const particles::GenerationPlan& plan, std::int64_t step, int e, std::uint32_t seed) {
          ParticleSet set = particleSets.merged(plan, step, e, seed, preparingRadius);
          providedParticles = static_cast<std::int64_t>(set.particles.size());
          return set;
        });
  }

  std::unique_ptr<ProgressiveBackend> backend; // first: destroyed last, once the threads below stop
  GpuMemoryAccount& account;
  BrickCache& bricks;
  AdaptiveRendererSettings settings;
  SwitchPolicy policy;
  MethodCostModel costModel; // what this renderer's frames cost, for the policy's cost-aware choice
  ProgressiveRefinement ipbrRefinement;
  std::optional<ProgressiveRefinement> opbrRefinement; // targets capped at Lr, remade when Lr changes
  int opbrSets = 0;
  std::optional<std::uint64_t> meshRevision; // of the meshes the back end holds; none: none held
  std::string lastLayers;
  std::uint64_t revision = 0; // sceneRevision with the layer changes folded in
  std::uint64_t callerRevision = 0;
  std::optional<Image> lastImage;
  std::optional<Method> lastMethod;
  std::optional<IpbrEstimator> lastEstimator; // of the accumulation in lastImage (I-PBR)
  struct Seen {
    Camera camera;
    std::int64_t step = 0;
    std::uint64_t revision = 0;
  };
  std::optional<Seen> lastSeen; // the previous frame's view: the same camera again is a still view
  CachedParticleSets particleSets;
  std::int64_t maxSetParticles = 0; // ProgressiveBackend::maxParticlesPerSet
  double preparingRadius = 1.0;     // the radius of the sets the back end asks the provider for
  std::int64_t stepsSkipped = 0;
  struct Shown {
    std::int64_t step = 0;
    std::string signature; // ParticleSetSpec::signature
  };
  std::optional<Shown> opbrShown;       // playback: the step whose sets the back end holds now
  std::optional<double> residentRadius; // of the sets the back end holds, if any
  /// The particles of the last set the provider made (CPU sets), and what they say of the
  /// particle density of those layers.
  std::optional<std::int64_t> providedParticles;
  struct Density {
    std::string key; // the layers' signature
    double particlesTimesRadius2 = 0.0;
  };
  std::optional<Density> density;
  std::int64_t learnedBytesToHoldParticle = 0; // coarsenAfterRefusedProjection's
  double minimumRadius = 0.0;                  // of this frame's O-PBR sets (0: none)
  int residentOpbrLevel = 0;            // of detail of those sets
  int ipbrLevelNow = 0;                 // of detail I-PBR chooses for this frame's view (S_D's)
  int ipbrDrawnLevel = 0;               // what I-PBR draws: ipbrLevelNow, or coarser while streamed
  std::optional<int> accumulatedLevel;  // of the I-PBR accumulation in lastImage
  /// A view and its chosen I-PBR level (coarse first): the one being streamed, or the last one
  /// found with all of its bricks in the host cache.
  struct StreamView {
    Camera camera;
    std::int64_t step = 0;
    std::string layers; // layersSignature
    std::uint64_t sceneRevision = 0;
    int level = 0;
    bool operator==(const StreamView& o) const {
      return sameCamera(camera, o.camera) && step == o.step && layers == o.layers &&
             sceneRevision == o.sceneRevision && level == o.level;
    }
  };
  std::optional<StreamView> streamingView; // its read-ahead was requested and is not yet all held
  std::optional<StreamView> settledView;   // its chosen level was all held: drawn without checks
  BrickPrefetcher prefetcher;           // its thread stops before the cache's users go
  StepGenerator stepGenerator;          // last: its thread stops first (it uses the members above)

  const DatasetInfo& info() const { return bricks.source().info(); }

  /// The request checks every back end makes (validateFrameRequest's parts).
  void validate(const AdaptiveFrameRequest& r) const {
    validateFrameSettings(r.render);
    validateFrameScene(info(), r.step, r.layers);
    r.camera.validate();
  }

  double resolvedRadius(const AdaptiveFrameRequest& r) const {
    if (r.render.particles.radius > 0.0) return r.render.particles.radius;
    return bucketParticleRadius(
        defaultParticleRadius(r.camera, r.render.base.width, r.render.base.height, info().grid));
  }

  /// O-PBR's level of detail for particles of `radius` (level_of_detail.hpp).
  int opbrLevelFor(double radius) const { return opbrLevel(radius, info().grid, bricks.levelCount(), settings.lod); }

  ParticleSetSpec specFor(const AdaptiveFrameRequest& r) const {
    const double radius = resolvedRadius(r);
    return makeParticleSetSpec(r.layers, radius, r.render.ensembles, r.render.seed, r.render.particles.maxPerCell,
                               std::min(r.render.particles.maxParticles, maxSetParticles), opbrLevelFor(radius));
  }

  /// Whether `step` can be drawn now without generating anything.
  bool ready(const ParticleSetSpec& spec, std::int64_t step) const {
    return (opbrShown && opbrShown->step == step && opbrShown->signature == spec.signature) ||
           particleSets.cached(spec, step);
  }

  /// Playback: O-PBR from the step's cached sets, made by the generator thread; a step not ready
  /// shows the newest ready one instead. Only when nothing of this spec was ever ready (the first
  /// frame, or a TF or radius change) does the frame wait for its step's generation. Paused: no
  /// change to the request (none returned), and the generator stops.
  std::optional<AdaptiveFrameRequest> playbackRequest(const AdaptiveFrameRequest& request) {
    if (!request.playing) {
      stepGenerator.cancel();
      return std::nullopt;
    }
    const std::int64_t stepCount = info().stepCount();
    const ParticleSetSpec spec = specFor(request);
    const bool isReady = ready(spec, request.step);
    std::vector<std::int64_t> steps =
        playbackJob(stepCount, request.step, isReady, request.upcomingSteps, settings.prefetchSteps);
    // A step the generator finished but the cache no longer holds (evicted): make it again.
    const std::vector<std::int64_t> done = stepGenerator.completed();
    const bool evicted = !isReady && std::find(done.begin(), done.end(), request.step) != done.end();
    stepGenerator.request(spec, std::move(steps), evicted);
    AdaptiveFrameRequest played = request;
    played.mode = ModeRequest::Opbr;
    if (isReady) return played;
    if (const auto failure = stepGenerator.takeFailure(request.step))
      throw DataError("particles of step " + std::to_string(request.step) + " could not be made: " + *failure);
    if (opbrShown && opbrShown->signature == spec.signature) {
      played.step = newestReadyStep(stepCount, opbrShown->step, request.step, stepGenerator.completed(),
                                    [&](std::int64_t t) { return ready(spec, t); });
      ++stepsSkipped;
    }
    return played;
  }

  /// S_D and S_GPU for the policy, with what the frame sees.
  void measure(const AdaptiveFrameRequest& r, const FrameView& view, AdaptiveFrameStats& s) const {
    s.deviceFreeBytes = backend->deviceFreeBytes();
    const ResidencyEstimate estimate =
        estimateResidency(view.bricks.source().info(), r.layers, view.occupancy, view.frustum, account,
                          s.deviceFreeBytes, backend->brickLayout());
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

  QualityTarget qualityTarget() const {
    const RefinementSettings& refinement = settings.refinement;
    return QualityTarget{refinement.targetEnsembles, refinement.targetRmse, refinement.maxEnsembles};
  }

  /// Each method's predicted time to the refinement's target at this frame's image size: I-PBR
  /// up to the refinement's bound, with the estimator its still frames take (the expected one
  /// where chooseEstimator may take it and it was measured, if that is sooner), O-PBR up to its
  /// Lr sets. With an ensemble target beyond Lr (the server's defaults, Lr 2 and 256) O-PBR has
  /// none: MethodCostModel::ensemblesToTarget says why.
  PredictedTimes predictTimes(const AdaptiveFrameRequest& r) const {
    const RefinementSettings& refinement = settings.refinement;
    const QualityTarget target = qualityTarget();
    const int width = r.render.base.width, height = r.render.base.height;
    PredictedTimes predicted;
    const bool autoEstimator =
        r.mode == ModeRequest::Auto && r.render.estimator == IpbrEstimator::Stochastic && surfacesExact(r.meshes);
    predicted.ipbr =
        costModel.predictSeconds(Method::Ipbr, width, height, target, refinement.maxEnsembles, r.render.estimator);
    if (autoEstimator) {
      const std::optional<double> expected = exactFrameSeconds(width, height);
      if (expected && (!predicted.ipbr || *expected < *predicted.ipbr)) predicted.ipbr = expected;
    }
    predicted.opbr =
        costModel.predictSeconds(Method::Opbr, width, height, target, std::min(r.render.ensembles, refinement.maxEnsembles));
    return predicted;
  }

  /// The time of the expected estimator's one exact ensemble (no surface drawn stochastically):
  /// whatever the target, that frame is final. None before it was measured at this size.
  std::optional<double> exactFrameSeconds(int width, int height) const {
    return costModel.secondsPerEnsemble(Method::Ipbr, width, height, IpbrEstimator::Expected);
  }

  /// The I-PBR estimator of this frame. The request's estimator, but in mode auto for a still
  /// view (the camera of the frame before) asking for the stochastic one: the expected
  /// estimator where it is exact (no surface or only opaque ones) and predicted to reach the
  /// target sooner, or not measured yet at this size (one frame finds out, and it is the final
  /// image). Both estimators converge to the same image; the stochastic one stays for moving
  /// frames (its first-birth rays stop early: the quickest noisy image). With semi-transparent
  /// surfaces the expected estimator is still correct (each ensemble draws the surfaces, the
  /// volume is composited exactly up to the surviving one, so its variance is at most the
  /// stochastic one's) but not exact, and each of its frames composites the volume behind the
  /// surfaces down to termination: several times a stochastic frame's cost, with a noise the
  /// model has not measured. It is not chosen there.
  EstimatorChoice chooseEstimator(const AdaptiveFrameRequest& r, Method method, bool still) const {
    const IpbrEstimator asked = r.render.estimator;
    if (method != Method::Ipbr) return {asked, EstimatorReason::Requested};
    if (r.mode != ModeRequest::Auto || asked == IpbrEstimator::Expected) return {asked, EstimatorReason::Requested};
    if (!still) return {asked, EstimatorReason::Moving};
    if (!surfacesExact(r.meshes)) return {asked, EstimatorReason::SurfacesNotExact};
    const int width = r.render.base.width, height = r.render.base.height;
    const std::optional<double> expected = exactFrameSeconds(width, height);
    if (!expected) return {IpbrEstimator::Expected, EstimatorReason::ExpectedNotMeasured};
    const std::optional<double> stochastic = costModel.predictSeconds(
        Method::Ipbr, width, height, qualityTarget(), settings.refinement.maxEnsembles, IpbrEstimator::Stochastic);
    if (!stochastic || *expected < *stochastic) return {IpbrEstimator::Expected, EstimatorReason::ExpectedSooner};
    return {IpbrEstimator::Stochastic, EstimatorReason::StochasticSooner};
  }

  /// For a still view: the ensembles the stochastic estimator is predicted to need from the c
  /// of earlier views at this size (0: none known), so the first full-size frame renders them.
  int stillHint(const AdaptiveFrameRequest& r, Method method, IpbrEstimator estimator) const {
    if (settings.refinement.targetRmse <= 0.0) return 0;
    const std::optional<int> n =
        costModel.ensemblesToTarget(method, r.render.base.width, r.render.base.height, qualityTarget(),
                                    settings.refinement.maxEnsembles, estimator);
    return n && *n > 1 ? *n : 0;
  }

  /// The seconds the cost model measures with (AdaptiveRendererSettings::workClock).
  double workSeconds() const {
    if (settings.workClock) return settings.workClock();
    return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
  }

  /// One frame's ensembles and their time into the cost model, with the refinement's error
  /// estimate where it has one (an RMSE target).
  void recordCost(const AdaptiveFrameRequest& r, Method method, IpbrEstimator estimator, int ensembles, double seconds,
                  const ProgressiveRefinement& refinement) {
    const int width = r.render.base.width, height = r.render.base.height;
    costModel.recordFrame(method, width, height, ensembles, std::max(0.0, seconds), estimator);
    if (const std::optional<double> rmse = refinement.estimatedRmse())
      costModel.recordRmse(method, width, height, *rmse, refinement.accumulated(), estimator);
  }

  /// The bricks level `level`'s visible ones read (BrickPrefetcher's prefetchKeys), the visible
  /// ones nearest the eye first, keyed by that level.
  std::vector<BrickKey> levelKeys(const AdaptiveFrameRequest& r, FrameViews& views, int level) {
    const FrameView& view = views.at(level);
    const BrickGrid& grid = view.occupancy.grid();
    std::vector<BrickKey> keys =
        prefetchKeys(nearestFirst(r.camera, view.grid(), grid, view.visible), r.layers, r.step, grid);
    for (BrickKey& key : keys) key.level = level;
    return keys;
  }

  /// Coarse first (LevelOfDetailSettings::coarseFirst): the level I-PBR draws this frame for the
  /// chosen level `chosen`, and the read-ahead that brings the chosen one. The chosen level when
  /// its bricks are all in the host cache, or levels of detail or coarse first are off (LOD off
  /// draws level 0 only, coarse frames included), or it is the coarsest, or the
  /// read-ahead of this view ended without all of them (a host cache smaller than the level, a
  /// failed read): the frame then reads what it lacks itself, as without coarse first.
  /// Otherwise the finest coarser level that is all in the cache, or the coarsest level (one
  /// brick per field when the pyramid is complete: read now). A still view's next frame waits
  /// for the read-ahead up to streamWaitSeconds (asking request.cancelled), so a view that
  /// sharpens costs a bounded frame rate, not frames that find nothing new. `requested`: a new
  /// read-ahead was queued.
  int streamLevel(const AdaptiveFrameRequest& r, FrameViews& views, int chosen, bool& requested) {
    const int coarsest = bricks.levelCount() - 1;
    if (!settings.lod.enabled || !settings.lod.coarseFirst || r.playing || chosen >= coarsest) {
      streamingView.reset();
      return chosen;
    }
    const StreamView here{r.camera, r.step, layersSignature(r.layers), r.sceneRevision, chosen};
    if (settledView == here) return chosen; // resident since: its bricks are the back end's now
    // Each level's keys once per frame (a sort and a neighbour walk over its visible bricks).
    std::vector<std::optional<std::vector<BrickKey>>> keysOf(static_cast<std::size_t>(coarsest + 1));
    const auto keys = [&](int level) -> const std::vector<BrickKey>& {
      std::optional<std::vector<BrickKey>>& k = keysOf[static_cast<std::size_t>(level)];
      if (!k) k = levelKeys(r, views, level);
      return *k;
    };
    const std::vector<BrickKey>& wanted = keys(chosen);
    const auto settle = [&] {
      streamingView.reset();
      settledView = here;
      return chosen;
    };
    if (bricks.holdsAll(wanted)) return settle();
    if (streamingView == here) {
      const bool ended = prefetcher.waitIdle(settings.lod.streamWaitSeconds, r.cancelled);
      if (ended || bricks.holdsAll(wanted)) return settle();
    } else {
      std::vector<BrickKey> queue; // the coarsest level first, the chosen one last
      for (int level = coarsest; level >= chosen; --level) queue.insert(queue.end(), keys(level).begin(), keys(level).end());
      prefetcher.request(std::move(queue));
      streamingView = here;
      requested = true;
    }
    for (int level = chosen + 1; level < coarsest; ++level)
      if (bricks.holdsAll(keys(level))) return level;
    return coarsest;
  }

  /// The policy's decision for this frame, and one step of a pending switch: a chunk of the
  /// bricks for I-PBR (read ahead on the prefetcher), or the particle sets for O-PBR (at once).
  /// Heading for I-PBR, it sets the level I-PBR draws (streamLevel).
  void advanceSwitch(const AdaptiveFrameRequest& r, FrameViews& views, double now, FrameStats& passStats,
                     AdaptiveFrameStats& s) {
    policy.setMode(r.mode);
    const SwitchDecision decision = policy.update(s.dataBytes, s.gpuBytes, now, predictTimes(r));
    if (decision.cancelled) prefetcher.cancel();
    const Method heading = decision.prepare.value_or(decision.render);
    bool streamed = false;
    ipbrDrawnLevel = heading == Method::Ipbr ? streamLevel(r, views, ipbrLevelNow, streamed) : ipbrLevelNow;
    const FrameView& view = views.at(ipbrDrawnLevel);
    if (decision.prepare == Method::Ipbr) {
      if (decision.requested && !streamed) prefetcher.request(levelKeys(r, views, ipbrDrawnLevel));
      try {
        s.bricksMissing = prepareIpbr(r, view, settings.uploadsPerFrame, true, passStats, s.fallback);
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

  /// The method in use, with all of its visible bricks resident for I-PBR; a refusal there
  /// falls back to O-PBR for this frame.
  Method methodThisFrame(const AdaptiveFrameRequest& r, const FrameView& view, FrameStats& passStats,
                         AdaptiveFrameStats& s) {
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

  /// The frame's ensembles with `method`, or nothing when the refinement is done and nothing
  /// changed. Where nothing fits, not even O-PBR with the bricks freed, the last image stays,
  /// and the next frame that fits starts its accumulation afresh.
  void render(const AdaptiveFrameRequest& r, FrameViews& views, Method method, FrameStats& passStats,
              AdaptiveFrameStats& s) {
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
      const RefinementView refinementView{r.camera, r.render.base.width, r.render.base.height, r.step, method,
                                          revision};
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

  /// The next frame restarts its method's accumulation (after a refused or cancelled one).
  void forgetAccumulation() {
    ipbrRefinement.restart();
    if (opbrRefinement) opbrRefinement->restart();
    lastMethod.reset();
    lastEstimator.reset();
    accumulatedLevel.reset();
  }

  /// A TF or field edit of the layers counts as a scene change, as a new sceneRevision does.
  void trackRevision(const AdaptiveFrameRequest& r) {
    const std::string layers = layersSignature(r.layers);
    if (layers != lastLayers || r.sceneRevision != callerRevision) {
      lastLayers = layers;
      callerRevision = r.sceneRevision;
      ++revision;
    }
  }

  void refreshMeshes(const AdaptiveFrameRequest& r) {
    if (meshRevision == revision) return;
    meshRevision.reset(); // until the new ones are held: a refusal leaves none
    backend->setMeshes(r.meshes);
    meshRevision = revision;
  }

  /// The plan's ensembles into the accumulation, and the refined image read back.
  /// `grid`: of the level of detail the method's data comes from.
  void accumulate(const AdaptiveFrameRequest& r, const GridGeometry& grid, Method method,
                  ProgressiveRefinement& refinement, const RefinementStep& plan, const FrameStats& passStats,
                  AdaptiveFrameStats& s) {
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

  /// Feeds the refinement's error estimate, without which an RMSE (PSNR) target never ends a
  /// refinement. I-PBR's expected estimator without meshes, or with opaque ones only, has no
  /// variance: every ensemble is the same image, which is final whatever the target (an
  /// ensemble count too). Otherwise the change this frame's ensembles made to the refined image
  /// estimates the per-ensemble variance (ProgressiveRefinement's comment derives it).
  static void reportQuality(const AdaptiveFrameRequest& r, Method method, const RefinementStep& plan,
                            const std::optional<Image>& previous, const Image& current,
                            ProgressiveRefinement& refinement) {
    if (method == Method::Ipbr && r.render.estimator == IpbrEstimator::Expected && surfacesExact(r.meshes)) {
      refinement.reportExact();
      if (refinement.usesErrorEstimate()) refinement.reportVariance(0.0);
      return;
    }
    if (!refinement.usesErrorEstimate()) return; // a full-image pass per frame, only for an RMSE target
    if (plan.restart || !previous || previous->rgba.size() != current.rgba.size() || current.rgba.empty()) return;
    double sum = 0.0;
    for (std::size_t i = 0; i < current.rgba.size(); ++i) {
      const double d = static_cast<double>(current.rgba[i]) - previous->rgba[i];
      sum += d * d;
    }
    refinement.reportDifference(sum / static_cast<double>(current.rgba.size()));
  }

  /// The latest image, or the background where none was ever rendered.
  Image currentImage(const AdaptiveFrameRequest& r) const {
    if (lastImage) return *lastImage;
    Image image(r.render.base.width, r.render.base.height);
    for (std::size_t i = 0; i < image.pixelCount(); ++i)
      for (int c = 0; c < 4; ++c)
        image.rgba[4 * i + static_cast<std::size_t>(c)] = static_cast<float>(r.render.base.background[c]);
    return image;
  }

  /// The figures after the frame: memory, residency, the switch, the caches, playback.
  void report(std::int64_t uploadedBefore, std::int64_t step, AdaptiveFrameStats& s) const {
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
    s.cache = bricks.stats();
    s.step = step;
    s.stepsSkipped = stepsSkipped;
    s.particleCache = particleSets.stats();
    s.particleCacheHits = s.particleCache.memoryHits + s.particleCache.diskHits;
    s.particleCacheMisses = s.particleCache.misses;
  }

  /// Prepares the particle sets, freeing the bricks first if the budget needs their room. With
  /// `keepRadius` (a switch to I-PBR is pending) the resident sets' radius is kept although the
  /// zoom moved the automatic one: those frames only bridge the switch, and new sets for them
  /// would stall it (a whole generation in one frame).
  void prepareOpbr(const AdaptiveFrameRequest& r, FrameViews& views, FrameStats& stats, std::string& fallback,
                   bool keepRadius = false) {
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
    const std::string densityKey = layersSignature(r.layers);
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

  /// Makes the visible bricks resident, at most `maxUploads` slots now, freeing the particles
  /// if the budget needs their room and `mayReleaseParticles`; then every missing slot is
  /// uploaded now (a longer frame, never a gap). Returns the slots still missing.
  std::int64_t prepareIpbr(const AdaptiveFrameRequest& r, const FrameView& view, std::int64_t maxUploads,
                           bool mayReleaseParticles, FrameStats& stats, std::string& fallback) {
    try {
      return backend->prepareBricks(view.bricks, r.step, r.layers, view.occupancy, view.visible, maxUploads, stats);
    } catch (const GpuBudgetExceeded&) {
      if (!mayReleaseParticles || account.used(GpuMemoryUse::Particles) == 0) throw;
      releaseParticles();
      fallback = "O-PBR particles released to make room for the I-PBR bricks";
      return backend->prepareBricks(view.bricks, r.step, r.layers, view.occupancy, view.visible, -1, stats);
    }
  }

  /// After a frame whose O-PBR sets fit but whose projection did not: the next try of the frame
  /// asks for particles twice as large, and the cost of a particle held and projected is at
  /// least what this one showed (the room there was over its particles), so later views predict
  /// with it. False when there is nothing to coarsen.
  bool coarsenAfterRefusedProjection(int tries) {
    if (tries >= kCoarserTries || !residentRadius || account.used(GpuMemoryUse::Particles) == 0) return false;
    const std::int64_t particles = account.used(GpuMemoryUse::Particles) / std::int64_t(sizeof(Particle));
    const std::int64_t room = account.available() + account.used(GpuMemoryUse::Particles);
    learnedBytesToHoldParticle = std::max(learnedBytesToHoldParticle, room / std::max<std::int64_t>(particles, 1) + 1);
    minimumRadius = 2.0 * *residentRadius;
    releaseParticles();
    return true;
  }

  /// The particles of a set the provider made at `radius` just now, as N r^2 (a set's count
  /// goes as 1 / r^2 for one TF, wherever the camera is: sets cover the whole volume).
  void measureDensity(const std::string& key, double radius) {
    if (providedParticles && *providedParticles > 0)
      density = Density{key, double(*providedParticles) * radius * radius};
  }

  void releaseParticles() {
    backend->releaseParticles();
    opbrShown.reset();
    residentRadius.reset();
  }

  ProgressiveRefinement& refinementFor(Method method, int sets) {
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
};

const char* estimatorReasonName(EstimatorReason reason) {
  switch (reason) {
  case EstimatorReason::Requested:
    return "requested";
  case EstimatorReason::Moving:
    return "moving";
  case EstimatorReason::SurfacesNotExact:
    return "surfaces_not_exact";
  case EstimatorReason::ExpectedNotMeasured:
    return "expected_not_measured";
  case EstimatorReason::ExpectedSooner:
    return "expected_sooner";
  case EstimatorReason::StochasticSooner:
    return "stochastic_sooner";
  }
  return "unknown";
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
  return impl_->ready(impl_->specFor(request), step);
}

Image AdaptiveRenderer::frame(const AdaptiveFrameRequest& request, double now, AdaptiveFrameStats* statsOut) {
  const auto start = std::chrono::steady_clock::now();
  Impl& m = *impl_;
  m.validate(request);
  AdaptiveFrameStats s;
  s.backend = m.backend->backend();
  // While playing, the step shown (the newest ready one) and O-PBR forced; else the request.
  const std::optional<AdaptiveFrameRequest> played = m.playbackRequest(request);
  const AdaptiveFrameRequest& r = played ? *played : request;
  const std::int64_t uploadedBefore = m.backend->uploadedBricks();

  // Level 0's visible bricks choose I-PBR's level of detail; S_D and the switch count that level.
  FrameViews views(m.bricks, r);
  const FrameView& whole = views.at(0);
  m.ipbrLevelNow = ipbrLevel(r.camera, r.lodHeight > 0 ? r.lodHeight : r.render.base.height, whole.grid(), whole.occupancy.grid(), whole.visible,
                             m.bricks.levelCount(), m.settings.lod);
  s.ipbrLevel = m.ipbrLevelNow;
  s.levelCount = m.bricks.levelCount();
  m.measure(r, views.at(m.ipbrLevelNow), s);
  FrameStats passStats; // the back end's counts: alive until the ensembles are drawn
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
  s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (statsOut) *statsOut = s;
  return image;
}

} // namespace apbr::renderer
