#include "cpu/progressive_cpu_backend.hpp"

#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/errors.hpp"
#include "cpu/frame_steps.hpp"
#include "cpu/opbr_projector.hpp"
#include "cpu/ray_caster.hpp"
#include "cpu/resident_volume.hpp"
#include "particles/generation_plan.hpp"
#include "reference/mesh_scene.hpp"

#include <algorithm>
#include <chrono>
#include <limits>
#include <optional>
#include <string>
#include <tbb/task_arena.h>
#include <utility>

namespace apbr::renderer {

namespace cpu {

namespace {

/// What the particle sets depend on (as the GL pass keys them): the TF's colour is not part of
/// it, since particles store their scalar and the colour is looked up at projection.
struct ParticleKey {
  struct Layer {
    std::size_t field = 0;
    std::vector<std::pair<double, double>> opacity;
    double dtRef = 0.0;
    ScalarQuantisation quantisation;
    bool operator==(const Layer&) const = default;
  };
  const BrickSource* source = nullptr; // a source's steps are immutable (as for BrickCache)
  std::int64_t step = 0;
  std::vector<Layer> layers;
  double radius = 0.0;
  int sets = 0;
  std::uint32_t seed = 0;
  std::int64_t maxPerCell = 0;
  std::int64_t maxParticles = 0;
  bool operator==(const ParticleKey&) const = default;
};

ParticleKey particleKey(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                        const ParticleSettings& particles, double radius, int sets, std::uint32_t seed) {
  ParticleKey key;
  key.source = &bricks.source();
  key.step = step;
  for (const FieldLayer& layer : layers) {
    ParticleKey::Layer l;
    l.field = layer.field;
    for (const OpacityPoint& p : layer.tf.opacityPoints()) l.opacity.emplace_back(p.value, p.alpha);
    l.dtRef = layer.tf.dtRef();
    l.quantisation = particleScalarQuantisation(bricks.source(), step, layer);
    key.layers.push_back(std::move(l));
  }
  key.radius = radius;
  key.sets = sets;
  key.seed = seed;
  key.maxPerCell = particles.maxPerCell;
  key.maxParticles = particles.maxParticles;
  return key;
}

std::int64_t bytesOf(const ParticleSet& set) {
  return static_cast<std::int64_t>(set.particles.size() * sizeof(Particle));
}

/// The projection's scratch (cpu/opbr_projector.cpp, charged there as it grows). Per particle:
/// each fragment is four 32-bit columns, a 32-bit index of the large footprints and a 12-byte
/// sorted record, 32 bytes, and a particle of the matched radius makes about one fragment; the
/// buffers are kept across the sets of a frame, so one set's worth covers any number projected
/// together. Per pixel: the rays' six float columns, the resolve's sum, depth and depth keys
/// (bridge/image_budget.cpp counts the same 52). A set is held only with this much left beside
/// it: a set that filled the budget would be made (the costly part) and then refused at its
/// projection. The controller coarsens further where a frame's fragments exceed it.
constexpr std::int64_t kProjectionBytesPerParticle = 32;
constexpr std::int64_t kProjectionBytesPerPixel = 52;

/// The meshes' host copy, counted twice: Embree's scene holds its own copy of the triangles and a
/// BVH of about the same size, which it does not report.
std::int64_t meshBytes(const std::vector<TriangleMesh>& meshes) {
  std::int64_t bytes = 0;
  for (const TriangleMesh& m : meshes)
    bytes +=
        static_cast<std::int64_t>(m.positions.size() * sizeof(glm::vec3) + m.triangles.size() * sizeof(glm::uvec3));
  return 2 * bytes;
}

/// A charge held for as long as the object lives (moved, not copied).
class Charge {
public:
  Charge() = default;
  Charge(GpuMemoryAccount& account, GpuMemoryUse use, std::int64_t bytes)
      : account_(&account), use_(use), bytes_(bytes) {
    account.charge(use, bytes); // throws GpuBudgetExceeded, holding nothing
  }
  Charge(Charge&& other) noexcept { *this = std::move(other); }
  Charge& operator=(Charge&& other) noexcept {
    if (this != &other) {
      reset();
      std::swap(account_, other.account_);
      use_ = other.use_;
      std::swap(bytes_, other.bytes_);
    }
    return *this;
  }
  ~Charge() { reset(); }
  void reset() {
    if (account_ && bytes_ > 0) account_->release(use_, bytes_);
    account_ = nullptr;
    bytes_ = 0;
  }

private:
  GpuMemoryAccount* account_ = nullptr;
  GpuMemoryUse use_ = GpuMemoryUse::Scratch;
  std::int64_t bytes_ = 0;
};

} // namespace

struct ProgressiveCpuBackend::Impl {
  Impl(GpuMemoryAccount& a, int threads, double sliceSeconds)
      : account(a), arena(threads > 0 ? threads : tbb::task_arena::automatic),
        strips(std::max(sliceSeconds, 0.0), kRayTileSide) {}

