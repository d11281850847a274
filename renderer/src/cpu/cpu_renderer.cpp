// CpuRenderer: validates a request, keeps the occupied bricks resident as margin blocks, and
// renders the image in 16 x 16 tiles as oneTBB tasks. Each pixel is computed alone, so the image
// does not depend on the thread count or the order in which tiles run.
#include "apbr/renderer/cpu_renderer.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/reference_renderer.hpp" // referenceStepLength: the one definition of dt
#include "cpu/frame_steps.hpp"
#include "cpu/opbr_projector.hpp"
#include "cpu/ray_caster.hpp"
#include "cpu/resident_volume.hpp"
#include "cpu/simd_samples.hpp"

#include <tbb/blocked_range.h>
#include <tbb/parallel_for.h>
#include <tbb/task_arena.h>

#include <atomic>
#include <chrono>
#include <cmath>
#include <optional>

namespace apbr::renderer {

namespace {

constexpr int kTileSide = cpu::kRayTileSide;

void validateCpuSettings(const FrameRequest& request) {
  const RenderSettings& s = request.settings.base;
  const Shading& sh = s.shading;
  for (double v : {sh.ambient, sh.diffuse, sh.specular, sh.shininess})
    if (!(std::isfinite(v) && v >= 0.0)) throw RequestError("shading coefficients must be finite and non-negative");
  for (int c = 0; c < 4; ++c)
    if (!(s.background[c] >= 0.0 && s.background[c] <= 1.0)) throw RequestError("background components must be in [0, 1]");
  const double volume = request.scene.bricks->source().info().grid.cellVolume();
  if (!(volume > 0.0) || !std::isfinite(volume))
    throw DataError("dataset '" + request.scene.bricks->source().info().name +
                    "': the grid's placement is not an invertible affine map");
}

} // namespace

struct CpuRenderer::Impl {
  GpuMemoryAccount& account;
  int threads;
  bool simd;
  double coarsestExpectedStep = 0.0; // setCoarsestExpectedStep; 0: the request's step
  std::optional<cpu::ResidentVolume> resident;
  cpu::ParticleSets particles{account};
  std::optional<tbb::task_arena> arena;
  int arenaThreads = -1;

  Impl(GpuMemoryAccount& a, int t, bool s) : account(a), threads(t), simd(s) {}

  double prepareMethodData(const FrameRequest& request, const BrickOccupancy& occupancy,
                           const std::vector<std::vector<std::uint8_t>>& needed, tbb::task_arena& workers,
                           FrameStats& stats);

