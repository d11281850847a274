// The CPU back end of the adaptive controller (cpu/progressive_cpu_backend.hpp) and AdaptiveRenderer
// on it: ensembles accumulated over several frames are the ensembles of one call (the RNG keys of
// CpuRenderer), a frame cut into slices with a hand-over between them is the uncut frame bit for
// bit, every byte held is charged and released, uploads are bounded per frame, and the
// controller's images match the reference (expected: 100 dB; stochastic: within the Bernoulli
// variance of the estimator) and CpuRenderer's (O-PBR, I-PBR stochastic with meshes).
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/cpu_renderer.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/residency_estimate.hpp"
#include "cpu/frame_steps.hpp"
#include "cpu/progressive_cpu_backend.hpp"
#include "volume_scenes.hpp"

#include <algorithm>
#include <atomic>
#include <bit>
#include <cmath>
#include <functional>
#include <gtest/gtest.h>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

namespace apbr::renderer {
namespace {

using namespace test_scenes;

constexpr int kSize = 40;
constexpr std::uint32_t kSeed = 4321;

/// Float rounding of a sum of 8 terms in [0, 1] taken in another order (two partial sums of 4
/// scaled back from their means): a few units of 2^-24 of the sum, well below 1e-6.
constexpr double kRounding = 1e-6;

FrameSettings settingsFor(Method method, IpbrEstimator estimator, int ensembles) {
  FrameSettings s;
  s.base.width = s.base.height = kSize;
  s.base.threads = 2;
  s.method = method;
  s.estimator = estimator;
  s.ensembles = ensembles;
  s.seed = kSeed;
  s.frame = 3;
  s.particles.radius = 0.9;
  return s;
}

std::vector<std::int64_t> occupiedBricks(const BrickOccupancy& occupancy) {
  std::vector<std::int64_t> bricks;
  for (std::int64_t b = 0; b < occupancy.grid().count(); ++b)
    if (occupancy.occupied(occupancy.grid().fromLinear(b))) bricks.push_back(b);
  return bricks;
}

double maxDifference(const Image& a, const Image& b) {
  EXPECT_EQ(a.rgba.size(), b.rgba.size());
  double most = 0.0;
  for (std::size_t i = 0; i < std::min(a.rgba.size(), b.rgba.size()); ++i)
    most = std::max(most, std::abs(double(a.rgba[i]) - double(b.rgba[i])));
  return most;
}

/// The batch of ensembles [first, first + count) of `method` over the scene's step 0.
EnsembleBatch batchOf(const TwoFieldScene& scene, Method method, const FrameSettings& settings, int first, int count) {
  return EnsembleBatch{.method = method,
                       .camera = scene.camera,
                       .grid = scene.volume.grid(),
                       .layers = scene.layers,
                       .step = 0,
                       .settings = settings,
                       .first = first,
                       .count = count,
                       .restart = first == 0};
}

/// Makes `method`'s data resident on `backend` for step 0 of the scene (every occupied brick, or
/// `sets` particle sets) and gives it the meshes. `occupancy` (the scene's at step 0) must outlive
/// the batches, and so must `stats`: the back end makes set e from it when ensemble e is first
/// drawn, and counts it there.
void prepareMethod(cpu::ProgressiveCpuBackend& backend, TwoFieldScene& scene, const BrickOccupancy& occupancy,
                   FrameStats& stats, const std::vector<TriangleMesh>& meshes, Method method,
                   const FrameSettings& settings, int sets) {
  if (method == Method::Ipbr)
    EXPECT_EQ(
        backend.prepareBricks(*scene.volume.cache, 0, scene.layers, occupancy, occupiedBricks(occupancy), -1, stats),
        0);
  else
    backend.prepareParticles(*scene.volume.cache, 0, scene.layers, occupancy, settings.particles,
                             settings.particles.radius, sets, kSeed, stats);
  backend.setMeshes(meshes);
}

/// Accumulates the batches [first, first + count) of `method` on a fresh back end and resolves.
Image accumulateBatches(TwoFieldScene& scene, const std::vector<TriangleMesh>& meshes, Method method,
                        IpbrEstimator estimator, const std::vector<std::pair<int, int>>& batches, int sets) {
  GpuMemoryAccount account("progressive", std::int64_t{256} << 20);
  cpu::ProgressiveCpuBackend backend(account, 2);
  const FrameSettings settings = settingsFor(method, estimator, sets);
  const BrickOccupancy occupancy(*scene.volume.data, 0, scene.layers);
  FrameStats stats;
  prepareMethod(backend, scene, occupancy, stats, meshes, method, settings, sets);
  for (const auto& [first, count] : batches)
    backend.accumulate(batchOf(scene, method, settings, first, count));
  EXPECT_EQ(backend.accumulatedEnsembles(), batches.back().first + batches.back().second);
  return backend.resolve();
}

Image cpuRendererImage(TwoFieldScene& scene, const std::vector<TriangleMesh>& meshes, Method method,
                       IpbrEstimator estimator, int ensembles) {
  GpuMemoryAccount account("cpu renderer", std::int64_t{256} << 20);
  CpuRenderer renderer(account, 2);
  FrameRequest r;
  r.scene.bricks = scene.volume.cache.get();
  r.scene.layers = scene.layers;
  r.scene.meshes = meshes;
  r.camera = scene.camera;
  r.settings = settingsFor(method, estimator, ensembles);
  return renderer.render(r);
}

TEST(ProgressiveCpuBackend, IpbrEnsemblesSplitAcrossFramesEqualOneBatchAndCpuRenderer) {
  TwoFieldScene scene;
  const std::vector<TriangleMesh> meshes{halfPlane(0.5f)}; // its stochastic transparency is keyed too
  const Image split = accumulateBatches(scene, meshes, Method::Ipbr, IpbrEstimator::Stochastic, {{0, 4}, {4, 4}}, 8);
  const Image whole = accumulateBatches(scene, meshes, Method::Ipbr, IpbrEstimator::Stochastic, {{0, 8}}, 8);
  const Image reference = cpuRendererImage(scene, meshes, Method::Ipbr, IpbrEstimator::Stochastic, 8);
  EXPECT_LE(maxDifference(split, whole), kRounding);
  EXPECT_LE(maxDifference(whole, reference), kRounding);
  // Ensembles 4..7 alone are other draws than 0..3: the split really continued the keys.
  const Image first = accumulateBatches(scene, meshes, Method::Ipbr, IpbrEstimator::Stochastic, {{0, 4}}, 8);
  EXPECT_GT(maxDifference(first, whole), 0.05);
}

TEST(ProgressiveCpuBackend, OpbrSetsSplitAcrossFramesEqualOneBatchAndCpuRenderer) {
  TwoFieldScene scene;
  const std::vector<TriangleMesh> meshes{halfPlane(0.5f)};
  const Image split = accumulateBatches(scene, meshes, Method::Opbr, IpbrEstimator::Stochastic, {{0, 4}, {4, 4}}, 8);
  const Image whole = accumulateBatches(scene, meshes, Method::Opbr, IpbrEstimator::Stochastic, {{0, 8}}, 8);
  const Image reference = cpuRendererImage(scene, meshes, Method::Opbr, IpbrEstimator::Stochastic, 8);
  EXPECT_LE(maxDifference(split, whole), kRounding);
  EXPECT_LE(maxDifference(whole, reference), kRounding);
}

/// S_D with the CPU back end's layout is what its bricks are charged, for every stored type and
/// for fields with a missing value (the GL layout counts int16 and masked fields at 4 bytes a
/// voxel, which the CPU back end does not spend).
TEST(ProgressiveCpuBackend, SdIsWhatTheBricksAreChargedForEveryStoredType) {
  struct Case {
    ScalarType type;
    std::optional<double> missing;
    const char* name;
  };
  for (const Case c : {Case{ScalarType::UInt8, {}, "uint8"}, Case{ScalarType::UInt16, {}, "uint16"},
                       Case{ScalarType::Int16, {}, "int16"}, Case{ScalarType::Float32, {}, "float32"},
                       Case{ScalarType::UInt8, 0.0, "uint8 with missing 0"},
                       Case{ScalarType::Int16, 0.0, "int16 with missing 0"}}) {
    const Volume volume({48, 44, 40}, {1.0, 1.0, 1.0}, 8, {{c.type, ring, c.missing}});
    const std::vector<FieldLayer> layers{{0, ringTf()}};
    GpuMemoryAccount account("sd", std::int64_t{64} << 20);
    cpu::ProgressiveCpuBackend backend(account, 2);
    const BrickOccupancy occupancy(*volume.data, 0, layers);
    const FrustumQuery frustum(volume.framingCamera(), kSize, kSize, volume.grid());
    const ResidencyEstimate estimate =
        estimateResidency(volume.data->info(), layers, occupancy, frustum, account, -1, backend.brickLayout());
    const std::vector<std::uint8_t> inside = frustum.intersectingBricks(occupancy.grid());
    std::vector<std::int64_t> visible;
    for (std::int64_t b = 0; b < occupancy.grid().count(); ++b)
      if (inside[static_cast<std::size_t>(b)] && occupancy.occupied(occupancy.grid().fromLinear(b))) visible.push_back(b);
    ASSERT_GT(visible.size(), 0u) << c.name;
    ASSERT_EQ(static_cast<std::int64_t>(visible.size()), estimate.visibleBricks) << c.name;
    FrameStats stats;
    ASSERT_EQ(backend.prepareBricks(*volume.cache, 0, layers, occupancy, visible, -1, stats), 0) << c.name;
    EXPECT_EQ(backend.brickBytes(), estimate.dataBytes) << c.name;
    EXPECT_EQ(account.used(GpuMemoryUse::Bricks), estimate.dataBytes) << c.name;
    const ResidencyEstimate gl = estimateResidency(volume.data->info(), layers, occupancy, frustum, account);
    if (c.type == ScalarType::Int16 || c.missing) {
      EXPECT_GT(gl.dataBytes, estimate.dataBytes) << c.name;
    }
    backend.releaseBricks();
    EXPECT_EQ(account.used(GpuMemoryUse::Bricks), 0) << c.name;
  }
}

TEST(ProgressiveCpuBackend, EveryByteHeldIsChargedAndReleased) {
  TwoFieldScene scene;
  GpuMemoryAccount account("progressive", std::int64_t{256} << 20);
  {
    cpu::ProgressiveCpuBackend backend(account, 2);
    EXPECT_EQ(backend.deviceFreeBytes(), -1);
    EXPECT_EQ(backend.automaticGenerator(), ParticleGenerator::Cpu);
    const BrickOccupancy occupancy(*scene.volume.data, 0, scene.layers);
    const auto visible = occupiedBricks(occupancy);
    FrameStats stats;
    ASSERT_EQ(backend.prepareBricks(*scene.volume.cache, 0, scene.layers, occupancy, visible, -1, stats), 0);
    EXPECT_GT(backend.brickBytes(), 0);
    EXPECT_EQ(account.used(GpuMemoryUse::Bricks), backend.brickBytes());
    const FrameSettings settings = settingsFor(Method::Opbr, IpbrEstimator::Stochastic, 4);
    backend.prepareParticles(*scene.volume.cache, 0, scene.layers, occupancy, settings.particles,
                             settings.particles.radius, 4, kSeed, stats);
    const std::int64_t firstSet = stats.particles; // set 0 only, until the others are drawn
    EXPECT_EQ(account.used(GpuMemoryUse::Particles), firstSet * std::int64_t(sizeof(Particle)));
    EXPECT_GT(firstSet, 0);
    backend.setMeshes({halfPlane(0.5f)});
    EXPECT_GT(account.used(GpuMemoryUse::Meshes), 0);
    backend.accumulate(batchOf(scene, Method::Opbr, settings, 0, 4));
    EXPECT_EQ(account.used(GpuMemoryUse::RenderTargets), std::int64_t{kSize} * kSize * 5 * 4);
    EXPECT_GT(stats.particles, firstSet) << "sets 1..3 made when drawn";
    EXPECT_EQ(account.used(GpuMemoryUse::Particles), stats.particles * std::int64_t(sizeof(Particle))) << "and charged";
    backend.releaseBricks();
    backend.releaseParticles();
    EXPECT_EQ(account.used(GpuMemoryUse::Bricks), 0);
    EXPECT_EQ(account.used(GpuMemoryUse::Particles), 0);
    EXPECT_GT(account.used(), 0); // the meshes and the accumulation until the back end goes
  }
  EXPECT_EQ(account.used(), 0);
}

TEST(ProgressiveCpuBackend, UploadsAreBoundedPerFrameAndARefusedBudgetHoldsNothing) {
  TwoFieldScene scene;
  const BrickOccupancy occupancy(*scene.volume.data, 0, scene.layers);
  const auto visible = occupiedBricks(occupancy);
  {
    GpuMemoryAccount account("progressive", std::int64_t{256} << 20);
    cpu::ProgressiveCpuBackend backend(account, 2);
    FrameStats stats;
    std::int64_t missing = backend.prepareBricks(*scene.volume.cache, 0, scene.layers, occupancy, visible, 5, stats);
    const std::int64_t slots = missing + 5;
    EXPECT_GT(missing, 0);
    EXPECT_EQ(backend.residentBricks(), 5);
    int frames = 1;
    while (missing > 0) {
      const std::int64_t before = missing;
      missing = backend.prepareBricks(*scene.volume.cache, 0, scene.layers, occupancy, visible, 5, stats);
      EXPECT_EQ(missing, std::max<std::int64_t>(0, before - 5));
      ASSERT_LT(++frames, 1000);
    }
    EXPECT_EQ(backend.residentBricks(), slots);
    EXPECT_EQ(backend.uploadedBricks(), slots) << "a resident block is kept, not built again";
  }
  GpuMemoryAccount small("small", 4096);
  cpu::ProgressiveCpuBackend backend(small, 2);
  FrameStats stats;
  EXPECT_THROW(backend.prepareBricks(*scene.volume.cache, 0, scene.layers, occupancy, visible, -1, stats),
               GpuBudgetExceeded);
  EXPECT_EQ(small.used(), 0);
  EXPECT_EQ(backend.brickBytes(), 0);
}

/// Lr sets that fit the budget together but leave no room for their projection's scratch (the
/// seed-size zoom: about 800 MiB of sets in a 1 GiB session, then a few hundred KiB of fragment
/// bins refused) are projected one at a time instead of refusing the frame: the same image.
TEST(ProgressiveCpuBackend, SetsThatLeaveNoRoomForTheirProjectionAreProjectedOneAtATime) {
  TwoFieldScene scene;
  const BrickOccupancy occupancy(*scene.volume.data, 0, scene.layers);
  const FrameSettings settings = settingsFor(Method::Opbr, IpbrEstimator::Stochastic, 4);
  const EnsembleBatch batch = batchOf(scene, Method::Opbr, settings, 0, 4);
  // What the four sets and their projection need, measured in a large budget.
  std::int64_t held = 0, scratch = 0, oneSet = 0;
  Image together;
  {
    GpuMemoryAccount account("large", std::int64_t{256} << 20);
    cpu::ProgressiveCpuBackend backend(account, 2);
    FrameStats stats;
    backend.prepareParticles(*scene.volume.cache, 0, scene.layers, occupancy, settings.particles,
                             settings.particles.radius, 4, kSeed, stats);
    oneSet = account.used(GpuMemoryUse::Particles);
    backend.setMeshes({});
    backend.accumulate(batch);
    together = backend.resolve();
    held = account.used();
    scratch = account.peak() - held;
    ASSERT_GT(account.used(GpuMemoryUse::Particles), 2 * oneSet) << "four sets held together";
    ASSERT_GT(scratch, 0) << "the projection charged its scratch";
  }
  // A budget that holds the four sets but not their projection's scratch beside them.
  GpuMemoryAccount account("tight", held + scratch - 1);
  cpu::ProgressiveCpuBackend backend(account, 2);
  FrameStats stats;
  backend.prepareParticles(*scene.volume.cache, 0, scene.layers, occupancy, settings.particles,
                           settings.particles.radius, 4, kSeed, stats);
  backend.setMeshes({});
  ASSERT_NO_THROW(backend.accumulate(batch));
  EXPECT_EQ(backend.accumulatedEnsembles(), 4);
  EXPECT_LE(maxDifference(backend.resolve(), together), kRounding);
  EXPECT_LE(account.peak(), account.limit());
  EXPECT_LT(account.used(GpuMemoryUse::Particles), 2 * oneSet) << "one set held at a time";
  // And the next frame too: the sets are made and projected one at a time from then on.
  ASSERT_NO_THROW(backend.accumulate(batch));
  EXPECT_LE(maxDifference(backend.resolve(), together), kRounding);
}

// --- Slices: the frame cut where it may hand the thread pool over ------------------------------

/// The batch of ensembles [0, count) of `method` on a fresh back end whose I-PBR strips have the
/// deadline `sliceSeconds`, with `betweenSlices` (null: none) at the slice boundaries.
Image slicedBatch(TwoFieldScene& scene, const std::vector<TriangleMesh>& meshes, Method method, int count,
                  double sliceSeconds, const std::function<void()>* betweenSlices) {
  GpuMemoryAccount account("sliced", std::int64_t{256} << 20);
  cpu::ProgressiveCpuBackend backend(account, 2, sliceSeconds);
  const FrameSettings settings = settingsFor(method, IpbrEstimator::Stochastic, count);
  const BrickOccupancy occupancy(*scene.volume.data, 0, scene.layers);
  FrameStats stats;
  prepareMethod(backend, scene, occupancy, stats, meshes, method, settings, count);
  EnsembleBatch batch = batchOf(scene, method, settings, 0, count);
  batch.betweenSlices = betweenSlices;
  backend.accumulate(batch);
  return backend.resolve();
}

/// The floats whose bits differ (rgba and depth).
std::size_t differingBits(const Image& a, const Image& b) {
  EXPECT_EQ(a.rgba.size(), b.rgba.size());
  EXPECT_EQ(a.depth.size(), b.depth.size());
  std::size_t count = 0;
  for (std::size_t i = 0; i < std::min(a.rgba.size(), b.rgba.size()); ++i)
    count += std::bit_cast<std::uint32_t>(a.rgba[i]) != std::bit_cast<std::uint32_t>(b.rgba[i]) ? 1 : 0;
  for (std::size_t i = 0; i < std::min(a.depth.size(), b.depth.size()); ++i)
    count += std::bit_cast<std::uint32_t>(a.depth[i]) != std::bit_cast<std::uint32_t>(b.depth[i]) ? 1 : 0;
  return count;
}

/// I-PBR cut into strips of tile rows (a deadline so short that each strip is one tile row),
/// with another session's frame rendered on the pool at every boundary (the hand-over), is the
/// uncut frame bit for bit: the rays are keyed per pixel and the tiles do not depend on the
/// strips. The stochastic estimator with a mesh, so that every draw of the RNG counts.
TEST(ProgressiveCpuBackend, IpbrStripsWithAHandOverBetweenThemAreTheUncutImageBitForBit) {
  TwoFieldScene scene, other;
  const std::vector<TriangleMesh> meshes{halfPlane(0.5f)};
  const Image uncut = slicedBatch(scene, meshes, Method::Ipbr, 4, 0.0, nullptr);
  int boundaries = 0;
  Image otherImage;
  const std::function<void()> handOver = [&] {
    ++boundaries;
    otherImage = slicedBatch(other, {}, Method::Opbr, 2, 0.0, nullptr);
  };
  const Image cut = slicedBatch(scene, meshes, Method::Ipbr, 4, 1e-9, &handOver);
  EXPECT_EQ(boundaries, (kSize + cpu::kRayTileSide - 1) / cpu::kRayTileSide - 1) << "a boundary between tile rows";
  EXPECT_EQ(otherImage.width, kSize) << "the other frame rendered at the hand-over";
  EXPECT_EQ(differingBits(cut, uncut), 0u);
  // Without a boundary to hand over at, a deadline does not cut the frame: the same image.
  EXPECT_EQ(differingBits(slicedBatch(scene, meshes, Method::Ipbr, 4, 1e-9, nullptr), uncut), 0u);
}

/// O-PBR's boundaries: before each particle set made for the batch (set 0 is made by
/// prepareParticles) and before their projection; with another frame rendered at each, the same
/// image bit for bit.
TEST(ProgressiveCpuBackend, OpbrBoundariesBetweenSetsAndProjectionLeaveTheImageBitForBit) {
  TwoFieldScene scene, other;
  const std::vector<TriangleMesh> meshes{halfPlane(0.5f)};
  const Image uncut = slicedBatch(scene, meshes, Method::Opbr, 4, 0.0, nullptr);
  int boundaries = 0;
  const std::function<void()> handOver = [&] {
    ++boundaries;
    (void)slicedBatch(other, {}, Method::Ipbr, 1, 0.0, nullptr);
  };
  const Image cut = slicedBatch(scene, meshes, Method::Opbr, 4, 0.05, &handOver);
  EXPECT_EQ(boundaries, 3 + 1) << "sets 1..3, then the projection";
  EXPECT_EQ(differingBits(cut, uncut), 0u);
}

// --- AdaptiveRenderer on the CPU back end ---------------------------------------------------------

AdaptiveRendererSettings controllerSettings(int target) {
  AdaptiveRendererSettings s;
  s.policy.minDwellSeconds = 0.0;
  s.refinement.movingEnsembles = 1;
  s.refinement.stillEnsemblesPerFrame = 4;
  s.refinement.targetEnsembles = target;
  s.refinement.maxEnsembles = 64;
  return s;
}

AdaptiveFrameRequest controllerRequest(const TwoFieldScene& scene, ModeRequest mode, IpbrEstimator estimator,
                                       bool shading) {
  AdaptiveFrameRequest r;
  r.camera = scene.camera;
  r.layers = scene.layers;
  r.mode = mode;
  r.render = settingsFor(mode == ModeRequest::Opbr ? Method::Opbr : Method::Ipbr, estimator, 8);
  r.render.base.shading.enabled = shading;
  return r;
}

/// Frames of one still view until `method` reaches the refinement's target (a forced I-PBR view
/// shows O-PBR frames while its bricks are built, uploadsPerFrame a frame).
Image refine(AdaptiveRenderer& renderer, const AdaptiveFrameRequest& r, Method method, AdaptiveFrameStats& stats,
             double start = 0.0) {
  Image image;
  for (int frame = 0; frame < 64; ++frame) {
    image = renderer.frame(r, start + 0.1 * frame, &stats);
    EXPECT_EQ(stats.backend, Backend::Cpu);
    EXPECT_TRUE(stats.fallback.empty()) << stats.fallback;
    if (stats.refined && stats.method == method) break;
  }
  EXPECT_TRUE(stats.refined);
  EXPECT_EQ(stats.method, method);
  return image;
}

TEST(AdaptiveRendererOnCpu, IpbrExpectedMatchesTheReferenceTo100Db) {
  TwoFieldScene scene;
  GpuMemoryAccount account("adaptive", std::int64_t{256} << 20);
  AdaptiveRenderer renderer(CpuBackendOptions{2}, account, *scene.volume.cache, controllerSettings(8));
  const AdaptiveFrameRequest r = controllerRequest(scene, ModeRequest::Ipbr, IpbrEstimator::Expected, true);
  AdaptiveFrameStats stats;
  const Image image = refine(renderer, r, Method::Ipbr, stats);
  EXPECT_EQ(stats.deviceFreeBytes, -1);
  EXPECT_GT(stats.brickBytes, 0);
  EXPECT_LE(stats.used, stats.budget);
  const Image reference = renderReference(*scene.volume.cache, 0, scene.layers, {}, r.camera, r.render.base);
  const ImageDifference d = compareImages(image, reference);
  std::cout << "  I-PBR expected through the controller: PSNR " << d.psnr << " dB\n";
  EXPECT_GE(d.psnr, 100.0);
}

TEST(AdaptiveRendererOnCpu, IpbrStochasticIsWithinTheBernoulliVarianceOfTheReference) {
  // As CpuStochastic's test: each ensemble's alpha is Bernoulli with the reference's alpha A, so
  // Z = sum (mean - A)^2 / (A (1 - A) / N) has expectation M (pixels) and variance
  // sum ((1 + 3 (N - 2) p q) / (N p q) - 1); here the N ensembles come over several frames.
  TwoFieldScene scene;
  GpuMemoryAccount account("adaptive", std::int64_t{256} << 20);
  const int n = 16;
  AdaptiveRenderer renderer(CpuBackendOptions{2}, account, *scene.volume.cache, controllerSettings(n));
  const AdaptiveFrameRequest r = controllerRequest(scene, ModeRequest::Ipbr, IpbrEstimator::Stochastic, false);
  AdaptiveFrameStats stats;
  const Image mean = refine(renderer, r, Method::Ipbr, stats);
  ASSERT_EQ(stats.ensembles, n);
  const Image reference = renderReference(*scene.volume.cache, 0, scene.layers, {}, r.camera, r.render.base);
  double z = 0.0, expectation = 0.0, variance = 0.0;
  for (std::size_t p = 0; p < reference.pixelCount(); ++p) {
    const double a = reference.rgba[4 * p + 3];
    if (!(a > 0.02 && a < 0.98)) continue; // the variance formula's tails are heavy near 0 and 1
    const double pq = a * (1.0 - a), d = mean.rgba[4 * p + 3] - a;
    z += d * d / (pq / n);
    expectation += 1.0;
    variance += (1.0 + 3.0 * (n - 2) * pq) / (n * pq) - 1.0;
  }
  std::cout << "  alpha: Z " << z << " for " << expectation << " pixels (s.d. " << std::sqrt(variance) << ")\n";
  ASSERT_GT(expectation, 100.0);
  EXPECT_LT(std::abs(z - expectation), 5.0 * std::sqrt(variance));
}

TEST(AdaptiveRendererOnCpu, OpbrOverFramesIsCpuRenderersImageOfTheSameSets) {
  TwoFieldScene scene;
  GpuMemoryAccount account("adaptive", std::int64_t{256} << 20);
  AdaptiveRenderer renderer(CpuBackendOptions{2}, account, *scene.volume.cache, controllerSettings(8));
  const AdaptiveFrameRequest r = controllerRequest(scene, ModeRequest::Opbr, IpbrEstimator::Stochastic, true);
  AdaptiveFrameStats stats;
  const Image image = refine(renderer, r, Method::Opbr, stats);
  ASSERT_EQ(stats.ensembles, 8);
  EXPECT_GT(stats.particleBytes, 0);
  EXPECT_LE(maxDifference(image, cpuRendererImage(scene, {}, Method::Opbr, IpbrEstimator::Stochastic, 8)), kRounding);
}

/// Sets that do not fit with their projection are coarsened (each doubling of the radius a
/// quarter of the particles) instead of refusing the frame. A view asking for another radius
/// of the same level then starts at the radius the measured density predicts will fit: no set
/// is generated only to be refused (each such try costs a whole generation).
TEST(AdaptiveRendererOnCpu, OpbrSetsCoarsenedToFitAndTheNextRadiusSkipsWhatCannotFit) {
  TwoFieldScene scene;
  AdaptiveFrameRequest r = controllerRequest(scene, ModeRequest::Opbr, IpbrEstimator::Stochastic, false);
  r.render.ensembles = 1;
  const double radius = 0.15;
  r.render.particles.radius = radius;
  std::int64_t particles = 0; // of the set at `radius`, both layers
  {
    GpuMemoryAccount account("large", std::int64_t{256} << 20);
    AdaptiveRenderer renderer(CpuBackendOptions{2}, account, *scene.volume.cache, controllerSettings(1));
    AdaptiveFrameStats stats;
    (void)renderer.frame(r, 0.0, &stats);
    ASSERT_TRUE(stats.fallback.empty()) << stats.fallback;
    particles = stats.particles;
    ASSERT_GT(particles, 1000);
  }
  // Room for the image (72 bytes a pixel: the accumulation and the projection's per-pixel
  // buffers, bridge/image_budget.hpp) and half the set at the radius asked, at 48 bytes a
  // particle (its 16 and about 32 of fragments): the set at twice the radius (a quarter of the
  // particles) fits, the one asked for does not.
  GpuMemoryAccount account("tight", std::int64_t{kSize} * kSize * 72 + 24 * particles);
  AdaptiveRenderer renderer(CpuBackendOptions{2}, account, *scene.volume.cache, controllerSettings(1));
  AdaptiveFrameStats stats;
  (void)renderer.frame(r, 0.0, &stats);
  ASSERT_FALSE(stats.refused) << stats.fallback;
  EXPECT_NE(stats.fallback.find("coarsened"), std::string::npos) << stats.fallback;
  EXPECT_LT(stats.particles, particles / 2);
  EXPECT_LE(account.peak(), account.limit());
  const std::int64_t triedFirst = stats.particleCacheMisses; // the refused set's two layers and the kept one's
  EXPECT_GE(triedFirst, 4);

  // Another radius at the same level (a zoom): one set made, the coarsened one.
  r.render.particles.radius = radius * 1.05;
  (void)renderer.frame(r, 0.1, &stats);
  ASSERT_FALSE(stats.refused) << stats.fallback;
  EXPECT_NE(stats.fallback.find("coarsened"), std::string::npos) << stats.fallback;
  EXPECT_EQ(stats.particleCacheMisses - triedFirst, std::int64_t(scene.layers.size()))
      << "one set of each layer generated, at the radius that fits";
  EXPECT_LE(account.peak(), account.limit());
}

/// A set that passed its charge but whose projection is still refused (here: the first frame,
/// before the back end knows the image size its per-pixel buffers need) is drawn again in the
/// same frame with coarser particles, not refused.
TEST(AdaptiveRendererOnCpu, AFrameWhoseOpbrProjectionIsRefusedIsDrawnAgainWithCoarserParticles) {
  TwoFieldScene scene;
  AdaptiveFrameRequest r = controllerRequest(scene, ModeRequest::Opbr, IpbrEstimator::Stochastic, false);
  r.render.ensembles = 1;
  r.render.particles.radius = 0.15;
  r.render.base.width = r.render.base.height = 96; // per-pixel buffers larger than the fragments
  // What the frame needs at the radius asked, in a budget without room for the projection's
  // colour tables (a speed-up it leaves out where they do not fit, 768 KiB a layer): its peak.
  std::int64_t needed = 0, particles = 0;
  {
    GpuMemoryAccount account("measure", std::int64_t{1} << 20);
    AdaptiveRenderer renderer(CpuBackendOptions{2}, account, *scene.volume.cache, controllerSettings(1));
    AdaptiveFrameStats stats;
    (void)renderer.frame(r, 0.0, &stats);
    ASSERT_FALSE(stats.refused) << stats.fallback;
    ASSERT_EQ(stats.fallback.find("coarsened"), std::string::npos) << stats.fallback;
    needed = account.peak();
    particles = stats.particles;
  }
  // A byte less: the set passes its charge (the back end does not know the image size before
  // its first frame), its projection does not.
  GpuMemoryAccount account("tight", needed - 1);
  AdaptiveRenderer renderer(CpuBackendOptions{2}, account, *scene.volume.cache, controllerSettings(1));
  AdaptiveFrameStats stats;
  const Image image = renderer.frame(r, 0.0, &stats);
  ASSERT_FALSE(stats.refused) << stats.fallback;
  EXPECT_NE(stats.fallback.find("projection refused"), std::string::npos) << stats.fallback;
  EXPECT_LT(stats.particles, particles / 2);
  EXPECT_EQ(image.width, 96);
  EXPECT_LE(account.peak(), account.limit());
}

/// A predicate that says "cancelled" from its `after`-th call on (0: at once), counting calls
/// from any of the back end's threads.
struct CancelAfter {
  explicit CancelAfter(int from) : calls(std::make_shared<std::atomic<int>>(0)), after(from) {}
  std::function<bool()> predicate() const {
    return [counter = calls, from = after] { return counter->fetch_add(1) >= from; };
  }
  std::shared_ptr<std::atomic<int>> calls;
  int after;
};

class AdaptiveRendererCancelOnCpu : public ::testing::TestWithParam<ModeRequest> {};

TEST_P(AdaptiveRendererCancelOnCpu, ACancelledFrameReturnsNoImageAndTheNextFrameRestartsTheAccumulation) {
  TwoFieldScene scene;
  GpuMemoryAccount account("adaptive", std::int64_t{256} << 20);
  AdaptiveRenderer renderer(CpuBackendOptions{2}, account, *scene.volume.cache, controllerSettings(8));
  AdaptiveFrameRequest r = controllerRequest(scene, GetParam(), IpbrEstimator::Stochastic, false);
  const Method method = GetParam() == ModeRequest::Opbr ? Method::Opbr : Method::Ipbr;
  AdaptiveFrameStats stats;
  refine(renderer, r, method, stats); // the bricks or sets resident, 8 ensembles accumulated
  // A new view (its accumulation restarts), cut short at its second slice.
  r.camera.eye += glm::dvec3(0.5, 0.0, 0.0);
  const CancelAfter cancel(1);
  r.cancelled = cancel.predicate();
  const Image cut = renderer.frame(r, 10.0, &stats);
  EXPECT_TRUE(stats.cancelled);
  EXPECT_EQ(cut.width, 0) << "a cancelled frame returns no image";
  EXPECT_TRUE(cut.rgba.empty());
  EXPECT_GE(cancel.calls->load(), 2) << "asked between slices, not only before the frame";
  EXPECT_LE(stats.used, stats.budget);
  // Without the cancellation the view refines to what a renderer that was never cut renders.
  r.cancelled = nullptr;
  const Image resumed = refine(renderer, r, method, stats, 20.0);
  EXPECT_FALSE(stats.cancelled);
  ASSERT_EQ(stats.ensembles, 8) << "the cut frame's ensembles are not counted";
  AdaptiveRenderer fresh(CpuBackendOptions{2}, account, *scene.volume.cache, controllerSettings(8));
  AdaptiveFrameStats freshStats;
  const Image expected = refine(fresh, r, method, freshStats);
  EXPECT_LE(maxDifference(resumed, expected), kRounding);
}

TEST_P(AdaptiveRendererCancelOnCpu, APredicateThatStaysFalseChangesNothing) {
  TwoFieldScene scene;
  GpuMemoryAccount account("adaptive", std::int64_t{256} << 20);
  AdaptiveRenderer asked(CpuBackendOptions{2}, account, *scene.volume.cache, controllerSettings(8));
  AdaptiveRenderer plain(CpuBackendOptions{2}, account, *scene.volume.cache, controllerSettings(8));
  AdaptiveFrameRequest r = controllerRequest(scene, GetParam(), IpbrEstimator::Stochastic, false);
  const Method method = GetParam() == ModeRequest::Opbr ? Method::Opbr : Method::Ipbr;
  AdaptiveFrameStats stats;
  const Image expected = refine(plain, r, method, stats);
  const CancelAfter never(1 << 30);
  r.cancelled = never.predicate();
  const Image image = refine(asked, r, method, stats);
  EXPECT_GT(never.calls->load(), 0);
  EXPECT_EQ(maxDifference(image, expected), 0.0);
}

INSTANTIATE_TEST_SUITE_P(Methods, AdaptiveRendererCancelOnCpu, ::testing::Values(ModeRequest::Ipbr, ModeRequest::Opbr),
                         [](const ::testing::TestParamInfo<ModeRequest>& param) {
                           return param.param == ModeRequest::Opbr ? std::string("Opbr") : std::string("Ipbr");
                         });

} // namespace
} // namespace apbr::renderer
