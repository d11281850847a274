// AdaptiveRenderer: the APBR frame loop over the GL passes (see the header). The ensemble loop is
// GpuRenderer's (gl::drawEnsembles), but the accumulator here lives across frames for
// progressive refinement and both methods' data may stay resident together, which
// GpuRenderer::render (one finished image per call, the other method released) does not do.
#include "apbr/renderer/adaptive_renderer.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/transfer_function.hpp"
#include "gl/ensemble_accumulator.hpp"
#include "gl/ensemble_loop.hpp"
#include "gl/gl_objects.hpp"
#include "gl/ipbr_pass.hpp"
#include "gl/mesh_pass.hpp"
#include "gl/opbr_pass.hpp"
#include "gl/scene_buffers.hpp"
#include "particles/generation_plan.hpp"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <atomic>
#include <bit>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <deque>
#include <functional>
#include <limits>
#include <map>
#include <mutex>
#include <set>
#include <string>
#include <thread>

namespace apbr::renderer {

void AdaptiveRendererSettings::validate() const {
  policy.validate();
  refinement.validate();
  if (uploadsPerFrame < 1) throw RequestError("adaptive renderer: uploads per frame must be >= 1");
  if (prefetchQueueLimit < 1) throw RequestError("adaptive renderer: prefetch queue limit must be >= 1");
  if (particleCacheBytes < 0) throw RequestError("adaptive renderer: particle cache bytes must be >= 0");
  if (!particleCacheDirectory.empty() && particleDiskCacheBytes < 1)
    throw RequestError("adaptive renderer: particle disk cache bytes must be >= 1");
  if (prefetchSteps < 1 || prefetchSteps > PlaybackSettings::kMaxPrefetch)
    throw RequestError("adaptive renderer: prefetch steps must be 1.." + std::to_string(PlaybackSettings::kMaxPrefetch));
}

namespace {

/// Radius doublings tried when the particle sets do not fit the budget (64x fewer particles).
constexpr int kCoarserTries = 3;

/// Reads bricks into the host cache on a background thread, so the chunked GPU uploads of an
/// I-PBR switch find them there (disk -> host off the render thread). The queue holds at most
/// `limit` keys; request() replaces it (the newest view wins: stale reads are dropped on purpose).
/// A failed read is skipped: the render thread's own read of that brick reports it. The first
/// failure of a request is logged as a warning, the rest at debug level: a store that went away
/// fails every read, and one line says so as well as `limit` of them.
class BrickPrefetcher {
public:
  BrickPrefetcher(BrickCache& cache, std::size_t limit) : cache_(cache), limit_(limit), thread_([this] { run(); }) {}
  ~BrickPrefetcher() {
    {
      std::lock_guard lock(mutex_);
      stop_ = true;
    }
    wake_.notify_all();
    thread_.join();
  }
  BrickPrefetcher(const BrickPrefetcher&) = delete;
  BrickPrefetcher& operator=(const BrickPrefetcher&) = delete;

  void request(std::vector<BrickKey> keys) {
    if (keys.size() > limit_) keys.resize(limit_); // the soonest needed come first
    {
      std::lock_guard lock(mutex_);
      queue_.assign(keys.begin(), keys.end());
      failureLogged_ = false;
    }
    wake_.notify_all();
  }
  void cancel() {
    std::lock_guard lock(mutex_);
    queue_.clear();
  }

private:
  void run() {
    std::unique_lock lock(mutex_);
    for (;;) {
      wake_.wait(lock, [this] { return stop_ || !queue_.empty(); });
      if (stop_) return;
      const BrickKey key = queue_.front();
      queue_.pop_front();
      lock.unlock();
      std::string failure;
      try {
        (void)cache_.get(key);
      } catch (const std::exception& e) {
        failure = e.what();
      }
      lock.lock();
      if (!failure.empty()) {
        spdlog::log(failureLogged_ ? spdlog::level::debug : spdlog::level::warn,
                    "brick prefetch of field {} step {} brick ({}, {}, {}) failed: {}", key.field, key.step, key.brick[0],
                    key.brick[1], key.brick[2], failure);
        failureLogged_ = true;
      }
    }
  }

