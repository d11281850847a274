#pragma once
// The adaptive renderer's state and steps (AdaptiveRenderer::Impl), private to the renderer. The
// frame loop is in adaptive_renderer.cpp; each other responsibility has its own file:
// playback_frames.cpp (a playing frame's method and step), estimator_choice.cpp (the predicted times,
// I-PBR's estimator and the quality reports), coarse_first.cpp (the level drawn while a view's
// bricks stream in) and opbr_preparation.cpp (particle sets that fit the budget).
#include "adaptive/brick_prefetcher.hpp"
#include "adaptive/ipbr_playback.hpp"
#include "adaptive/particle_sets.hpp"
#include "adaptive/playback_method.hpp"
#include "adaptive/progressive_backend.hpp"
#include "adaptive/same_camera.hpp"
#include "adaptive/step_generator.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/level_of_detail.hpp"

#include <algorithm>
#include <chrono>
#include <optional>
#include <string>
#include <vector>

namespace apbr::renderer {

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
inline bool surfacesExact(const std::vector<TriangleMesh>& meshes) {
  return std::all_of(meshes.begin(), meshes.end(), [](const TriangleMesh& m) { return m.opacity >= 1.0f; });
}

inline void appendFallback(std::string& fallback, const std::string& why) {
  fallback = (fallback.empty() ? "" : fallback + "; ") + why;
}

struct AdaptiveRenderer::Impl {
  Impl(std::unique_ptr<ProgressiveBackend> b, BrickCache& bc, const AdaptiveRendererSettings& s);

  std::unique_ptr<ProgressiveBackend> backend; // first: destroyed last, once the threads below stop
  /// The frame being drawn, while frame() runs (the particle provider asks for its withoutDevice).
  const AdaptiveFrameRequest* requestNow = nullptr;
  GpuMemoryAccount& account;
  BrickCache& bricks;
  AdaptiveRendererSettings settings;
  SwitchPolicy policy;
  MethodCostModel costModel; // what this renderer's frames cost, for the policy's cost-aware choice
  ProgressiveRefinement ipbrRefinement;
  std::optional<ProgressiveRefinement> opbrRefinement; // targets capped at Lr, remade when Lr changes
  int opbrSets = 0;
  std::optional<std::uint64_t> meshRevision; // of the meshes the back end holds; none: none held
  std::string layersNow;                     // layersSignature of this frame's layers, made once a frame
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
  int residentOpbrLevel = 0;                   // of detail of those sets
  int ipbrLevelNow = 0;                        // of detail I-PBR chooses for this frame's view (S_D's)
  int ipbrDrawnLevel = 0;                      // what I-PBR draws: ipbrLevelNow, or coarser while streamed
  std::optional<int> accumulatedLevel;         // of the I-PBR accumulation in lastImage
  /// A view and its chosen I-PBR level (coarse first): the one being streamed, or the last one
  /// found with all of its bricks in the host cache.
  struct StreamView {
    Camera camera;
    std::int64_t step = 0;
    std::string layers; // layersSignature
    std::uint64_t sceneRevision = 0;
    int level = 0;
    bool operator==(const StreamView& o) const {
      return sameCamera(camera, o.camera) && step == o.step && layers == o.layers && sceneRevision == o.sceneRevision &&
             level == o.level;
    }
  };
  std::optional<StreamView> streamingView; // its read-ahead was requested and is not yet all held
  std::optional<StreamView> settledView;   // its chosen level was all held: drawn without checks
  BrickPrefetcher prefetcher;              // its thread stops before the cache's users go
  IpbrPlayback ipbrPlayback;               // playback's I-PBR steps (read ahead on the prefetcher)
  std::optional<Method> playbackMethod;    // of the previous playing frame; none: not playing
  /// This playing frame's choice (the stats report it: the policy sees the method it forces).
  std::optional<PlaybackChoice> playbackChoice;
  PlaybackFrameTimes playbackTimes;        // measured playing frames whose data was ready, per method
  bool playedStepReady = false;            // this playing frame's step had its data ready
  /// The step the previous playing frame drew.
  std::optional<std::int64_t> lastPlayedStep;
  StepGenerator stepGenerator; // last: its thread stops first (it uses the members above)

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

