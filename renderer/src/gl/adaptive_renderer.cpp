// AdaptiveRenderer: the APBR frame loop over the GL passes (see the header). The ensemble loop is
// GpuRenderer's (mesh pass, then the method's pass, per ensemble), but the accumulator here lives
// across frames for progressive refinement and both methods' data may stay resident together,
// which GpuRenderer::render (one finished image per call, the other method released) does not do.
#include "apbr/renderer/adaptive_renderer.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/transfer_function.hpp"
#include "gl/ensemble_accumulator.hpp"
#include "gl/ipbr_pass.hpp"
#include "gl/mesh_pass.hpp"
#include "gl/opbr_pass.hpp"
#include "gl/scene_buffers.hpp"

#include <nlohmann/json.hpp>
#include <spdlog/spdlog.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <deque>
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
}

namespace {

/// Reads bricks into the host cache on a background thread, so the chunked GPU uploads of an
/// I-PBR switch find them there (disk -> host off the render thread). The queue holds at most
/// `limit` keys; request() replaces it (the newest view wins: stale reads are dropped on purpose).
/// A failed read is logged and skipped: the render thread's own read of that brick reports it.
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
      try {
        (void)cache_.get(key);
      } catch (const std::exception& e) {
        spdlog::warn("brick prefetch of field {} step {} brick ({}, {}, {}) failed: {}", key.field, key.step, key.brick[0],
                     key.brick[1], key.brick[2], e.what());
      }
      lock.lock();
    }
  }

  BrickCache& cache_;
  std::size_t limit_;
  std::mutex mutex_;
  std::condition_variable wake_;
  std::deque<BrickKey> queue_; // at most limit_ keys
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
        prefetcher(b, s.prefetchQueueLimit) {}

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
  BrickPrefetcher prefetcher;       // last: its thread stops before the cache's users go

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

  /// Prepares the particle sets, freeing the bricks first if the budget needs their room.
  void prepareOpbr(const AdaptiveFrameRequest& r, const BrickOccupancy& occupancy, GpuRenderStats& stats, std::string& fallback) {
    const DatasetInfo& info = bricks.source().info();
    const double radius = r.render.particles.radius > 0.0
                              ? r.render.particles.radius
                              : defaultParticleRadius(r.camera, r.render.base.width, r.render.base.height, info.grid);
    ParticleSettings particles = r.render.particles;
    if (particles.generator == ParticleGenerator::Auto)
      particles.generator = context.info().software ? ParticleGenerator::Cpu : ParticleGenerator::Gpu;
    try {
      opbr.prepare(bricks, r.step, r.layers, occupancy, particles, radius, r.render.ensembles, r.render.seed, stats);
    } catch (const GpuBudgetExceeded&) {
      if (ipbr.bytes() == 0) throw;
      ipbr.release();
      fallback = "I-PBR bricks released to make room for the O-PBR particles";
      opbr.prepare(bricks, r.step, r.layers, occupancy, particles, radius, r.render.ensembles, r.render.seed, stats);
    }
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
      opbr.release();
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

Image AdaptiveRenderer::frame(const AdaptiveFrameRequest& r, double now, AdaptiveFrameStats* statsOut) {
  const auto start = std::chrono::steady_clock::now();
  Impl& m = *impl_;
  const DatasetInfo& info = m.bricks.source().info();
  validateRequest(r, info);
  AdaptiveFrameStats s;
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
    if (method == GpuMethod::Opbr) m.prepareOpbr(r, occupancy, passStats, s.fallback);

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
      for (int e = plan.accumulated - plan.ensembles; e < plan.accumulated; ++e) {
        keys.ensembleBase = e;
        uniforms.update(gl::makeFrameUniforms(r.camera, info.grid, r.render.base, static_cast<int>(r.layers.size()), keys));
        uniforms.bind();
        m.meshes->render(width, height);
        if (method == GpuMethod::Ipbr) m.ipbr.renderEnsemble(*acc, *m.meshes, r.render.estimator);
        else m.opbr.renderEnsemble(*acc, *m.meshes, e);
        acc->addedEnsembles(1);
      }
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
  s.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  if (statsOut) *statsOut = s;
  return image;
}

} // namespace apbr::renderer