  BrickCache& cache_;
  std::size_t limit_;
  std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<BrickKey> queue_; // at most limit_ keys
  bool failureLogged_ = false;  // since the newest request
  bool stop_ = false;
  std::thread thread_; // last: started once the members it reads exist
};


/// What a step's O-PBR particle sets depend on besides the step: one playback job's parameters.
/// The plan's TF pointers refer to `layers`, so a job is copied whole to the generator thread.
struct SetSpec {
  std::vector<FieldLayer> layers;
  double radius = 1.0;
  int sets = 1; // Lr
  std::uint32_t seed = 1;
  std::int64_t maxPerCell = 64;
  std::int64_t maxParticles = 1;
  std::string signature; // all of the above as text: equal specs make equal sets
};

/// Generates the particle sets of upcoming steps into the particle cache on a background thread,
/// so playback finds them ready. One job at a time: request() replaces it (the newest request
/// wins; the step being generated is finished unless the spec changed, the rest of the old job
/// is dropped). A job holds at most prefetchSteps + 1 steps (the caller's bound), its sets go
/// to the cache (its byte limit bounds the memory), and a failed step is remembered (at most
/// kFailedLimit) so the frame asking for it reports the error instead of skipping it forever.
class StepGenerator {
public:
  using Work = std::function<void(const SetSpec&, std::int64_t step, const std::atomic<bool>& stale)>;
  static constexpr std::size_t kCompletedLimit = 64;
  static constexpr std::size_t kFailedLimit = 64;

  explicit StepGenerator(Work work) : work_(std::move(work)), thread_([this] { run(); }) {}
  ~StepGenerator() {
    {
      std::lock_guard lock(mutex_);
      stop_ = true;
      stale_ = true;
    }
    wake_.notify_all();
    thread_.join();
  }
  StepGenerator(const StepGenerator&) = delete;
  StepGenerator& operator=(const StepGenerator&) = delete;

  /// `again`: walk the job even if it is the one given last (a step it made was evicted).
  void request(const SetSpec& spec, std::vector<std::int64_t> steps, bool again = false) {
    std::lock_guard lock(mutex_);
    if (!again && spec_ && spec_->signature == spec.signature && steps == steps_ && reported_.empty()) return; // the same job

    reported_.clear(); // reported failures are tried again from this request on
    if (!spec_ || spec_->signature != spec.signature) {
      failed_.clear();
      completed_.clear();
    }
    // The step in progress is finished unless the spec changed: playback moves the list on
    // every frame, and a clock faster than the generator would otherwise drop every step half
    // made and never show a new one. Finishing costs at most one step's generation.
    const bool sameSpec = spec_ && spec_->signature == spec.signature;
    if (!sameSpec) stale_ = true;
    spec_ = spec;
    steps_ = std::move(steps);
    next_ = 0;
    wake_.notify_all();
  }
  void cancel() {
    std::lock_guard lock(mutex_);
    steps_.clear();
    next_ = 0;
    stale_ = true;
  }
  /// Steps finished by this job's spec, newest first.
  std::vector<std::int64_t> completed() const {
    std::lock_guard lock(mutex_);
    return {completed_.rbegin(), completed_.rend()};
  }
  /// The error of a failed step, once: the next request tries the step again (its file may be back).
  std::optional<std::string> takeFailure(std::int64_t step) {
    std::lock_guard lock(mutex_);
    const auto it = failed_.find(step);
    if (it == failed_.end()) return std::nullopt;
    std::string message = std::move(it->second);
    failed_.erase(it);
    reported_.insert(step);
    return message;
  }

private:
  void run() {
    std::unique_lock lock(mutex_);
    for (;;) {
      wake_.wait(lock, [this] { return stop_ || next_ < steps_.size(); });
      if (stop_) return;
      const SetSpec spec = *spec_;
      const std::int64_t step = steps_[next_++];
      // A failed step waits until its error is reported (takeFailure) and asked for again.
      if (failed_.contains(step) || reported_.contains(step)) continue;
      stale_ = false;
      lock.unlock();
      std::optional<std::string> error;
      bool done = false;
      try {
        work_(spec, step, stale_);
        done = !stale_;
      } catch (const std::exception& e) {
        error = e.what();
        spdlog::warn("particle prefetch of step {} failed: {}", step, e.what());
      }
      lock.lock();
      if (spec_ && spec_->signature == spec.signature) {
        if (error && failed_.size() < kFailedLimit) failed_[step] = *error;
        if (done) {
          std::erase(completed_, step);
          completed_.push_back(step);
          if (completed_.size() > kCompletedLimit) completed_.pop_front();
        }
      }
    }
  }