  /// I-PBR's level of detail for `r`'s view (what S_D counts), from level 0's visible bricks.
  int ipbrLevelFor(const AdaptiveFrameRequest& r, FrameViews& views) const {
    const FrameView& whole = views.at(0);
    return ipbrLevel(r.camera, r.lodHeight > 0 ? r.lodHeight : r.render.base.height, whole.grid(),
                     whole.occupancy.grid(), whole.visible, bricks.levelCount(), settings.lod);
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

  // The frame loop's steps (adaptive_renderer.cpp).

  /// S_D and S_GPU for the policy, with what the frame sees.
  void measure(const AdaptiveFrameRequest& r, const FrameView& view, AdaptiveFrameStats& s) const;

  /// The policy's decision for this frame, and one step of a pending switch: a chunk of the
  /// bricks for I-PBR (read ahead on the prefetcher), or the particle sets for O-PBR (at once).
  /// Heading for I-PBR, it sets the level I-PBR draws (streamLevel).
  void advanceSwitch(const AdaptiveFrameRequest& r, FrameViews& views, double now, FrameStats& passStats,
                     AdaptiveFrameStats& s);

  /// Whether a pending switch to I-PBR makes all of its bricks resident this frame rather than
  /// uploadsPerFrame of them. The chunks keep the O-PBR frames in between short; but where no
  /// particle sets are held and they would be made on the CPU (the CPU back end, a software GL),
  /// such a frame generates whole sets (seconds at the seed's size) while the bricks, all in the
  /// host cache, cost a copy each: then at once. Playing frames always (playbackRequest chose
  /// I-PBR for a step whose bricks the host cache holds, or for the first one, which waits).
  bool uploadAtOnce(const AdaptiveFrameRequest& r, FrameViews& views);

  /// The method in use, with all of its visible bricks resident for I-PBR; a refusal there
  /// falls back to O-PBR for this frame.
  Method methodThisFrame(const AdaptiveFrameRequest& r, const FrameView& view, FrameStats& passStats,
                         AdaptiveFrameStats& s);

  /// The frame's ensembles with `method`, or nothing when the refinement is done and nothing
  /// changed. Where nothing fits, not even O-PBR with the bricks freed, the last image stays,
  /// and the next frame that fits starts its accumulation afresh.
  void render(const AdaptiveFrameRequest& r, FrameViews& views, Method method, FrameStats& passStats,
              AdaptiveFrameStats& s);

  /// The next frame restarts its method's accumulation (after a refused or cancelled one).
  void forgetAccumulation();

  /// A TF or field edit of the layers counts as a scene change, as a new sceneRevision does.
  void trackRevision(const AdaptiveFrameRequest& r);

  void refreshMeshes(const AdaptiveFrameRequest& r);

  /// The plan's ensembles into the accumulation, and the refined image read back.
  /// `grid`: of the level of detail the method's data comes from.
  void accumulate(const AdaptiveFrameRequest& r, const GridGeometry& grid, Method method,
                  ProgressiveRefinement& refinement, const RefinementStep& plan, const FrameStats& passStats,
                  AdaptiveFrameStats& s);

  /// The latest image, or the background where none was ever rendered.
  Image currentImage(const AdaptiveFrameRequest& r) const;

  /// The figures after the frame: memory, residency, the switch, the caches, playback.
  void report(std::int64_t uploadedBefore, std::int64_t step, AdaptiveFrameStats& s) const;

  /// Makes the visible bricks resident, at most `maxUploads` slots now, freeing the particles
  /// if the budget needs their room and `mayReleaseParticles`; then every missing slot is
  /// uploaded now (a longer frame, never a gap). Returns the slots still missing.
  std::int64_t prepareIpbr(const AdaptiveFrameRequest& r, const FrameView& view, std::int64_t maxUploads,
                           bool mayReleaseParticles, FrameStats& stats, std::string& fallback);

  ProgressiveRefinement& refinementFor(Method method, int sets);

  // Playing (playback_frames.cpp).

  /// Playback (AdaptiveFrameRequest::playing): the method (choosePlaybackMethod: I-PBR where its
  /// bricks fit, unless O-PBR's measured playing frames are clearly faster with its sets ready)
  /// and the step shown: the request's when its data is ready, else the newest ready one; only
  /// when nothing was shown yet does the frame wait for its step. Paused: no change to the
  /// request (none returned), and the background work of playback stops.
  std::optional<AdaptiveFrameRequest> playbackRequest(const AdaptiveFrameRequest& request);

  /// O-PBR playback: from the step's cached sets, made by the generator thread; a step not ready
  /// shows the newest ready one instead. Only when nothing of this spec was ever ready (the first
  /// frame, or a TF or radius change) does the frame wait for its step's generation.
  AdaptiveFrameRequest opbrPlaybackRequest(const AdaptiveFrameRequest& request, const ParticleSetSpec& spec);

  /// After a playing frame of `r` (the step drawn) that took `seconds`: the step the back end
  /// holds now, and the frame's time for playback's choice where its step was new and its data
  /// ready (a frame that waited for its data, or drew its step again, does not measure what the
  /// next step will cost).
  void playedFrame(const AdaptiveFrameRequest& r, const AdaptiveFrameStats& s, double seconds);

  // The cost model's predictions, I-PBR's estimator, the quality reports (estimator_choice.cpp).

  QualityTarget qualityTarget() const {
    const RefinementSettings& refinement = settings.refinement;
    return QualityTarget{refinement.targetEnsembles, refinement.targetRmse, refinement.maxEnsembles};
  }

  /// The time of the expected estimator's one exact ensemble (no surface drawn stochastically):
  /// whatever the target, that frame is final. None before it was measured at this size.
  std::optional<double> exactFrameSeconds(int width, int height) const {
    return costModel.secondsPerEnsemble(Method::Ipbr, width, height, IpbrEstimator::Expected);
  }

  /// The seconds the cost model measures with (AdaptiveRendererSettings::workClock).
  double workSeconds() const {
    if (settings.workClock) return settings.workClock();
    return std::chrono::duration<double>(std::chrono::steady_clock::now().time_since_epoch()).count();
  }

  /// Each method's predicted time to the refinement's target at this frame's image size: I-PBR
  /// up to the refinement's bound, with the estimator its still frames take (the expected one
  /// where chooseEstimator may take it and it was measured, if that is sooner), O-PBR up to its
  /// Lr sets. With an ensemble target beyond Lr (the server's defaults, Lr 2 and 256) O-PBR has
  /// none: MethodCostModel::ensemblesToTarget says why.
  PredictedTimes predictTimes(const AdaptiveFrameRequest& r) const;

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
  EstimatorChoice chooseEstimator(const AdaptiveFrameRequest& r, Method method, bool still) const;

  /// For a still view: the ensembles the stochastic estimator is predicted to need, from the
  /// cost model's record of earlier views at this size (0: none known), so the first full-size
  /// frame renders them.
  int stillHint(const AdaptiveFrameRequest& r, Method method, IpbrEstimator estimator) const;

  /// One frame's ensembles and their time into the cost model, with the refinement's error
  /// estimate where it has one (an RMSE target).
  void recordCost(const AdaptiveFrameRequest& r, Method method, IpbrEstimator estimator, int ensembles, double seconds,
                  const ProgressiveRefinement& refinement);

  /// Feeds the refinement's error estimate, without which an RMSE (PSNR) target never ends a
  /// refinement. I-PBR's expected estimator without meshes, or with opaque ones only, has no
  /// variance: every ensemble is the same image, which is final whatever the target (an
  /// ensemble count too). Otherwise the change this frame's ensembles made to the refined image
  /// estimates the per-ensemble variance (ProgressiveRefinement's comment derives it).
  static void reportQuality(const AdaptiveFrameRequest& r, Method method, const RefinementStep& plan,
                            const std::optional<Image>& previous, const Image& current,
                            ProgressiveRefinement& refinement);

  // Coarse first (coarse_first.cpp).

  /// The bricks level `level`'s visible ones read (BrickPrefetcher's prefetchKeys), the visible
  /// ones nearest the eye first, keyed by that level.
  std::vector<BrickKey> levelKeys(const AdaptiveFrameRequest& r, FrameViews& views, int level);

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
  int streamLevel(const AdaptiveFrameRequest& r, FrameViews& views, int chosen, bool& requested);

  // O-PBR sets that fit the budget (opbr_preparation.cpp).

  /// Prepares the particle sets, freeing the bricks first if the budget needs their room. With
  /// `keepRadius` (a switch to I-PBR is pending) the resident sets' radius is kept although the
  /// zoom moved the automatic one: those frames only bridge the switch, and new sets for them
  /// would stall it (a whole generation in one frame).
  void prepareOpbr(const AdaptiveFrameRequest& r, FrameViews& views, FrameStats& stats, std::string& fallback,
                   bool keepRadius = false);

  /// After a frame whose O-PBR sets fit but whose projection did not: the next try of the frame
  /// asks for particles twice as large, and the cost of a particle held and projected is at
  /// least what this one showed (the room there was over its particles), so later views predict
  /// with it. False when there is nothing to coarsen.
  bool coarsenAfterRefusedProjection(int tries);

  /// The particles of a set the provider made at `radius` just now, as N r^2 (a set's count
  /// goes as 1 / r^2 for one TF, wherever the camera is: sets cover the whole volume).
  void measureDensity(const std::string& key, double radius);

  void releaseParticles();
};

} // namespace apbr::renderer
