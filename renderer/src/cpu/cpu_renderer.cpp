// CpuRenderer: validates a request, keeps the occupied bricks resident as margin blocks, and
// renders the image in 16 x 16 tiles as oneTBB tasks. Each pixel is computed alone, so the image
// does not depend on the thread count or the order in which tiles run.
#include "apbr/renderer/cpu_renderer.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/reference_renderer.hpp" // referenceStepLength: the one definition of dt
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

/// Pixels per tile side: 256 rays amortise a task's cost and keep a tile's bricks in cache.
constexpr int kTileSide = 16;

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
  std::optional<cpu::ResidentVolume> resident;
  cpu::ParticleSets particles{account};
  std::optional<tbb::task_arena> arena;
  int arenaThreads = -1;

  Impl(GpuMemoryAccount& a, int t, bool s) : account(a), threads(t), simd(s) {}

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

std::string_view CpuRenderer::simdTarget() { return cpu::simdTargetName(); }

void CpuRenderer::releaseResident() {
  impl_->resident.reset();
  impl_->particles.release();
}

Image CpuRenderer::render(const FrameRequest& request, FrameStats* statsOut) {
  const auto started = std::chrono::steady_clock::now();
  validateFrameRequest(request);
  validateCpuSettings(request);
  const FrameScene& scene = request.scene;
  const FrameSettings& settings = request.settings;
  BrickCache& bricks = *scene.bricks;
  const BrickSource& source = bricks.source();
  const DatasetInfo& info = source.info();
  const BrickGrid grid = info.brickGrid();
  const std::size_t layerCount = scene.layers.size();

  std::optional<reference::MeshScene> meshScene;
  if (!scene.meshes.empty()) meshScene.emplace(scene.meshes); // throws RequestError for a bad mesh

  // Which bricks each layer can draw from (BrickOccupancy's exact rule), and so which blocks of
  // which fields must be resident.
  const BrickOccupancy occupancy(source, scene.step, scene.layers);
  const auto brickCount = static_cast<std::size_t>(grid.count());
  std::vector<std::vector<std::uint8_t>> needed(info.fields.size(), std::vector<std::uint8_t>(brickCount, 0));
  cpu::FrameSetup setup;
  setup.request = &request;
  const cpu::PixelRays rays(request.camera, settings.base.width, settings.base.height);
  setup.rays = &rays;
  setup.brickMask.assign(brickCount, 0);
  for (std::size_t b = 0; b < brickCount; ++b) {
    const Index3 brick = grid.fromLinear(static_cast<std::int64_t>(b));
    for (std::size_t i = 0; i < layerCount; ++i)
      if (!settings.base.skipEmptyBricks || occupancy.occupied(i, brick)) {
        setup.brickMask[b] |= 1u << i;
        needed[scene.layers[i].field][b] = 1;
      }
  }

  tbb::task_arena& arena = impl_->arenaFor(settings.base.threads);
  auto& resident = impl_->resident;
  const bool opbr = settings.method == Method::Opbr;
  FrameStats stats;
  double radius = 0.0;
  if (opbr) {
    resident.reset(); // the method's data only: the voxels go while particles are drawn
    radius = settings.particles.radius > 0.0 ? settings.particles.radius
                                             : defaultParticleRadius(request.camera, settings.base.width, settings.base.height, info.grid);
    impl_->particles.prepare(request, occupancy, radius, settings.ensembles, arena.max_concurrency(), stats);
  } else {
    impl_->particles.release();
    if (!resident || !resident->matches(&source, scene.step)) {
      resident.reset(); // free the old copies before charging new ones
      resident.emplace(impl_->account, &source, scene.step);
    }
    arena.execute([&] { resident->update(bricks, needed); });
  }

  for (std::size_t i = 0; i < layerCount; ++i) {
    setup.tfs.emplace_back(scene.layers[i].tf);
    const std::optional<double>& missing = info.fields[scene.layers[i].field].missingValue;
    setup.missingValues.push_back(missing ? std::optional<float>(static_cast<float>(*missing)) : std::nullopt);
  }
  setup.layerBlocks.assign(brickCount * layerCount, nullptr);
  for (std::size_t b = 0; b < brickCount; ++b)
    for (std::size_t i = 0; i < layerCount; ++i)
      if (!opbr && ((setup.brickMask[b] >> i) & 1u))
        setup.layerBlocks[b * layerCount + i] = resident->block(scene.layers[i].field, static_cast<std::int64_t>(b));
  // Skip cells: empty where every layer's TF is zero on the cell's voxel range.
  setup.cellSize = cpu::skipCellSize(grid.brickSize);
  setup.cellsPerBrick = grid.brickSize / setup.cellSize;
  setup.cellOccupied.assign(brickCount, {});
  if (!opbr && setup.cellsPerBrick > 1 && settings.base.skipEmptyBricks) {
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
        const TransferFunction& tf = scene.layers[i].tf;
        for (std::size_t c = 0; c < cells; ++c)
          if (!occupied[c] && tf.maxAlpha(block->cellLow[c], block->cellHigh[c]) > 0.0) occupied[c] = 1;
      }
      if (known) setup.cellOccupied[b] = std::move(occupied);
    }
  }
  setup.dims = info.grid.dims;
  setup.brickCounts = grid.counts();
  setup.brickSize = grid.brickSize;
  setup.indexFromWorld = glm::inverse(info.grid.worldFromIndex());
  // f_world(x) = f_index(M^-1 x) => grad_world = M^-T grad_index (M: the Jacobian).
  setup.gradientToWorld = glm::mat3(glm::transpose(glm::dmat3(setup.indexFromWorld)));
  setup.boxLow = info.grid.indexBoxMin();
  setup.boxHigh = info.grid.indexBoxMax();
  setup.dt = referenceStepLength(info.grid, settings.base.stepFraction);
  setup.termination = static_cast<float>(std::min(settings.base.terminationTransmittance, cpu::kMaxTerminationTransmittance));
  const Shading& sh = settings.base.shading;
  setup.shading = sh.enabled;
  setup.ambient = static_cast<float>(sh.ambient);
  setup.diffuse = static_cast<float>(sh.diffuse);
  setup.specular = static_cast<float>(sh.specular);
  setup.shininess = static_cast<float>(sh.shininess);
  setup.meshes = meshScene && !meshScene->empty() ? &*meshScene : nullptr;
  setup.simd = impl_->simd;

  if (opbr) {
    std::int64_t fragments = 0;
    Image image;
    arena.execute([&] { image = cpu::projectParticles(setup, impl_->particles.sets(), radius, &fragments); });
    if (statsOut) {
      stats.backend = Backend::Cpu;
      stats.method = Method::Opbr;
      stats.ensembles = settings.ensembles;
      stats.skippedBricks = grid.count() - occupancy.occupiedCount();
      stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
      *statsOut = stats;
    }
    return image;
  }

  Image image(settings.base.width, settings.base.height);
  const int tilesX = (image.width + kTileSide - 1) / kTileSide, tilesY = (image.height + kTileSide - 1) / kTileSide;
  std::atomic<std::int64_t> samples{0}, skipped{0};
  arena.execute([&] {
    tbb::parallel_for(tbb::blocked_range<int>(0, tilesX * tilesY, 1), [&](const tbb::blocked_range<int>& range) {
      cpu::TileCounters counters;
      for (int t = range.begin(); t < range.end(); ++t) {
        const int tx = t % tilesX, ty = t / tilesX;
        cpu::renderTile(setup, tx * kTileSide, std::min(image.width, (tx + 1) * kTileSide), ty * kTileSide,
                        std::min(image.height, (ty + 1) * kTileSide), image, counters);
      }
      samples += counters.samples;
      skipped += counters.skipped;
    });
  });

  if (statsOut) {
    stats.backend = Backend::Cpu;
    stats.method = settings.method;
    stats.ensembles = settings.ensembles;
    stats.residentBricks = resident->residentBlocks();
    stats.brickBytes = resident->bytes();
    stats.skippedBricks = settings.base.skipEmptyBricks ? grid.count() - occupancy.occupiedCount() : 0;
    stats.samples = samples;
    stats.skippedSamples = skipped;
    stats.seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count();
    *statsOut = stats;
  }
  return image;
}

} // namespace apbr::renderer