  Work work_;
  mutable std::mutex mutex_;
  std::condition_variable wake_;
  std::optional<SetSpec> spec_;
  std::vector<std::int64_t> steps_; // the job: at most prefetchSteps + 1 (the caller's bound)
  std::size_t next_ = 0;
  std::atomic<bool> stale_{false};  // a newer job (or the end) came: drop the rest of this one
  std::deque<std::int64_t> completed_;             // at most kCompletedLimit
  std::map<std::int64_t, std::string> failed_;     // at most kFailedLimit
  std::set<std::int64_t> reported_; // failures taken since the last request (at most kFailedLimit)
  bool stop_ = false;
  std::thread thread_; // last: started once the members it reads exist
};

void validateRequest(const AdaptiveFrameRequest& r, const DatasetInfo& info) {
  const RenderSettings& base = r.render.base;
  if (base.width < 1 || base.height < 1 || base.width > 16384 || base.height > 16384)
    throw RequestError("image size must be 1..16384 on each side");
  if (r.render.ensembles < 1 || r.render.ensembles > RefinementSettings::kMaxEnsemblesPerFrame)
    throw RequestError("O-PBR particle sets (Lr) must be 1..4096");
  if (!(base.stepFraction >= 1e-3 && base.stepFraction <= 16.0)) throw RequestError("step fraction must be in [0.001, 16]");
  if (!(r.render.particles.radius >= 0.0) || !std::isfinite(r.render.particles.radius))
    throw RequestError("particle radius must be finite and >= 0");
  if (r.render.particles.maxPerCell < 1 || r.render.particles.maxParticles < 1) throw RequestError("particle caps must be positive");
  if (r.layers.size() > 32) throw RequestError("at most 32 field layers");
  for (const auto& layer : r.layers)
    if (layer.field >= info.fields.size())
      throw RequestError("field layer names field " + std::to_string(layer.field) + ", which the dataset lacks");
  if (r.step < 0 || r.step >= info.stepCount()) throw RequestError("step " + std::to_string(r.step) + " is out of range");
  r.camera.validate();
}

/// The layers as text: a TF or field edit restarts the refinement without the caller saying so.
std::string layersSignature(const std::vector<FieldLayer>& layers) {
  nlohmann::json j = nlohmann::json::array();
  for (const FieldLayer& layer : layers) j.push_back({layer.field, transferFunctionToJson(layer.tf)});
  return j.dump();
}

} // namespace

struct AdaptiveRenderer::Impl {
  Impl(GpuContext& c, GpuMemoryAccount& a, BrickCache& b, const AdaptiveRendererSettings& s)
      : context(c), account(a), bricks(b), settings(s), policy(s.policy), ipbrRefinement(s.refinement),
        particleCache(ParticleCacheSettings{s.particleCacheBytes, s.particleCacheDirectory, s.particleDiskCacheBytes}),
        datasetId(particleDatasetIdentity(b.source())), maxSetParticles(largestSet()), prefetcher(b, s.prefetchQueueLimit),
        stepGenerator([this](const SetSpec& spec, std::int64_t step, const std::atomic<bool>& stale) {
          generateStep(spec, step, stale);
        }) {
    opbr.setProvider([this](const particles::GenerationPlan& plan, std::int64_t step, int e, std::uint32_t seed) {
      return mergedSet(plan, step, e, seed, preparingRadius);
    });
  }

  /// Particles per set the driver allows (one SSBO per set), as OpbrPass clamps its plans: the
  /// background generator clamps the same way, so its cache keys match the render thread's.
  static std::int64_t largestSet() {
    GLint64 largestBlock = 0;
    glGetInteger64v(GL_MAX_SHADER_STORAGE_BLOCK_SIZE, &largestBlock);
    return largestBlock > 0 ? largestBlock / std::int64_t(sizeof(Particle)) : std::numeric_limits<std::int64_t>::max();
  }

  GpuContext& context;
  GpuMemoryAccount& account;
  BrickCache& bricks;
  AdaptiveRendererSettings settings;
  SwitchPolicy policy;
  ProgressiveRefinement ipbrRefinement;
  std::optional<ProgressiveRefinement> opbrRefinement; // targets capped at Lr, remade when Lr changes
  int opbrSets = 0;
  gl::IpbrPass ipbr{account};
  gl::OpbrPass opbr{account};
  std::optional<gl::EnsembleAccumulator> accumulator;
  std::optional<gl::MeshPass> meshes;
  std::uint64_t meshRevision = 0;
  std::string lastLayers;
  std::uint64_t revision = 0;       // sceneRevision with the layer changes folded in
  std::uint64_t callerRevision = 0;
  std::optional<Image> lastImage;
  std::optional<GpuMethod> lastMethod;
  ParticleCache particleCache;
  std::uint64_t datasetId = 0;      // particleDatasetIdentity of the source
  std::int64_t maxSetParticles = 0; // largestSet()
  double preparingRadius = 1.0;     // the radius of the sets OpbrPass asks the provider for
  std::int64_t stepsSkipped = 0;
  struct Shown {
    std::int64_t step = 0;
    std::string signature; // SetSpec::signature
  };
  std::optional<Shown> opbrShown;   // playback: the step whose sets OpbrPass holds now
  std::optional<double> residentRadius; // of the sets OpbrPass holds, if any
  BrickPrefetcher prefetcher;       // its thread stops before the cache's users go
  StepGenerator stepGenerator;      // last: its thread stops first (it uses the members above)