  tbb::task_arena& arenaFor(int requested) {
    const int want = requested > 0 ? requested : threads > 0 ? threads : tbb::task_arena::automatic;
    if (!arena || arenaThreads != want) {
      arena.emplace(want);
      arenaThreads = want;
    }
    return *arena;
  }
};

CpuRenderer::CpuRenderer(GpuMemoryAccount& account, int threads, bool simd)
    : impl_(std::make_unique<Impl>(account, threads, simd)) {
  if (threads < 0) throw RequestError("CPU renderer: threads must be >= 0");
}

CpuRenderer::~CpuRenderer() = default;

void CpuRenderer::setCoarsestExpectedStep(double stepFraction) {
  if (!(stepFraction >= 0.0) || !std::isfinite(stepFraction))
    throw RequestError("CPU renderer: the coarsest expected step must be finite and >= 0");
  impl_->coarsestExpectedStep = stepFraction;
}

std::string_view CpuRenderer::simdTarget() { return cpu::simdTargetName(); }

void CpuRenderer::releaseResident() {
  impl_->resident.reset();
  impl_->particles.release();
}

namespace cpu { // the frame's steps, declared in cpu/frame_steps.hpp for the progressive back end

/// Which bricks each layer can draw from (BrickOccupancy's exact rule, or every brick when
/// skipping is off) into setup.brickMask, and so which blocks of which fields must be resident.
std::vector<std::vector<std::uint8_t>> markBricks(const FrameRequest& request, const BrickOccupancy& occupancy,
                                                  cpu::FrameSetup& setup) {
  const FrameScene& scene = request.scene;
  const DatasetInfo& info = scene.bricks->source().info();
  const BrickGrid grid = info.brickGrid();
  const auto brickCount = static_cast<std::size_t>(grid.count());
  std::vector<std::vector<std::uint8_t>> needed(info.fields.size(), std::vector<std::uint8_t>(brickCount, 0));
  setup.brickMask.assign(brickCount, 0);
  for (std::size_t b = 0; b < brickCount; ++b) {
    const Index3 brick = grid.fromLinear(static_cast<std::int64_t>(b));
    for (std::size_t i = 0; i < scene.layers.size(); ++i)
      if (!request.settings.base.skipEmptyBricks || occupancy.occupied(i, brick)) {
        setup.brickMask[b] |= 1u << i;
        needed[scene.layers[i].field][b] = 1;
      }
  }
  return needed;
}

/// Each layer's TF table, missing value and resident blocks (I-PBR only: O-PBR samples no voxels).
void bindLayers(const FrameRequest& request, const cpu::ResidentVolume* resident, cpu::FrameSetup& setup) {
  const FrameScene& scene = request.scene;
  const DatasetInfo& info = scene.bricks->source().info();
  const std::size_t layerCount = scene.layers.size(), brickCount = setup.brickMask.size();
  for (const FieldLayer& layer : scene.layers) {
    setup.tfs.emplace_back(layer.tf);
    const std::optional<double>& missing = info.fields[layer.field].missingValue;
    setup.missingValues.push_back(missing ? std::optional<float>(static_cast<float>(*missing)) : std::nullopt);
  }
  setup.layerBlocks.assign(brickCount * layerCount, nullptr);
  if (!resident) return;
  for (std::size_t b = 0; b < brickCount; ++b)
    for (std::size_t i = 0; i < layerCount; ++i)
      if ((setup.brickMask[b] >> i) & 1u)
        setup.layerBlocks[b * layerCount + i] = resident->block(scene.layers[i].field, static_cast<std::int64_t>(b));
}

/// Skip cells inside occupied bricks: empty where every layer's TF is zero on the cell's voxel
/// range. A brick with special voxels (no ranges) keeps every cell.
void markOccupiedCells(const FrameRequest& request, bool sampled, cpu::FrameSetup& setup) {
  const BrickGrid grid = request.scene.bricks->source().info().brickGrid();
  const std::size_t layerCount = request.scene.layers.size(), brickCount = setup.brickMask.size();
  setup.cellSize = cpu::skipCellSize(grid.brickSize);
  setup.cellsPerBrick = grid.brickSize / setup.cellSize;
  setup.cellOccupied.assign(brickCount, {});
  if (!sampled || setup.cellsPerBrick <= 1 || !request.settings.base.skipEmptyBricks) return;
  const auto cells = static_cast<std::size_t>(setup.cellsPerBrick * setup.cellsPerBrick * setup.cellsPerBrick);
  for (std::size_t b = 0; b < brickCount; ++b) {
    if (setup.brickMask[b] == 0) continue;
    std::vector<std::uint8_t> occupied(cells, 0);
    bool known = true;
    for (std::size_t i = 0; i < layerCount && known; ++i) {
      const cpu::VoxelBlock* block = setup.layerBlocks[b * layerCount + i];
      if (!block) continue;
      if (block->cellLow.size() != cells) {
        known = false; // special voxels: no ranges, every cell may be occupied
        break;
      }
      const TransferFunction& tf = request.scene.layers[i].tf;
      for (std::size_t c = 0; c < cells; ++c)
        if (!occupied[c] && tf.maxAlpha(block->cellLow[c], block->cellHigh[c]) > 0.0) occupied[c] = 1;
    }
    if (known) setup.cellOccupied[b] = std::move(occupied);
  }
}

/// The grid's placement, the sample step, termination and shading, in the form the kernels take.
void describeSampling(const FrameRequest& request, cpu::FrameSetup& setup) {
  const DatasetInfo& info = request.scene.bricks->source().info();
  const BrickGrid grid = info.brickGrid();
  const RenderSettings& base = request.settings.base;
  setup.dims = info.grid.dims;
  setup.brickCounts = grid.counts();
  setup.brickSize = grid.brickSize;
  setup.indexFromWorld = glm::inverse(info.grid.worldFromIndex());
  // f_world(x) = f_index(M^-1 x) => grad_world = M^-T grad_index (M: the Jacobian).
  setup.gradientToWorld = glm::mat3(glm::transpose(glm::dmat3(setup.indexFromWorld)));
  setup.boxLow = info.grid.indexBoxMin();
  setup.boxHigh = info.grid.indexBoxMax();
  setup.dt = referenceStepLength(info.grid, base.stepFraction);
  setup.termination = static_cast<float>(std::min(base.terminationTransmittance, cpu::kMaxTerminationTransmittance));
  const Shading& sh = base.shading;
  setup.shading = sh.enabled;
  setup.ambient = static_cast<float>(sh.ambient);
  setup.diffuse = static_cast<float>(sh.diffuse);
  setup.specular = static_cast<float>(sh.specular);
  setup.shininess = static_cast<float>(sh.shininess);
}

/// I-PBR: the image in kTileSide tiles as oneTBB tasks, with the samples evaluated and skipped.
Image castRays(const cpu::FrameSetup& setup, int width, int height, tbb::task_arena& arena, FrameStats& stats,
               const std::function<bool()>* cancelled, const RaySlices* slices) {
  Image image(width, height);
  const int tilesX = (width + kTileSide - 1) / kTileSide;
  std::atomic<std::int64_t> samples{0}, skipped{0};
  // A tile of 256 rays is the slice a cancellation waits for; once seen, the rest are skipped.
  std::atomic<bool> stopped{false};
  const bool cancellable = cancelled && *cancelled;
  // Tile rows [firstRow, lastRow) of the image as one parallel loop over their tiles. The tiles
  // are the same whatever the strips, and a pixel's rays are keyed by the pixel alone, so the
  // image does not depend on where the strips are cut.
  auto castStrip = [&](int firstRow, int lastRow) {
    arena.execute([&] {
      tbb::parallel_for(tbb::blocked_range<int>(firstRow * tilesX, lastRow * tilesX, 1),
                        [&](const tbb::blocked_range<int>& range) {
                          cpu::TileCounters counters;
                          for (int t = range.begin(); t < range.end(); ++t) {
                            if (cancellable && (stopped.load(std::memory_order_relaxed) || (*cancelled)())) {
                              stopped.store(true, std::memory_order_relaxed);
                              break;
                            }
                            const int tx = t % tilesX, ty = t / tilesX;
                            cpu::renderTile(setup, tx * kTileSide, std::min(width, (tx + 1) * kTileSide),
                                            ty * kTileSide, std::min(height, (ty + 1) * kTileSide), image, counters);
                          }
                          samples += counters.samples;
                          skipped += counters.skipped;
                        });
    });
  };
  const int tilesY = (height + kTileSide - 1) / kTileSide;
  if (!slices || !slices->planner || slices->planner->deadline() <= 0.0 || !slices->boundary ||
      !*slices->boundary) {
    castStrip(0, tilesY);
  } else {
    // Strips of whole tile rows sized by their measured time to the deadline; between two, on
    // this (the frame's) thread and outside every task, the boundary (which may hand the pool
    // over to another frame, or throw to stop this one).
    StripPlanner& planner = *slices->planner;
    planner.begin(width, height);
    for (int y = 0; y < height && !stopped.load();) {
      const int rows = std::min(planner.rows(y), height - y);
      const auto start = std::chrono::steady_clock::now();
      castStrip(y / kTileSide, (y + rows + kTileSide - 1) / kTileSide);
      planner.measured(y, rows, std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count());
      y += rows;
      if (y < height) (*slices->boundary)();
    }
  }
  stats.samples = samples;
  stats.skippedSamples = skipped;
  return image;
}

} // namespace cpu

/// The method's data resident (the other method's freed first): the I-PBR voxel blocks, or the
/// O-PBR particle sets; returns the particle radius (0 for I-PBR).
double CpuRenderer::Impl::prepareMethodData(const FrameRequest& request, const BrickOccupancy& occupancy,
                                            const std::vector<std::vector<std::uint8_t>>& needed,
                                            tbb::task_arena& workers, FrameStats& stats) {
  const FrameSettings& settings = request.settings;
  const BrickSource& source = request.scene.bricks->source();
  if (settings.method == Method::Opbr) {
    resident.reset(); // the method's data only: the voxels go while particles are drawn
    const double radius = settings.particles.radius > 0.0
                              ? settings.particles.radius
                              : defaultParticleRadius(request.camera, settings.base.width, settings.base.height,
                                                      source.info().grid);
    particles.prepare(request, occupancy, radius, settings.ensembles, workers.max_concurrency(), stats);
    return radius;
  }
  particles.release();
  if (!resident || !resident->matches(&source, request.scene.step)) {
    resident.reset(); // free the old copies before charging new ones
    resident.emplace(account, &source, request.scene.step);
  }
  workers.execute([&] { resident->update(*request.scene.bricks, needed); });
  return 0.0;
}

Image CpuRenderer::render(const FrameRequest& request, FrameStats* statsOut) {
  const auto started = std::chrono::steady_clock::now();
  validateFrameRequest(request);
  validateCpuSettings(request);
  const FrameSettings& settings = request.settings;
  const BrickSource& source = request.scene.bricks->source();
  const bool opbr = settings.method == Method::Opbr;

  std::optional<reference::MeshScene> meshScene;
  if (!request.scene.meshes.empty()) meshScene.emplace(request.scene.meshes); // RequestError for a bad mesh
  const BrickOccupancy occupancy(source, request.scene.step, request.scene.layers);
  cpu::FrameSetup setup;
  setup.request = &request;
  const cpu::PixelRays rays(request.camera, settings.base.width, settings.base.height);
  setup.rays = &rays;
  const auto needed = markBricks(request, occupancy, setup);

  tbb::task_arena& arena = impl_->arenaFor(settings.base.threads);
  FrameStats stats;
  const double radius = impl_->prepareMethodData(request, occupancy, needed, arena, stats);
  bindLayers(request, opbr ? nullptr : &*impl_->resident, setup);
  markOccupiedCells(request, !opbr, setup);
  describeSampling(request, setup);
  if (!opbr && settings.estimator == IpbrEstimator::Expected && impl_->coarsestExpectedStep > settings.base.stepFraction)
    setup.dt = referenceStepLength(source.info().grid, impl_->coarsestExpectedStep);
  setup.meshes = meshScene && !meshScene->empty() ? &*meshScene : nullptr;
  setup.simd = impl_->simd;

  Image image;
  const std::int64_t brickCount = source.info().brickGrid().count();
  if (opbr) {
    std::int64_t fragments = 0;
    // The projection's buffers are charged too: where they do not fit, the other keys' sets go first.
    for (;;) {
      try {
        arena.execute(
            [&] { image = cpu::projectParticles(setup, impl_->particles.sets(), radius, impl_->account, &fragments); });
        break;
      } catch (const GpuBudgetExceeded&) {
        if (!impl_->particles.dropOtherKeys()) throw;
        stats.particleBytes = impl_->particles.bytes();
      }
    }
    stats.skippedBricks = brickCount - occupancy.occupiedCount();
  } else {
    image = castRays(setup, settings.base.width, settings.base.height, arena, stats);
    stats.residentBricks = impl_->resident->residentBlocks();
    stats.brickBytes = impl_->resident->bytes();
    stats.skippedBricks = settings.base.skipEmptyBricks ? brickCount - occupancy.occupiedCount() : 0;
  }
  if (statsOut) {
    stats.backend = Backend::Cpu;
    stats.method = settings.method;
    stats.ensembles = settings.ensembles;
    stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    *statsOut = stats;
  }
  return image;
}

} // namespace apbr::renderer