  GpuMemoryAccount& account;
  tbb::task_arena arena;
  /// The I-PBR strips of a frame that hands the pool over at slice boundaries (castRays).
  StripPlanner strips;
  /// The scene the kernels read: the brick source of the last prepare, the meshes of setMeshes;
  /// camera, layers and settings are the batch's.
  FrameRequest request;

  // I-PBR
  std::optional<ResidentVolume> resident;
  std::optional<BrickOccupancy> occupancy; // of the last prepareBricks: which layer draws where
  std::int64_t uploaded = 0;

  // O-PBR
  std::optional<ParticleKey> key;
  std::vector<FieldLayer> particleLayers; // the plan points at their TFs
  std::optional<particles::GenerationPlan> plan;
  BrickCache* particleBricks = nullptr;
  std::vector<ParticleSet> sets; // one per ensemble; empty where not made (or dropped)
  std::vector<Charge> setCharges;
  std::vector<std::uint8_t> made;
  bool oneSetAtATime = false; // the Lr sets do not fit together
  double radius = 0.0;
  FrameStats* particleStats = nullptr; // the frame's, from prepareParticles
  ParticleSetProvider provider;

  // Meshes and the accumulation
  bool meshesSet = false;
  std::optional<reference::MeshScene> meshScene;
  Charge meshCharge;
  std::vector<float> sum, depth;
  int width = 0, height = 0, ensembles = 0;
  Charge accumulationCharge;

  void releaseSets() {
    sets.clear();
    setCharges.clear();
    made.clear();
    key.reset();
    plan.reset();
    oneSetAtATime = false;
  }

  void dropSetsExcept(int keep) {
    for (std::size_t e = 0; e < sets.size(); ++e)
      if (static_cast<int>(e) != keep && made[e]) {
        sets[e] = ParticleSet{};
        setCharges[e].reset();
        made[e] = 0;
      }
  }

  int heldSets() const { return static_cast<int>(std::count(made.begin(), made.end(), std::uint8_t{1})); }

  /// The set's charge, refused (nothing charged) when what is left beside it cannot take its
  /// projection's scratch.
  Charge chargeWithRoomToProject(const ParticleSet& set) {
    const std::int64_t bytes = bytesOf(set);
    const std::int64_t reserve = static_cast<std::int64_t>(set.particles.size()) * kProjectionBytesPerParticle +
                                 std::int64_t{width} * height * kProjectionBytesPerPixel;
    if (account.available() - bytes < reserve)
      throw GpuBudgetExceeded("GPU memory budget '" + account.name() + "': an O-PBR set of " +
                              std::to_string(set.particles.size()) + " particles (" + std::to_string(bytes) +
                              " bytes) leaves no room for its projection (" + std::to_string(reserve) +
                              " bytes); " + std::to_string(account.available()) + " available");
    return Charge(account, GpuMemoryUse::Particles, bytes);
  }

  /// Makes set e and charges it; when the sets held with it do not fit, drops them and holds one
  /// set at a time from then on. Throws GpuBudgetExceeded when not even this set fits alone with
  /// room for its projection.
  void makeSet(int e) {
    const auto index = static_cast<std::size_t>(e);
    if (made[index]) return;
    if (oneSetAtATime) dropSetsExcept(-1);
    const auto started = std::chrono::steady_clock::now();
    ParticleSet set;
    arena.execute([&] {
      set = provider ? provider(*plan, request.scene.step, e, key->seed)
                     : particles::generateSet(*particleBricks, request.scene.step, *plan, e, key->seed, 0);
    });
    Charge charge;
    try {
      charge = chargeWithRoomToProject(set);
    } catch (const GpuBudgetExceeded&) {
      dropSetsExcept(-1);
      oneSetAtATime = true;
      charge = chargeWithRoomToProject(set); // throws: not even one set fits
    }
    setCharges[index] = std::move(charge);
    if (particleStats) {
      particleStats->generationSeconds +=
          std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
      particleStats->particles += static_cast<std::int64_t>(set.particles.size());
      particleStats->cappedCells += set.cappedCells;
      particleStats->particleCapReached = particleStats->particleCapReached || set.capReached;
      particleStats->particleBytes = account.used(GpuMemoryUse::Particles);
    }
    sets[index] = std::move(set);
    made[index] = 1;
  }