  double resolvedRadius(const AdaptiveFrameRequest& r) const {
    if (r.render.particles.radius > 0.0) return r.render.particles.radius;
    return bucketParticleRadius(defaultParticleRadius(r.camera, r.render.base.width, r.render.base.height,
                                                      bricks.source().info().grid));
  }

  SetSpec specFor(const AdaptiveFrameRequest& r) const {
    SetSpec spec;
    spec.layers = r.layers;
    spec.radius = resolvedRadius(r);
    spec.sets = r.render.ensembles;
    spec.seed = r.render.seed;
    spec.maxPerCell = r.render.particles.maxPerCell;
    spec.maxParticles = std::min(r.render.particles.maxParticles, maxSetParticles);
    spec.signature = nlohmann::json{layersSignature(r.layers), std::bit_cast<std::uint64_t>(spec.radius), spec.sets, spec.seed,
                                    spec.maxPerCell, spec.maxParticles}
                         .dump();
    return spec;
  }

  ParticleSetKey setKey(std::size_t field, std::size_t layer, const TransferFunction& tf, const ScalarQuantisation& quantisation,
                        std::int64_t step, int ensemble, std::uint32_t seed, double radius, std::int64_t maxPerCell,
                        std::int64_t maxParticles) const {
    ParticleSetKey k;
    k.dataset = datasetId;
    k.step = step;
    k.field = field;
    k.layer = static_cast<std::uint32_t>(layer);
    k.tf = particleLayerHash(FieldLayer{field, tf}, quantisation);
    k.radius = radius;
    k.ensemble = static_cast<std::uint32_t>(ensemble);
    k.seed = seed;
    k.maxPerCell = maxPerCell;
    k.maxParticles = maxParticles;
    return k;
  }
  ParticleSetKey setKey(const particles::GenerationPlan& plan, std::size_t l, std::int64_t step, int e, std::uint32_t seed,
                        double radius) const {
    const particles::LayerPlan& lp = plan.layers[l];
    return setKey(lp.field, l, *lp.tf, lp.quantisation, step, e, seed, radius, plan.maxPerCell, plan.maxParticles);
  }

  /// Layer l's part of set e, from the cache or generated alone: the plan's other layers have no
  /// bricks, so the layer keeps its own RNG stream (cellKey includes the layer index) and the
  /// particles are those the whole plan would give it.
  std::shared_ptr<const ParticleSet> layerSet(const particles::GenerationPlan& plan, std::size_t l, std::int64_t step, int e,
                                              std::uint32_t seed, double radius) {
    return particleCache.getOrCreate(setKey(plan, l, step, e, seed, radius), [&] {
      particles::GenerationPlan single = plan;
      single.layers.resize(l + 1);
      for (std::size_t j = 0; j < l; ++j) single.layers[j].bricks.clear();
      ParticleSet all = particles::generateSet(bricks, step, single, e, seed, 0);
      ParticleSet one;
      one.particles.assign(all.particles.begin() + all.layerBegin[l], all.particles.begin() + all.layerBegin[l + 1]);
      one.layerBegin = {0, static_cast<std::int64_t>(one.particles.size())};
      one.quantisation = {all.quantisation[l]};
      one.candidates = all.candidates;
      one.cappedCells = all.cappedCells;
      one.capReached = all.capReached;
      return one;
    });
  }

  /// Set e of all the plan's layers from their cached parts: what generateSet gives, except that
  /// the set cap clips the concatenation (as it clips the whole set at its end there).
  ParticleSet mergedSet(const particles::GenerationPlan& plan, std::int64_t step, int e, std::uint32_t seed, double radius) {
    ParticleSet set;
    set.layerBegin.push_back(0);
    for (std::size_t l = 0; l < plan.layers.size(); ++l) {
      const std::shared_ptr<const ParticleSet> part = layerSet(plan, l, step, e, seed, radius);
      set.particles.insert(set.particles.end(), part->particles.begin(), part->particles.end());
      set.layerBegin.push_back(static_cast<std::int64_t>(set.particles.size()));
      set.quantisation.push_back(part->quantisation.at(0));
      set.candidates += part->candidates;
      set.cappedCells += part->cappedCells;
      set.capReached = set.capReached || part->capReached;
    }
    if (static_cast<std::int64_t>(set.particles.size()) > plan.maxParticles) {
      set.particles.resize(static_cast<std::size_t>(plan.maxParticles));
      for (std::int64_t& b : set.layerBegin) b = std::min(b, plan.maxParticles);
      set.capReached = true;
    }
    return set;
  }

