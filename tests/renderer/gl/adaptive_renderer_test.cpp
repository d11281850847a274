// AdaptiveRenderer (renderer/include/apbr/renderer/adaptive_renderer.hpp) on llvmpipe: the switch
// to I-PBR comes after the visible bricks are ready with O-PBR frames in between, the switch back
// is immediate, the budget holds on random paths, forced modes, an unchanged view costs nothing
// once refined, and a TF change restarts with new particles or bricks. Budgets are derived in
// each test from the scene's own S_D and the bytes O-PBR needs, so the thresholds are exact.
#include "adaptive_test_scene.hpp"
#include "require_gpu.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/image.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <functional>
#include <iostream>
#include <memory>
#include <random>
#include <string>
#include <thread>

namespace apbr::renderer {
namespace {

constexpr int kSize = 32;
constexpr double kMargin = 0.1;
const Camera kZoomedIn = AdaptiveScene::camera(30.0, 25.0);
const Camera kZoomedOut = AdaptiveScene::camera(150.0);

AdaptiveRendererSettings rendererSettings(std::int64_t uploadsPerFrame = 16) {
  AdaptiveRendererSettings s;
  s.policy.margin = kMargin;
  s.policy.minDwellSeconds = 0.0; // the tests' frames come 0.1 s apart; dwell is SwitchPolicy's own test
  s.refinement.movingEnsembles = 1;
  s.refinement.stillEnsemblesPerFrame = 4;
  s.refinement.targetEnsembles = 8;
  s.refinement.maxEnsembles = 64;
  s.uploadsPerFrame = uploadsPerFrame;
  return s;
}

/// What most tests set up: a context, the scene, an account of `budget` and a renderer on them.
struct RendererOnScene {
  explicit RendererOnScene(const std::string& name, std::int64_t budget = std::int64_t{64} << 20)
      : account(name, budget), renderer(context, account, *scene.cache, rendererSettings(1 << 20)) {}
  GpuContext context;
  AdaptiveScene scene;
  GpuMemoryAccount account;
  AdaptiveRenderer renderer;
};

AdaptiveFrameRequest request(const AdaptiveScene& scene, const Camera& camera, ModeRequest mode = ModeRequest::Auto) {
  AdaptiveFrameRequest r;
  r.camera = camera;
  r.layers = scene.layers;
  r.mode = mode;
  r.render.base.width = r.render.base.height = kSize;
  r.render.base.threads = 2;
  r.render.ensembles = 4;           // Lr
  r.render.particles.radius = 0.75; // fixed, so the sets are kept while the camera moves
  r.render.estimator = IpbrEstimator::Expected;
  return r;
}

std::int64_t dataBytes(const AdaptiveScene& scene, const Camera& camera) {
  GpuMemoryAccount unused("estimate", 1 << 30);
  const BrickOccupancy occupancy(*scene.data, 0, scene.layers);
  return estimateResidency(scene.data->info(), scene.layers, occupancy, FrustumQuery(camera, kSize, kSize, scene.data->info().grid),
                           unused)
      .dataBytes;
}

/// What O-PBR holds for the scene (particles and everything else), from one forced O-PBR frame.
struct OpbrFootprint {
  std::int64_t particles = 0;
  std::int64_t others = 0;
};
OpbrFootprint measureOpbr(GpuContext& context, AdaptiveScene& scene) {
  GpuMemoryAccount account("measure", std::int64_t{1} << 30);
  AdaptiveRenderer renderer(context, account, *scene.cache, rendererSettings());
  AdaptiveFrameStats stats;
  renderer.frame(request(scene, kZoomedOut, ModeRequest::Opbr), 0.0, &stats);
  return {stats.particleBytes, stats.used - stats.particleBytes};
}

/// A budget where the zoomed-in view fits I-PBR with the particles still resident and the
/// zoomed-out one does not fit at all.
std::int64_t switchingBudget(GpuContext& context, AdaptiveScene& scene) {
  const OpbrFootprint o = measureOpbr(context, scene);
  const std::int64_t in = dataBytes(scene, kZoomedIn), out = dataBytes(scene, kZoomedOut);
  const auto room = std::max<std::int64_t>(in + o.particles, static_cast<std::int64_t>(double(in) / (1.0 - kMargin))) * 11 / 10;
  EXPECT_LT(room, out) << "the scene must cross the threshold between the two views";
  std::cout << "  S_D zoomed in " << in << ", zoomed out " << out << "; particles " << o.particles << ", other "
            << o.others << "; budget " << o.others + room << "\n";
  return o.others + room;
}

void expectImage(const Image& image) {
  EXPECT_EQ(image.width, kSize);
  EXPECT_EQ(image.height, kSize);
}

TEST(AdaptiveRenderer, ZoomingInSwitchesToIpbrOnceTheBricksAreReadyWithOpbrFramesBetween) {
  REQUIRE_GPU();
  GpuContext context;
  AdaptiveScene scene;
  GpuMemoryAccount account("adaptive", switchingBudget(context, scene));
  AdaptiveRenderer renderer(context, account, *scene.cache, rendererSettings(8));
  double now = 0.0;
  AdaptiveFrameStats stats;
  expectImage(renderer.frame(request(scene, kZoomedOut), now, &stats));
  EXPECT_EQ(stats.method, GpuMethod::Opbr);
  EXPECT_FALSE(stats.preparing);

  int opbrFramesWhilePreparing = 0;
  std::int64_t lastMissing = -1;
  for (int frame = 0; frame < 100 && stats.method == GpuMethod::Opbr; ++frame) {
    now += 0.1;
    expectImage(renderer.frame(request(scene, kZoomedIn), now, &stats));
    EXPECT_LE(account.used(), account.limit());
    if (stats.method == GpuMethod::Opbr) {
      ASSERT_EQ(stats.preparing, GpuMethod::Ipbr) << stats.fallback;
      EXPECT_LE(stats.uploadedBricks, 8) << "bounded chunks per frame";
      EXPECT_GT(stats.particleBytes, 0) << "O-PBR frames keep their particles";
      if (lastMissing >= 0) {
        EXPECT_LT(stats.bricksMissing, lastMissing);
      }
      lastMissing = stats.bricksMissing;
      ++opbrFramesWhilePreparing;
    }
  }
  EXPECT_EQ(stats.method, GpuMethod::Ipbr) << stats.fallback;
  EXPECT_TRUE(stats.fallback.empty()) << stats.fallback;
  EXPECT_GE(opbrFramesWhilePreparing, 2);
  ASSERT_TRUE(stats.lastSwitch);
  EXPECT_EQ(stats.lastSwitch->to, GpuMethod::Ipbr);
  EXPECT_EQ(stats.lastSwitch->outcome, SwitchOutcome::Completed);
  EXPECT_NEAR(stats.lastSwitch->latency(), 0.1 * opbrFramesWhilePreparing, 1e-9);
  EXPECT_EQ(stats.residentBricks, stats.visibleBricks);
  EXPECT_EQ(stats.brickBytes, stats.dataBytes) << "uploaded in chunks, charged exactly S_D";
  EXPECT_GT(stats.particleBytes, 0) << "the budget holds both: the particles stay for the way back";
  std::cout << "  O->I after " << opbrFramesWhilePreparing << " O-PBR frames, " << stats.lastSwitch->latency() << " s (injected clock)\n";
}

TEST(AdaptiveRenderer, ZoomingOutSwitchesBackToOpbrImmediately) {
  REQUIRE_GPU();
  GpuContext context;
  AdaptiveScene scene;
  GpuMemoryAccount account("adaptive", switchingBudget(context, scene));
  AdaptiveRenderer renderer(context, account, *scene.cache, rendererSettings(1 << 20));
  AdaptiveFrameStats stats;
  renderer.frame(request(scene, kZoomedOut), 0.0, &stats);
  renderer.frame(request(scene, kZoomedIn), 0.1, &stats);
  ASSERT_EQ(stats.method, GpuMethod::Ipbr) << "all bricks in one chunk: ready at once; " << stats.fallback;
  const std::int64_t particles = stats.particleBytes;
  EXPECT_GT(particles, 0);
  expectImage(renderer.frame(request(scene, kZoomedOut), 0.2, &stats));
  EXPECT_EQ(stats.method, GpuMethod::Opbr) << "the first zoomed-out frame";
  ASSERT_TRUE(stats.lastSwitch);
  EXPECT_EQ(stats.lastSwitch->to, GpuMethod::Opbr);
  EXPECT_EQ(stats.lastSwitch->outcome, SwitchOutcome::Completed);
  EXPECT_EQ(stats.lastSwitch->latency(), 0.0);
  EXPECT_EQ(stats.particleBytes, particles) << "the same sets, not regenerated";
  EXPECT_LE(account.used(), account.limit());
}

TEST(AdaptiveRenderer, TheBudgetIsNeverExceededOnRandomPathsAndBudgets) {
  REQUIRE_GPU();
  GpuContext context;
  AdaptiveScene scene;
  const OpbrFootprint o = measureOpbr(context, scene);
  std::mt19937 rng(7);
  std::uniform_real_distribution<double> unit(0.0, 1.0);
  int ipbrFrames = 0, opbrFrames = 0, fallbacks = 0;
  for (int path = 0; path < 5; ++path) {
    // From too small for anything to room for every brick and the particles twice over.
    const auto budget = static_cast<std::int64_t>(double(o.others) * 0.8 +
                                                  unit(rng) * 2.0 * double(dataBytes(scene, kZoomedOut) + o.particles + o.others));
    GpuMemoryAccount account("random", budget);
    AdaptiveRenderer renderer(context, account, *scene.cache, rendererSettings(1 + static_cast<std::int64_t>(unit(rng) * 40)));
    double now = 0.0;
    for (int frame = 0; frame < 10; ++frame) {
      const double distance = 10.0 + unit(rng) * 150.0, azimuth = unit(rng) * 6.283, elevation = unit(rng) * 2.0 - 1.0;
      Camera camera = AdaptiveScene::camera(distance, 15.0 + unit(rng) * 40.0);
      camera.eye = distance * glm::dvec3(std::cos(elevation) * std::sin(azimuth), std::sin(elevation), std::cos(elevation) * std::cos(azimuth));
      camera.target = glm::dvec3(unit(rng) - 0.5, unit(rng) - 0.5, unit(rng) - 0.5) * 20.0;
      AdaptiveFrameRequest r = request(scene, camera);
      if (unit(rng) < 0.3) r.layers[0].tf = AdaptiveScene::tf(0.05 + unit(rng) * 0.3);
      now += unit(rng) * 0.2;
      AdaptiveFrameStats stats;
      expectImage(renderer.frame(r, now, &stats));
      ASSERT_LE(account.used(), account.limit()) << "path " << path << " frame " << frame;
      EXPECT_LE(account.peak(), account.limit());
      EXPECT_EQ(stats.brickBytes + stats.particleBytes <= stats.used, true);
      (stats.method == GpuMethod::Ipbr ? ipbrFrames : opbrFrames) += 1;
      fallbacks += stats.fallback.empty() ? 0 : 1;
    }
  }
  std::cout << "  " << ipbrFrames << " I-PBR and " << opbrFrames << " O-PBR frames, " << fallbacks << " with a fallback\n";
}

TEST(AdaptiveRenderer, ForcedModesRenderTheForcedMethod) {
  REQUIRE_GPU();
  GpuContext context;
  AdaptiveScene scene;
  const std::int64_t budget = switchingBudget(context, scene);
  {
    // O-PBR forced where auto would take I-PBR.
    GpuMemoryAccount account("forced", budget);
    AdaptiveRenderer renderer(context, account, *scene.cache, rendererSettings(1 << 20));
    AdaptiveFrameStats stats;
    for (int frame = 0; frame < 3; ++frame) renderer.frame(request(scene, kZoomedIn, ModeRequest::Opbr), 0.1 * frame, &stats);
    EXPECT_EQ(stats.method, GpuMethod::Opbr);
    EXPECT_FALSE(stats.preparing);
    EXPECT_EQ(stats.brickBytes, 0);
  }
  {
    // I-PBR forced where auto keeps O-PBR: every brick fits, but S_D is inside the hysteresis band.
    const OpbrFootprint o = measureOpbr(context, scene);
    const std::int64_t inBand = o.others + dataBytes(scene, kZoomedOut) * 21 / 20;
    for (ModeRequest mode : {ModeRequest::Auto, ModeRequest::Ipbr}) {
      GpuMemoryAccount account("forced", inBand);
      AdaptiveRenderer renderer(context, account, *scene.cache, rendererSettings(1 << 20));
      AdaptiveFrameStats stats;
      for (int frame = 0; frame < 3; ++frame) renderer.frame(request(scene, kZoomedOut, mode), 0.1 * frame, &stats);
      EXPECT_EQ(stats.method, mode == ModeRequest::Auto ? GpuMethod::Opbr : GpuMethod::Ipbr) << stats.fallback;
      EXPECT_LE(account.used(), account.limit());
    }
  }
  {
    // I-PBR forced where the bricks cannot fit: refused, O-PBR goes on, and the stats say why.
    GpuMemoryAccount account("forced", budget);
    AdaptiveRenderer renderer(context, account, *scene.cache, rendererSettings(1 << 20));
    AdaptiveFrameStats stats;
    expectImage(renderer.frame(request(scene, kZoomedOut, ModeRequest::Ipbr), 0.0, &stats));
    EXPECT_EQ(stats.method, GpuMethod::Opbr);
    EXPECT_FALSE(stats.fallback.empty());
    ASSERT_TRUE(stats.lastSwitch);
    EXPECT_EQ(stats.lastSwitch->outcome, SwitchOutcome::Failed);
    EXPECT_LE(account.used(), account.limit());
    EXPECT_GT(stats.particleBytes, 0);
  }
}

TEST(AdaptiveRenderer, AnUnchangedViewRendersNothingOnceRefined) {
  REQUIRE_GPU();
  RendererOnScene on("refine");
  auto& [context, scene, account, renderer] = on;
  double now = 0.0;
  for (ModeRequest mode : {ModeRequest::Ipbr, ModeRequest::Opbr}) {
    const AdaptiveFrameRequest r = request(scene, kZoomedIn, mode);
    AdaptiveFrameStats stats;
    Image last;
    int frames = 0;
    do {
      last = renderer.frame(r, now += 0.1, &stats);
      ASSERT_FALSE(stats.unchanged) << "not before the target";
      ASSERT_LT(++frames, 20);
    } while (!stats.refined);
    // I-PBR's expected estimator without meshes is exact: its first ensemble is final, although
    // the target counts 8 (ProgressiveRefinement::reportExact); O-PBR refines up to its Lr sets.
    EXPECT_EQ(stats.ensembles, mode == ModeRequest::Ipbr ? 1 : 4);
    for (int again = 0; again < 3; ++again) {
      const Image same = renderer.frame(r, now += 0.1, &stats);
      EXPECT_TRUE(stats.unchanged);
      EXPECT_EQ(stats.ensemblesThisFrame, 0);
      EXPECT_EQ(stats.uploadedBricks, 0);
      EXPECT_EQ(same.rgba, last.rgba);
    }
    AdaptiveFrameRequest moved = r;
    moved.camera.eye.x += 1.0;
    renderer.frame(moved, now += 0.1, &stats);
    EXPECT_FALSE(stats.unchanged);
    EXPECT_EQ(stats.ensembles, 1) << "a moved camera restarts";
  }
}

TEST(AdaptiveRenderer, ACancelledFrameStopsBetweenEnsemblesAndTheNextFrameRestarts) {
  REQUIRE_GPU();
  RendererOnScene on("cancel");
  auto& [context, scene, account, renderer] = on;
  double now = 0.0;
  for (ModeRequest mode : {ModeRequest::Ipbr, ModeRequest::Opbr}) {
    AdaptiveFrameRequest r = request(scene, kZoomedIn, mode);
    r.camera.eye.x += mode == ModeRequest::Ipbr ? 2.0 : 3.0; // a new view: the accumulation restarts
    r.render.estimator = IpbrEstimator::Stochastic; // the expected one is exact: its first ensemble is final
    AdaptiveFrameStats stats;
    Image first;
    for (int frames = 0; stats.method != (mode == ModeRequest::Ipbr ? Method::Ipbr : Method::Opbr) || frames == 0;
         ++frames) {
      first = renderer.frame(r, now += 0.1, &stats); // a forced I-PBR view shows O-PBR until its bricks are in
      ASSERT_LT(frames, 20);
    }
    ASSERT_EQ(stats.ensembles, 1);
    // The next frame adds 2 ensembles; the predicate lets the first through (asked before its
    // mesh pass and before its method's pass) and stops the second before its mesh pass.
    auto calls = std::make_shared<std::atomic<int>>(0);
    r.cancelled = [calls] { return calls->fetch_add(1) >= 2; };
    const Image cut = renderer.frame(r, now += 0.1, &stats);
    EXPECT_TRUE(stats.cancelled);
    EXPECT_EQ(cut.width, 0);
    EXPECT_EQ(calls->load(), 3) << "asked before each ensemble's mesh pass and before its method's pass";
    EXPECT_LE(stats.used, stats.budget);
    r.cancelled = nullptr;
    const Image restarted = renderer.frame(r, now += 0.1, &stats);
    EXPECT_FALSE(stats.cancelled);
    EXPECT_EQ(stats.ensembles, 1) << "the cut frame's ensemble is not counted: the view restarts";
    EXPECT_EQ(restarted.rgba, first.rgba) << "the same first ensemble, nothing of the cut frame in it";
  }
}

TEST(AdaptiveRenderer, ACancellationIsAskedBeforeEachEnsemblesMeshPassAndBeforeItsMethodsPass) {
  REQUIRE_GPU();
  RendererOnScene on("cancel checks");
  auto& [context, scene, account, renderer] = on;
  AdaptiveFrameRequest r = request(scene, kZoomedIn, ModeRequest::Opbr);
  AdaptiveFrameStats stats;
  renderer.frame(r, 0.1, &stats); // 1 ensemble, no predicate
  ASSERT_EQ(stats.ensembles, 1);
  // The next frame adds 2 ensembles (stillEnsemblesPerFrame allows 4, the target 8), none cut.
  auto calls = std::make_shared<std::atomic<int>>(0);
  r.cancelled = [calls] { return calls->fetch_add(1) < 0; };
  renderer.frame(r, 0.2, &stats);
  ASSERT_FALSE(stats.cancelled);
  const int added = stats.ensembles - 1;
  ASSERT_GT(added, 0);
  EXPECT_EQ(calls->load(), 2 * added) << "two checks per ensemble: before the mesh pass, before the method's pass";
  // A cancellation already set stops the frame at the first check, before any pass.
  calls->store(0);
  r.camera.eye.x += 1.0; // a new view: the frame would render
  r.cancelled = [calls] { return calls->fetch_add(1) >= 0; };
  renderer.frame(r, 0.3, &stats);
  EXPECT_TRUE(stats.cancelled);
  EXPECT_EQ(calls->load(), 1);
}

TEST(AdaptiveRenderer, TheHandOverIsCalledBeforeEachEnsembleAndACancellationDuringItStopsTheFrame) {
  REQUIRE_GPU();
  RendererOnScene on("hand-over");
  auto& [context, scene, account, renderer] = on;
  AdaptiveFrameRequest r = request(scene, kZoomedIn, ModeRequest::Opbr);
  AdaptiveFrameStats stats;
  renderer.frame(r, 0.1, &stats);
  ASSERT_EQ(stats.ensembles, 1);
  // A small image is one I-PBR slice, and an O-PBR ensemble is one: one hand-over an ensemble,
  // with the context current when it is called (the server releases and takes it back there).
  auto handOvers = std::make_shared<std::atomic<int>>(0);
  r.betweenSlices = [handOvers, &context] {
    ++*handOvers;
    context.releaseCurrent();
    context.makeCurrent();
  };
  renderer.frame(r, 0.2, &stats);
  ASSERT_FALSE(stats.cancelled);
  const int added = stats.ensembles - 1;
  ASSERT_GT(added, 0);
  EXPECT_EQ(handOvers->load(), added);
  // A newer request arrives while the frame waits for its turn: it stops there, before any pass.
  auto cancel = std::make_shared<std::atomic<bool>>(false);
  r.camera.eye.x += 1.0; // a new view: the frame would render
  r.cancelled = [cancel] { return cancel->load(); };
  handOvers->store(0);
  r.betweenSlices = [handOvers, cancel] {
    ++*handOvers;
    cancel->store(true);
  };
  const Image cut = renderer.frame(r, 0.3, &stats);
  EXPECT_TRUE(stats.cancelled);
  EXPECT_EQ(cut.width, 0);
  EXPECT_EQ(handOvers->load(), 1);
}

/// Particle sets made on the CPU go through withoutDevice, which the server uses to give the GL
/// turn up while they are made: called with the context released for the work and current
/// again after, the image is the one made without it.
TEST(AdaptiveRenderer, CpuParticleSetsAreMadeThroughWithoutDeviceAndTheImageIsTheSame) {
  REQUIRE_GPU();
  // Renders one O-PBR frame with sets of `generator` on a fresh renderer, counting the calls
  // of withoutDevice (none given when `hook` is false).
  const auto render = [](ParticleGenerator generator, bool hook, int& calls) {
    RendererOnScene on("without device");
    auto& [context, scene, account, renderer] = on;
    AdaptiveFrameRequest r = request(scene, kZoomedIn, ModeRequest::Opbr);
    r.render.particles.generator = generator;
    if (hook)
      r.withoutDevice = [&calls, &context](const std::function<void()>& work) {
        ++calls;
        context.releaseCurrent(); // as the server gives the turn up
        work();
        context.makeCurrent();
      };
    AdaptiveFrameStats stats;
    Image image = renderer.frame(r, 0.1, &stats);
    EXPECT_EQ(stats.method, Method::Opbr) << stats.fallback;
    return image;
  };
  int calls = 0;
  const Image plain = render(ParticleGenerator::Cpu, false, calls);
  const Image image = render(ParticleGenerator::Cpu, true, calls);
  EXPECT_GT(calls, 0) << "the frame's first set was made on the CPU";
  EXPECT_EQ(image.rgba, plain.rgba);
  calls = 0;
  render(ParticleGenerator::Gpu, true, calls);
  EXPECT_EQ(calls, 0) << "sets generated on the device do not go through it";
}

TEST(AdaptiveRenderer, AnRmseTargetEndsTheRefinement) {
  REQUIRE_GPU();
  GpuContext context;
  AdaptiveScene scene;
  GpuMemoryAccount account("quality", std::int64_t{64} << 20);
  AdaptiveRendererSettings settings = rendererSettings(1 << 20);
  settings.refinement.targetEnsembles = 0; // the RMSE target alone ends it (a PSNR target from a client)
  settings.refinement.maxEnsembles = 256;
  const double target = 0.03;              // 30 dB
  settings.refinement.targetRmse = target;
  AdaptiveRenderer renderer(context, account, *scene.cache, settings);
  double now = 0.0;

  // The expected estimator without meshes has no variance: its first frame is final.
  AdaptiveFrameRequest r = request(scene, kZoomedIn, ModeRequest::Ipbr);
  AdaptiveFrameStats stats;
  const Image expected = renderer.frame(r, now += 0.1, &stats);
  EXPECT_TRUE(stats.refined);
  EXPECT_EQ(stats.ensembles, settings.refinement.movingEnsembles);

  // The stochastic one refines until the estimated RMSE is under the target, well before the
  // 256-ensemble bound; the estimate averages about 4096 squared pixel differences per frame
  // (relative spread a few per cent), so the real RMSE against the expected image, its mean,
  // is under 1.5x the target.
  r.render.estimator = IpbrEstimator::Stochastic;
  ++r.sceneRevision; // a render-setting change: the caller says so (AdaptiveFrameRequest)
  Image last;
  int frames = 0;
  do {
    last = renderer.frame(r, now += 0.1, &stats);
    ASSERT_LT(++frames, 80); // 256 ensembles at 4 a frame: the bound ends it by frame 65
  } while (!stats.refined);
  EXPECT_GT(stats.ensembles, settings.refinement.movingEnsembles) << "the stochastic image refined";
  EXPECT_LT(stats.ensembles, settings.refinement.maxEnsembles) << "the target, not the bound, ended it";
  const double rmse = compareImages(last, expected).rmse;
  std::printf("RMSE target %.4f: %d ensembles in %d frames, real RMSE %.4f\n", target, stats.ensembles, frames, rmse);
  EXPECT_LT(rmse, 1.5 * target);
  renderer.frame(r, now += 0.1, &stats);
  EXPECT_TRUE(stats.unchanged) << "nothing more is rendered once the target is met";
}

TEST(AdaptiveRenderer, ATransferFunctionChangeRegeneratesParticlesAndUploadsNewBricks) {
  REQUIRE_GPU();
  RendererOnScene on("tf");
  auto& [context, scene, account, renderer] = on;
  AdaptiveFrameStats stats;
  // O-PBR: a wider opacity ramp makes more particles, and the accumulation restarts.
  // Set e is made when ensemble e is first drawn: compare the particles once both are refined.
  AdaptiveFrameRequest r = request(scene, kZoomedOut, ModeRequest::Opbr);
  double t = 0.0;
  renderer.frame(r, t, &stats);
  for (int f = 0; f < 16 && !stats.refined; ++f) renderer.frame(r, t += 0.1, &stats);
  ASSERT_TRUE(stats.refined);
  const std::int64_t particles = stats.particles;
  EXPECT_GT(stats.ensembles, 1);
  r.layers[0].tf = AdaptiveScene::tf(0.02);
  renderer.frame(r, t += 0.1, &stats);
  EXPECT_EQ(stats.ensembles, 1);
  for (int f = 0; f < 16 && !stats.refined; ++f) renderer.frame(r, t += 0.1, &stats);
  ASSERT_TRUE(stats.refined);
  EXPECT_GT(stats.particles, particles);
  // I-PBR: the bricks the wider TF opens are uploaded, the others kept.
  AdaptiveFrameRequest i = request(scene, kZoomedOut, ModeRequest::Ipbr);
  i.layers[0].tf = AdaptiveScene::tf(0.3);
  const std::vector<FieldLayer> wide{{0, AdaptiveScene::tf(0.02)}};
  ASSERT_LT(BrickOccupancy(*scene.data, 0, i.layers).occupiedCount(), BrickOccupancy(*scene.data, 0, wide).occupiedCount());
  renderer.frame(i, t += 0.1, &stats);
  ASSERT_EQ(stats.method, GpuMethod::Ipbr) << stats.fallback;
  const std::int64_t resident = stats.residentBricks;
  i.layers[0].tf = AdaptiveScene::tf(0.02);
  renderer.frame(i, t += 0.1, &stats);
  EXPECT_EQ(stats.ensembles, 1);
  EXPECT_GT(stats.residentBricks, resident);
  EXPECT_EQ(stats.uploadedBricks, stats.residentBricks - resident) << "only the newly opened bricks";
}

TEST(AdaptiveRenderer, ABudgetTooSmallForAnythingStillReturnsAnImageAndSaysWhy) {
  REQUIRE_GPU();
  GpuContext context;
  AdaptiveScene scene;
  GpuMemoryAccount account("tiny", 4 << 10); // not even the 32 x 32 accumulator fits
  AdaptiveRenderer renderer(context, account, *scene.cache, rendererSettings());
  AdaptiveFrameRequest r = request(scene, kZoomedIn);
  r.render.base.background = glm::dvec4(0.0, 0.0, 0.25, 1.0);
  for (int frame = 0; frame < 3; ++frame) {
    AdaptiveFrameStats stats;
    const Image image = renderer.frame(r, 0.1 * frame, &stats);
    expectImage(image);
    EXPECT_FALSE(stats.fallback.empty());
    EXPECT_EQ(image.rgba[2], 0.25f) << "the background, as no frame was ever rendered";
    EXPECT_LE(account.used(), account.limit());
  }
}

/// Counts the brick reads made on threads other than the one that made it.
class ThreadCountingSource : public BrickSource {
public:
  explicit ThreadCountingSource(const BrickSource& inner) : inner_(inner), owner_(std::this_thread::get_id()) {}
  const DatasetInfo& info() const override { return inner_.info(); }
  BrickData readBrick(std::size_t field, std::int64_t step, const Index3& brick) const override {
    if (std::this_thread::get_id() != owner_) ++offThread;
    return inner_.readBrick(field, step, brick);
  }
  BrickRange brickRange(std::size_t field, std::int64_t step, const Index3& brick) const override {
    return inner_.brickRange(field, step, brick);
  }
  mutable std::atomic<std::int64_t> offThread{0};

private:
  const BrickSource& inner_;
  std::thread::id owner_;
};

TEST(AdaptiveRenderer, ASwitchReadsTheVisibleBricksAheadOnABackgroundThread) {
  REQUIRE_GPU();
  GpuContext context;
  AdaptiveScene scene;
  const std::int64_t budget = switchingBudget(context, scene);
  ThreadCountingSource source(*scene.data);
  // Room for 32 bricks of 2 kB: the particle generation's reads do not leave every brick cached.
  BrickCache cache(source, 64 << 10);
  GpuMemoryAccount account("prefetch", budget);
  AdaptiveRenderer renderer(context, account, cache, rendererSettings(1));
  AdaptiveFrameStats stats;
  AdaptiveFrameRequest r = request(scene, kZoomedOut);
  r.render.particles.generator = ParticleGenerator::Cpu;
  renderer.frame(r, 0.0, &stats);
  source.offThread = 0; // the CPU particle generator's threads read too; from here only the prefetcher does
  r.camera = kZoomedIn;
  renderer.frame(r, 0.1, &stats);
  ASSERT_EQ(stats.preparing, GpuMethod::Ipbr);
  // A bounded wait for the background reads: 10 s is far beyond the milliseconds they take.
  for (int i = 0; i < 1000 && source.offThread == 0; ++i) std::this_thread::sleep_for(std::chrono::milliseconds(10));
  EXPECT_GT(source.offThread, 0);
  double now = 0.1;
  for (int frame = 0; frame < 400 && stats.method == GpuMethod::Opbr; ++frame) renderer.frame(r, now += 0.1, &stats);
  EXPECT_EQ(stats.method, GpuMethod::Ipbr) << stats.fallback;
}

} // namespace
} // namespace apbr::renderer