  void ensureAccumulation(int w, int h) {
    if (w == width && h == height && !sum.empty()) return;
    sum.clear();
    depth.clear();
    accumulationCharge.reset(); // the old image goes before the new one is charged
    width = height = ensembles = 0;
    const auto pixels = static_cast<std::size_t>(w) * static_cast<std::size_t>(h);
    accumulationCharge =
        Charge(account, GpuMemoryUse::RenderTargets, static_cast<std::int64_t>(pixels * 5 * sizeof(float)));
    sum.assign(4 * pixels, 0.0f);
    depth.assign(pixels, std::numeric_limits<float>::infinity());
    width = w;
    height = h;
  }

  /// Adds an image that is the mean of `count` ensembles.
  void add(const Image& image, int count) {
    const auto weight = static_cast<float>(count);
    for (std::size_t i = 0; i < sum.size(); ++i) sum[i] += image.rgba[i] * weight;
    std::copy(image.depth.begin(), image.depth.end(), depth.begin()); // as the GL pass: the last ensemble's
    ensembles += count;
  }

  /// The kernels' per-frame setup from the request as the batch made it.
  void describe(FrameSetup& setup, const PixelRays& rays, int first, bool sampled) {
    setup.request = &request;
    setup.rays = &rays;
    if (sampled) markBricks(request, *occupancy, setup);
    bindLayers(request, sampled ? &*resident : nullptr, setup);
    markOccupiedCells(request, sampled, setup);
    describeSampling(request, setup);
    setup.meshes = meshScene && !meshScene->empty() ? &*meshScene : nullptr;
    setup.firstEnsemble = first;
  }

  void accumulateIpbr(const EnsembleBatch& batch) {
    APBR_CHECK(resident.has_value() && occupancy.has_value(), "I-PBR accumulate() before prepareBricks()");
    const PixelRays rays(batch.camera, width, height);
    FrameSetup setup;
    describe(setup, rays, batch.first, true);
    FrameStats stats;
    // Cut into strips only where the frame hands over between slices: each strip ends in a
    // barrier (the pool waits for its slowest tile), which costs a little where no one waits.
    const std::function<void()> boundary = [&batch] { batch.sliceBoundary(); };
    const RaySlices slices{&strips, &boundary};
    const bool sliced = batch.betweenSlices && *batch.betweenSlices;
    Image image = castRays(setup, width, height, arena, stats, batch.cancelled, sliced ? &slices : nullptr);
    if (batch.cancelRequested()) throw FrameCancelled(); // the image misses tiles: not added
    add(image, batch.count);
  }