  /// Whether every set of `step` under `spec` is in the RAM cache.
  bool cached(const SetSpec& spec, std::int64_t step) const {
    for (std::size_t l = 0; l < spec.layers.size(); ++l) {
      const FieldLayer& layer = spec.layers[l];
      const ScalarQuantisation q = particleScalarQuantisation(bricks.source(), step, layer);
      for (int e = 0; e < spec.sets; ++e)
        if (!particleCache.contains(setKey(layer.field, l, layer.tf, q, step, e, spec.seed, spec.radius, spec.maxPerCell,
                                           spec.maxParticles)))
          return false;
    }
    return true;
  }
  /// Whether `step` can be drawn now without generating anything.
  bool ready(const SetSpec& spec, std::int64_t step) const {
    return (opbrShown && opbrShown->step == step && opbrShown->signature == spec.signature) || cached(spec, step);
  }

  /// The generator thread's work: the sets of one step into the cache, stopping between sets
  /// when a newer job makes this one stale.
  void generateStep(const SetSpec& spec, std::int64_t step, const std::atomic<bool>& stale) {
    const BrickOccupancy occupancy(bricks.source(), step, spec.layers);
    particles::GenerationPlan plan = particles::makeGenerationPlan(bricks.source(), step, spec.layers, occupancy, spec.radius,
                                                                   spec.maxPerCell, spec.maxParticles);
    for (int e = 0; e < spec.sets; ++e)
      for (std::size_t l = 0; l < plan.layers.size(); ++l) {
        if (stale) return;
        if (!particleCache.contains(setKey(plan, l, step, e, spec.seed, spec.radius))) (void)layerSet(plan, l, step, e, spec.seed, spec.radius);
      }
  }

  void releaseParticles() {
    opbr.release();
    opbrShown.reset();
    residentRadius.reset();
  }

  ProgressiveRefinement& refinementFor(GpuMethod method, int sets) {
    if (method == GpuMethod::Ipbr) return ipbrRefinement;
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

  /// Bricks the visible ones read (themselves and their 26 neighbours, for the apron), each once,
  /// visible ones first: what a switch to I-PBR will ask the host cache for.
  std::vector<BrickKey> prefetchKeys(const std::vector<std::int64_t>& visible, const std::vector<FieldLayer>& layers,
                                     std::int64_t step, const BrickGrid& grid) const {
    std::set<std::size_t> fields;
    for (const FieldLayer& l : layers) fields.insert(l.field);
    std::vector<BrickKey> keys;
    std::set<std::int64_t> seen(visible.begin(), visible.end());
    std::vector<std::int64_t> order(visible.begin(), visible.end());
    const Index3 counts = grid.counts();
    for (std::int64_t b : visible) {
      const Index3 c = grid.fromLinear(b);
      for (std::int64_t dz = -1; dz <= 1; ++dz)
        for (std::int64_t dy = -1; dy <= 1; ++dy)
          for (std::int64_t dx = -1; dx <= 1; ++dx) {
            const Index3 n{c[0] + dx, c[1] + dy, c[2] + dz};
            if (n[0] < 0 || n[1] < 0 || n[2] < 0 || n[0] >= counts[0] || n[1] >= counts[1] || n[2] >= counts[2]) continue;
            if (seen.insert(grid.linear(n)).second) order.push_back(grid.linear(n));
          }
    }
    for (std::int64_t b : order)
      for (std::size_t f : fields) keys.push_back(BrickKey{f, step, grid.fromLinear(b)});
    return keys;
  }

  /// Prepares the particle sets, freeing the bricks first if the budget needs their room. With
  /// `keepRadius` (a switch to I-PBR is pending) the resident sets' radius is kept although the
  /// zoom moved the automatic one: those frames only bridge the switch, and new sets for them
  /// would stall it (a whole generation in one frame).
  void prepareOpbr(const AdaptiveFrameRequest& r, const BrickOccupancy& occupancy, GpuRenderStats& stats, std::string& fallback,
                   bool keepRadius = false) {
    const double radius = keepRadius && residentRadius ? *residentRadius : resolvedRadius(r);
    ParticleSettings particles = r.render.particles;
    // CPU sets go through the particle cache (OpbrPass's provider); playback generates on the
    // CPU in the background, so it must draw the CPU sets. A hardware GPU generates faster
    // than the cache pays back otherwise.
    if (particles.generator == ParticleGenerator::Auto)
      particles.generator = context.info().software ? ParticleGenerator::Cpu : ParticleGenerator::Gpu;
    if (r.playing) particles.generator = ParticleGenerator::Cpu;
    opbrShown.reset();
    // What does not fit falls back: first the bricks go, then the particles get coarser (each
    // doubling of the radius makes a quarter of the particles), at most kCoarserTries times.
    double used = radius;
    for (int coarser = 0;;) {
      preparingRadius = used;
      try {
        opbr.prepare(bricks, r.step, r.layers, occupancy, particles, used, r.render.ensembles, r.render.seed, stats);
        break;
      } catch (const GpuBudgetExceeded&) {
        if (ipbr.bytes() > 0) {
          ipbr.release();
          fallback = "I-PBR bricks released to make room for the O-PBR particles";
          continue;
        }
        if (coarser++ == kCoarserTries) throw;
        used *= 2.0;
      }
    }
    if (used != radius)
      fallback = (fallback.empty() ? "" : fallback + "; ") + "O-PBR particles coarsened from radius " + std::to_string(radius) +
                 " to " + std::to_string(used) + " to fit the budget";
    residentRadius = used;
    if (r.playing && used == radius) opbrShown = Shown{r.step, specFor(r).signature};
  }

  /// Makes the visible bricks resident, at most `maxUploads` slots now, freeing the particles
  /// if the budget needs their room and `mayReleaseParticles`; then every missing slot is
  /// uploaded now (a longer frame, never a gap). Returns the slots still missing.
  std::int64_t prepareIpbr(const AdaptiveFrameRequest& r, const BrickOccupancy& occupancy, const std::vector<std::int64_t>& visible,
                           std::int64_t maxUploads, bool mayReleaseParticles, GpuRenderStats& stats, std::string& fallback) {
    try {
      return ipbr.prepareVisible(bricks, r.step, r.layers, occupancy, visible, maxUploads, stats);
    } catch (const GpuBudgetExceeded&) {
      if (!mayReleaseParticles || account.used(GpuMemoryUse::Particles) == 0) throw;
      releaseParticles();
      fallback = "O-PBR particles released to make room for the I-PBR bricks";
      return ipbr.prepareVisible(bricks, r.step, r.layers, occupancy, visible, -1, stats);
    }
  }
};

AdaptiveRenderer::AdaptiveRenderer(GpuContext& context, GpuMemoryAccount& account, BrickCache& bricks,
                                   const AdaptiveRendererSettings& settings) {
  settings.validate();
  impl_ = std::make_unique<Impl>(context, account, bricks, settings);
}

AdaptiveRenderer::~AdaptiveRenderer() = default;

const SwitchPolicy& AdaptiveRenderer::policy() const { return impl_->policy; }
std::int64_t AdaptiveRenderer::uploadedBricks() const { return impl_->ipbr.uploadedBricks(); }

bool AdaptiveRenderer::stepReady(const AdaptiveFrameRequest& request, std::int64_t step) const {
  return impl_->ready(impl_->specFor(request), step);
}

Image AdaptiveRenderer::frame(const AdaptiveFrameRequest& request, double now, AdaptiveFrameStats* statsOut) {
  const auto start = std::chrono::steady_clock::now();
  Impl& m = *impl_;
  const DatasetInfo& info = m.bricks.source().info();
  validateRequest(request, info);
  AdaptiveFrameStats s;

  // Playback: O-PBR from the step's cached sets, made by the generator thread; a step not ready
  // shows the newest ready one instead. Only when nothing of this spec was ever ready (the
  // first frame, or a TF or radius change) does the frame wait for its step's generation.
  const AdaptiveFrameRequest* chosen = &request;
  AdaptiveFrameRequest playRequest;
  if (request.playing) {
    const SetSpec spec = m.specFor(request);
    std::vector<std::int64_t> steps; // the job: the requested step if missing, then K upcoming
    auto add = [&](std::int64_t t) {
      if (t >= 0 && t < info.stepCount() && std::find(steps.begin(), steps.end(), t) == steps.end()) steps.push_back(t);
    };
    const bool ready = m.ready(spec, request.step);
    if (!ready) add(request.step);
    for (std::size_t i = 0; i < request.upcomingSteps.size() && static_cast<std::int64_t>(i) < m.settings.prefetchSteps; ++i)
      add(request.upcomingSteps[i]);
    // A step the generator finished but the cache no longer holds (evicted): make it again.
    const std::vector<std::int64_t> done = m.stepGenerator.completed();
    const bool evicted = !ready && std::find(done.begin(), done.end(), request.step) != done.end();
    m.stepGenerator.request(spec, std::move(steps), evicted);
    playRequest = request;
    playRequest.mode = ModeRequest::Opbr;
    if (!ready) {
      if (const auto failure = m.stepGenerator.takeFailure(request.step))
        throw DataError("particles of step " + std::to_string(request.step) + " could not be made: " + *failure);
      // The newest ready step between the one shown last and the requested one, in play order
      // (forward, wrapping for a loop): playback never goes back, nor ahead of the request.
      std::optional<std::int64_t> newest;
      if (m.opbrShown && m.opbrShown->signature == spec.signature) {
        const std::int64_t n = info.stepCount(), last = m.opbrShown->step;
        auto forward = [n, last](std::int64_t t) { return ((t - last) % n + n) % n; };
        newest = last;
        std::int64_t best = 0;
        for (std::int64_t t : m.stepGenerator.completed())
          if (forward(t) > best && forward(t) < forward(request.step) && m.ready(spec, t)) {
            best = forward(t);
            newest = t;
          }
      }
      if (newest) {
        playRequest.step = *newest;
        ++m.stepsSkipped;
      }
    }
    chosen = &playRequest;
  } else {
    m.stepGenerator.cancel();
  }
  const AdaptiveFrameRequest& r = *chosen;
  const std::int64_t uploadedBefore = m.ipbr.uploadedBricks();
  const int width = r.render.base.width, height = r.render.base.height;

  // What the frame sees: the occupied bricks, those in the frustum, S_D and S_GPU.
  const BrickOccupancy occupancy(m.bricks.source(), r.step, r.layers);
  const FrustumQuery frustum(r.camera, width, height, info.grid);
  const std::vector<std::int64_t> visible = frustum.visibleBricks(occupancy);
  s.deviceFreeBytes = m.context.freeDeviceMemory();
  const ResidencyEstimate estimate = estimateResidency(info, r.layers, occupancy, frustum, m.account, s.deviceFreeBytes);
  // The particles count as free room too: they are released when the bricks need it, so the
  // policy compares S_D with everything I-PBR could have, as the paper's rule frees the other
  // method's data on a switch.
  const std::int64_t particles = m.account.used(GpuMemoryUse::Particles);
  s.gpuBytes = estimate.gpuBytes + particles;
  if (s.deviceFreeBytes >= 0) s.gpuBytes = std::min(s.gpuBytes, s.deviceFreeBytes + estimate.chargedBrickBytes + particles);
  s.dataBytes = estimate.dataBytes;
  s.visibleBricks = estimate.visibleBricks;

  m.policy.setMode(r.mode);
  const SwitchDecision decision = m.policy.update(s.dataBytes, s.gpuBytes, now);
  GpuRenderStats passStats;
  if (decision.cancelled) m.prefetcher.cancel();
  if (decision.prepare == GpuMethod::Ipbr) {
    if (decision.requested) m.prefetcher.request(m.prefetchKeys(visible, r.layers, r.step, occupancy.grid()));
    try {
      s.bricksMissing = m.prepareIpbr(r, occupancy, visible, m.settings.uploadsPerFrame, true, passStats, s.fallback);
      if (s.bricksMissing == 0) m.policy.reportReady(GpuMethod::Ipbr, now);
    } catch (const GpuBudgetExceeded& e) {
      m.policy.reportFailed(GpuMethod::Ipbr, now);
      m.prefetcher.cancel();
      s.fallback = std::string("I-PBR preparation refused, staying on O-PBR: ") + e.what();
    }
  } else if (decision.prepare == GpuMethod::Opbr) {
    // Immediate: the particle sets are kept while the budget allows, else made again now.
    try {
      m.prepareOpbr(r, occupancy, passStats, s.fallback);
      m.policy.reportReady(GpuMethod::Opbr, now);
    } catch (const GpuBudgetExceeded& e) {
      m.policy.reportFailed(GpuMethod::Opbr, now);
      s.fallback = std::string("O-PBR preparation refused, staying on I-PBR: ") + e.what();
    }
  }

  // The method in use renders; a refusal here falls back to O-PBR for this frame.
  GpuMethod method = m.policy.current();
  if (method == GpuMethod::Ipbr) {
    try {
      // The view may show bricks not yet resident: all of them now, as the image needs them.
      m.prepareIpbr(r, occupancy, visible, -1, true, passStats, s.fallback);
    } catch (const GpuBudgetExceeded& e) {
      method = GpuMethod::Opbr;
      s.fallback = std::string("I-PBR bricks refused, this frame in O-PBR: ") + e.what();
    }
  }
  try {
    if (method == GpuMethod::Opbr) m.prepareOpbr(r, occupancy, passStats, s.fallback, m.policy.pending() == GpuMethod::Ipbr);

    const std::string layers = layersSignature(r.layers);
    if (layers != m.lastLayers || r.sceneRevision != m.callerRevision) {
      m.lastLayers = layers;
      m.callerRevision = r.sceneRevision;
      ++m.revision;
    }
    if (!m.meshes || m.meshRevision != m.revision) {
      m.meshes.reset(); // free the old meshes before charging the new ones
      m.meshes.emplace(m.account, r.meshes);
      m.meshRevision = m.revision;
    }
    ProgressiveRefinement& refinement = m.refinementFor(method, r.render.ensembles);
    RefinementView view{r.camera, width, height, r.step, method, m.revision};
    // A method change, or a failed frame before, starts the other method's accumulation afresh.
    if (m.lastMethod != method || !m.lastImage) refinement.restart();
    const RefinementStep plan = refinement.plan(view);
    s.method = method;
    if (plan.ensembles == 0 && m.lastImage) {
      s.unchanged = true;
      s.ensembles = plan.accumulated;
      s.refined = true;
    } else {
      auto& acc = m.accumulator;
      if (!acc || acc->width() != width || acc->height() != height) {
        acc.reset(); // release the old targets before charging new ones
        acc.emplace(m.account, width, height);
      }
      if (plan.restart) acc->clear();
      gl::TransferFunctionBuffers tfBuffers(m.account, r.layers);
      gl::FrameUniformBuffer uniforms(m.account);
      gl::FrameKeys keys{r.render.seed, r.render.frame, static_cast<std::uint32_t>(r.step), 0};
      tfBuffers.bind();
      gl::drawEnsembles(*acc, uniforms, *m.meshes, r.camera, info.grid, r.render.base, static_cast<int>(r.layers.size()), keys,
                        plan.accumulated - plan.ensembles, plan.ensembles, [&](int e) {
                          if (method == GpuMethod::Ipbr) m.ipbr.renderEnsemble(*acc, *m.meshes, r.render.estimator);
                          else m.opbr.renderEnsemble(*acc, *m.meshes, e);
                        });
      m.lastImage = acc->resolve(); // waits for the GPU
      m.lastMethod = method;
      s.ensemblesThisFrame = plan.ensembles;
      if (method == GpuMethod::Opbr) s.particles = passStats.particles;
      s.ensembles = acc->ensembles();
      s.refined = plan.done;
    }
  } catch (const GpuBudgetExceeded& e) {
    // Nothing fits, not even O-PBR with the bricks freed: the last image again, and why; the
    // next frame that fits starts its accumulation afresh.
    m.ipbrRefinement.restart();
    if (m.opbrRefinement) m.opbrRefinement->restart();
    m.lastMethod.reset();
    s.fallback = std::string("frame refused by the budget, previous image returned: ") + e.what();
    s.refused = true;
  }

  Image image;
  if (m.lastImage) {
    image = *m.lastImage;
  } else {
    image = Image(width, height);
    for (std::size_t i = 0; i < image.pixelCount(); ++i)
      for (int c = 0; c < 4; ++c) image.rgba[4 * i + static_cast<std::size_t>(c)] = static_cast<float>(r.render.base.background[c]);
  }
  s.budget = m.account.limit();
  s.used = m.account.used();
  s.particleBytes = m.account.used(GpuMemoryUse::Particles);
  s.brickBytes = m.ipbr.bytes();
  s.residentBricks = m.ipbr.residentBricks();
  s.uploadedBricks = m.ipbr.uploadedBricks() - uploadedBefore;
  s.preparing = m.policy.pending();
  s.switchCount = m.policy.switchCount();
  if (!m.policy.history().empty()) s.lastSwitch = m.policy.history().back();
  s.cache = m.bricks.stats();
  s.step = r.step;
  s.stepsSkipped = m.stepsSkipped;
  s.particleCache = m.particleCache.stats();
  s.particleCacheHits = s.particleCache.memoryHits + s.particleCache.diskHits;
  s.particleCacheMisses = s.particleCache.misses;
  s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (statsOut) *statsOut = s;
  return image;
}

} // namespace apbr::renderer