  void accumulateOpbr(const EnsembleBatch& batch) {
    APBR_CHECK(plan.has_value(), "O-PBR accumulate() before prepareParticles()");
    APBR_CHECK(batch.first >= 0 && batch.first + batch.count <= static_cast<int>(sets.size()),
               "O-PBR: no particle set for this ensemble");
    const PixelRays rays(batch.camera, width, height);
    FrameSetup setup;
    describe(setup, rays, batch.first, false);
    // The slices: each set's generation (not cut: one parallel loop over the plan's cells) and
    // the projection of the batch's sets together (not cut either: one image is the mean of the
    // sets projected at once, so projecting them apart would change its rounding). Between them
    // the batch's slice boundary: a cancellation stops there, and a frame sharing the pool hands
    // it over there.
    for (int e = batch.first; e < batch.first + batch.count && !oneSetAtATime; ++e) {
      if (made[static_cast<std::size_t>(e)]) {
        if (batch.cancelRequested()) throw FrameCancelled(); // nothing to hand over between
        continue;
      }
      batch.sliceBoundary();
      makeSet(e);
    }
    if (!oneSetAtATime) {
      batch.sliceBoundary();
      Image image;
      try {
        arena.execute([&] { image = projectParticles(setup, sets, radius, account, nullptr); });
        add(image, batch.count);
        return;
      } catch (const GpuBudgetExceeded&) {
        // The sets fit together but leave no room for their projection's scratch (its fragment
        // bins grow with the particles projected at once): one set at a time from now on. Nothing
        // was added, so the batch starts again below.
        if (heldSets() <= 1) throw;
        dropSetsExcept(-1);
        oneSetAtATime = true;
      }
    }
    request.settings.ensembles = 1;
    for (int e = batch.first; e < batch.first + batch.count; ++e) {
      batch.sliceBoundary();
      makeSet(e);
      setup.firstEnsemble = e;
      Image image;
      arena.execute([&] { image = projectParticles(setup, sets, radius, account, nullptr); });
      add(image, 1);
    }
  }
};

ProgressiveCpuBackend::ProgressiveCpuBackend(GpuMemoryAccount& account, int threads, double sliceSeconds)
    : impl_(std::make_unique<Impl>(account, threads, sliceSeconds)) {
  if (threads < 0) throw RequestError("CPU back end: threads must be >= 0");
}

ProgressiveCpuBackend::~ProgressiveCpuBackend() = default;

GpuMemoryAccount& ProgressiveCpuBackend::account() { return impl_->account; }

std::int64_t ProgressiveCpuBackend::maxParticlesPerSet() const { return std::numeric_limits<std::int64_t>::max(); }

std::int64_t ProgressiveCpuBackend::bytesToHoldParticle() const {
  return std::int64_t(sizeof(Particle)) + kProjectionBytesPerParticle;
}

std::int64_t ProgressiveCpuBackend::prepareBricks(BrickCache& bricks, std::int64_t step,
                                                  const std::vector<FieldLayer>& layers,
                                                  const BrickOccupancy& occupancy,
                                                  const std::vector<std::int64_t>& visible, std::int64_t maxUploads,
                                                  FrameStats& stats) {
  Impl& d = *impl_;
  const BrickSource& source = bricks.source();
  if (!d.resident || !d.resident->matches(&source, step)) {
    d.resident.reset(); // free the old copies before charging new ones
    d.resident.emplace(d.account, &source, step);
  }
  d.occupancy = occupancy;
  d.request.scene.bricks = &bricks;
  d.request.scene.step = step;
  const BrickGrid grid = source.info().brickGrid();
  std::vector<std::vector<std::uint8_t>> needed(source.info().fields.size(),
                                                std::vector<std::uint8_t>(static_cast<std::size_t>(grid.count()), 0));
  std::int64_t missing = 0, building = 0;
  for (const std::int64_t b : visible) {
    const Index3 brick = grid.fromLinear(b);
    for (std::size_t i = 0; i < layers.size(); ++i) {
      const std::size_t field = layers[i].field;
      std::uint8_t& want = needed[field][static_cast<std::size_t>(b)];
      if (want || !occupancy.occupied(i, brick)) continue;
      if (d.resident->block(field, b)) {
        want = 1; // resident already: kept
      } else if (maxUploads < 0 || building < maxUploads) {
        want = 1;
        ++building;
      } else {
        ++missing;
      }
    }
  }
  try {
    d.arena.execute([&] { d.resident->update(bricks, needed); });
  } catch (const GpuBudgetExceeded&) {
    d.resident.reset(); // update freed every block; nothing stays charged
    throw;
  }
  d.uploaded += building;
  stats.residentBricks = d.resident->residentBlocks();
  stats.brickBytes = d.resident->bytes();
  return missing;
}

void ProgressiveCpuBackend::releaseBricks() {
  impl_->resident.reset();
  impl_->occupancy.reset();
}

std::int64_t ProgressiveCpuBackend::brickBytes() const { return impl_->resident ? impl_->resident->bytes() : 0; }

BrickLayout ProgressiveCpuBackend::brickLayout() const {
  return {[](const FieldInfo& field, const BrickGrid& grid) { return blockBytes(field.type, grid.brickSize); },
          [](const DatasetInfo& info, std::size_t) { return blockTableBytes(info); }};
}
std::int64_t ProgressiveCpuBackend::residentBricks() const {
  return impl_->resident ? impl_->resident->residentBlocks() : 0;
}
std::int64_t ProgressiveCpuBackend::uploadedBricks() const { return impl_->uploaded; }

void ProgressiveCpuBackend::prepareParticles(BrickCache& bricks, std::int64_t step,
                                             const std::vector<FieldLayer>& layers, const BrickOccupancy& occupancy,
                                             const ParticleSettings& particles, double radius, int sets,
                                             std::uint32_t seed, FrameStats& stats) {
  Impl& d = *impl_;
  APBR_CHECK(sets >= 1, "O-PBR needs at least one particle set");
  d.request.scene.bricks = &bricks;
  d.request.scene.step = step;
  d.particleStats = &stats;
  ParticleKey key = particleKey(bricks, step, layers, particles, radius, sets, seed);
  if (d.key && *d.key == key) {
    d.particleLayers = layers; // the colour TF may have changed; the sets have not
    stats.particles = 0;
    for (std::size_t e = 0; e < d.sets.size(); ++e)
      if (d.made[e]) {
        stats.particles += static_cast<std::int64_t>(d.sets[e].particles.size());
        stats.cappedCells += d.sets[e].cappedCells;
        stats.particleCapReached = stats.particleCapReached || d.sets[e].capReached;
      }
    stats.particleBytes = d.account.used(GpuMemoryUse::Particles);
    return;
  }
  d.releaseSets();
  try {
    d.particleLayers = layers;
    d.plan = particles::makeGenerationPlan(bricks.source(), step, d.particleLayers, occupancy, radius,
                                           particles.maxPerCell, particles.maxParticles);
    d.particleBricks = &bricks;
    d.radius = radius;
    d.key = std::move(key);
    d.sets.assign(static_cast<std::size_t>(sets), ParticleSet{});
    d.setCharges.resize(static_cast<std::size_t>(sets));
    d.made.assign(static_cast<std::size_t>(sets), 0);
    // Only set 0 now: the first image waits for one set, and a refinement that stops early
    // never makes the rest.
    d.makeSet(0);
  } catch (...) {
    d.releaseSets();
    throw;
  }
}

void ProgressiveCpuBackend::releaseParticles() { impl_->releaseSets(); }

void ProgressiveCpuBackend::setParticleProvider(ParticleSetProvider provider) { impl_->provider = std::move(provider); }

void ProgressiveCpuBackend::setMeshes(const std::vector<TriangleMesh>& meshes) {
  Impl& d = *impl_;
  d.meshesSet = false;
  d.meshScene.reset(); // the old meshes go before the new ones are charged
  d.meshCharge.reset();
  d.request.scene.meshes.clear();
  d.meshCharge = Charge(d.account, GpuMemoryUse::Meshes, meshBytes(meshes));
  d.request.scene.meshes = meshes;
  if (!meshes.empty()) d.meshScene.emplace(d.request.scene.meshes); // RequestError for a bad mesh
  d.meshesSet = true;
}

void ProgressiveCpuBackend::accumulate(const EnsembleBatch& batch) {
  Impl& d = *impl_;
  APBR_CHECK(d.meshesSet, "accumulate() before setMeshes()");
  APBR_CHECK(batch.count >= 1, "accumulate() without ensembles");
  const RenderSettings& base = batch.settings.base;
  d.ensureAccumulation(base.width, base.height);
  if (batch.restart) {
    std::fill(d.sum.begin(), d.sum.end(), 0.0f);
    d.ensembles = 0;
  }
  d.request.camera = batch.camera;
  d.request.scene.step = batch.step;
  d.request.scene.layers = batch.layers;
  d.request.settings = batch.settings;
  d.request.settings.method = batch.method;
  d.request.settings.ensembles = batch.count;
  if (batch.method == Method::Ipbr)
    d.accumulateIpbr(batch);
  else
    d.accumulateOpbr(batch);
}

int ProgressiveCpuBackend::accumulatedEnsembles() const { return impl_->ensembles; }

Image ProgressiveCpuBackend::resolve() {
  const Impl& d = *impl_;
  APBR_CHECK(d.ensembles > 0, "resolve() before accumulate()");
  Image image(d.width, d.height);
  const float inverse = 1.0f / static_cast<float>(d.ensembles);
  for (std::size_t i = 0; i < d.sum.size(); ++i) image.rgba[i] = d.sum[i] * inverse;
  image.depth = d.depth;
  return image;
}

} // namespace cpu

// The CPU back end's constructor of the controller, next to the back end it makes.
AdaptiveRenderer::AdaptiveRenderer(const CpuBackendOptions& cpu, GpuMemoryAccount& account, BrickCache& bricks,
                                   const AdaptiveRendererSettings& settings)
    : AdaptiveRenderer((settings.validate(), std::make_unique<cpu::ProgressiveCpuBackend>(account, cpu.threads,
                                                                                       settings.sliceSeconds)),
                       bricks, settings) {}

} // namespace apbr::renderer
