// The largest image a session's budget admits (bridge/image_budget.hpp, protocol README 6.3):
// the bytes per pixel it counts are the ones each back end charges for a frame, the figure is
// the image share of the budget over them, and the session announces it in welcome and opened.
// Meshes add no per-pixel image on either back end (GL makes the mesh pass's images anyway).
// The server's refusal of a larger frame is tested end to end in tests/server/conformance_test.
#include "apbr/bridge/image_budget.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/gpu_memory.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "fakes.hpp"
#include "require_gpu.hpp"

#include <array>
#include <cmath>
#include <gtest/gtest.h>
#include <memory>

namespace apbr::server::test {
namespace {

using bridge::BackEnd;

/// A 16^3 volume with a lump in the middle, one brick, and a triangle in front of it.
struct SmallScene {
  std::unique_ptr<renderer::MemoryDataset> data;
  std::unique_ptr<renderer::BrickCache> cache;
  std::vector<renderer::FieldLayer> layers;
  std::vector<renderer::TriangleMesh> meshes;

  SmallScene() {
    renderer::DatasetInfo info;
    info.name = "image-budget";
    info.grid.dims = {16, 16, 16};
    info.grid.origin = glm::dvec3(-7.5);
    info.brickSize = 16;
    info.fields.push_back({"f", renderer::ScalarType::Float32, 0.0, 1.0, {}, ""});
    data = std::make_unique<renderer::MemoryDataset>(info);
    for (std::int64_t z = 0; z < 16; ++z)
      for (std::int64_t y = 0; y < 16; ++y)
        for (std::int64_t x = 0; x < 16; ++x) {
          const double r2 = (x - 7.5) * (x - 7.5) + (y - 7.5) * (y - 7.5) + (z - 7.5) * (z - 7.5);
          data->set(0, 0, {x, y, z}, std::exp(-r2 / 20.0));
        }
    data->updateValueRanges();
    cache = std::make_unique<renderer::BrickCache>(*data, std::int64_t{1} << 24);
    layers.push_back({0, renderer::TransferFunction({{0.0, {1.0, 0.3, 0.1}}, {1.0, {0.9, 0.9, 0.3}}},
                                                    {{0.0, 0.0}, {0.2, 0.0}, {1.0, 0.4}}, 1.0)});
    renderer::TriangleMesh triangle;
    triangle.name = "wall";
    triangle.positions = {{-6.0f, -6.0f, 9.0f}, {6.0f, -6.0f, 9.0f}, {0.0f, 6.0f, 9.0f}};
    triangle.triangles = {{0u, 1u, 2u}};
    triangle.opacity = 0.5f;
    meshes.push_back(triangle);
  }

  renderer::AdaptiveFrameRequest request(renderer::ModeRequest mode, int width, int height, bool withMeshes) const {
    renderer::AdaptiveFrameRequest r;
    r.camera.eye = glm::dvec3(0.0, 0.0, 40.0);
    r.camera.target = glm::dvec3(0.0);
    r.camera.nearPlane = 0.5;
    r.camera.farPlane = 200.0;
    r.layers = layers;
    if (withMeshes) r.meshes = meshes;
    r.mode = mode;
    r.render.base.width = width;
    r.render.base.height = height;
    r.render.base.threads = 1;
    r.render.ensembles = 2;
    r.render.particles.radius = 0.75;
    return r;
  }
};

renderer::AdaptiveRendererSettings settings() {
  renderer::AdaptiveRendererSettings s;
  s.policy.minDwellSeconds = 0.0;
  s.refinement.movingEnsembles = 1;
  s.refinement.targetEnsembles = 2;
  return s;
}

/// Each method forced by its mode.
constexpr std::array kForcedMethods{std::pair{renderer::ModeRequest::Opbr, renderer::Method::Opbr},
                                    std::pair{renderer::ModeRequest::Ipbr, renderer::Method::Ipbr}};

/// The render targets a forced-`mode` frame of width x height holds, once its method renders.
std::int64_t renderTargetBytes(renderer::AdaptiveRenderer& adaptive, renderer::GpuMemoryAccount& account,
                               const renderer::AdaptiveFrameRequest& request, renderer::Method method) {
  renderer::AdaptiveFrameStats stats;
  double now = 0.0;
  for (int frame = 0; frame < 20; ++frame) {
    renderer::AdaptiveFrameRequest r = request;
    r.camera.eye.x += 0.01 * frame; // a new view each time: the frame renders
    adaptive.frame(r, now += 0.1, &stats);
    if (stats.method == method && !stats.refused && !stats.unchanged) break;
  }
  EXPECT_EQ(stats.method, method) << "the forced method never rendered";
  EXPECT_FALSE(stats.refused) << stats.fallback;
  return account.used(renderer::GpuMemoryUse::RenderTargets);
}

TEST(ImageBudget, TheCpuBackEndsAccumulationIsTwentyBytesAPixelOfTheFigure) {
  // What stays charged after a frame: the accumulation's RGBA32F sum and depth, for either
  // method, with or without meshes. O-PBR's projection buffers (the other 52) are the frame's
  // scratch, held while it projects (tests/renderer/cpu/cpu_opbr_test.cpp).
  const SmallScene scene;
  for (const bool meshes : {false, true})
    for (const auto& [mode, method] : kForcedMethods) {
      renderer::GpuMemoryAccount account("cpu", std::int64_t{64} << 20);
      renderer::AdaptiveRenderer adaptive(renderer::CpuBackendOptions{}, account, *scene.cache, settings());
      const auto bytes = renderTargetBytes(adaptive, account, scene.request(mode, 40, 30, meshes), method);
      EXPECT_EQ(bytes, 40 * 30 * 20) << "meshes " << meshes << ", method " << renderer::methodName(method);
      EXPECT_LE(20, bridge::imageBytesPerPixel(BackEnd::Cpu));
    }
}

TEST(ImageBudget, AFrameOfTheCpuFigureRendersWithEitherMethodInABudgetOfThatSize) {
  // The figure's promise on the CPU back end: a frame of max_image_pixels renders, O-PBR's
  // projection included, where the view's data fits the quarter left (this scene's particles
  // and brick do; the colour tables are left out where they do not fit).
  const SmallScene scene;
  const std::int64_t budget = std::int64_t{2} << 20;
  const std::int64_t largest = bridge::largestImagePixels(budget, BackEnd::Cpu);
  const int side = static_cast<int>(std::floor(std::sqrt(static_cast<double>(largest))));
  ASSERT_LE(std::int64_t{side} * side, largest);
  for (const auto& [mode, method] : kForcedMethods) {
    renderer::GpuMemoryAccount account("cpu at the figure", budget);
    renderer::AdaptiveRenderer adaptive(renderer::CpuBackendOptions{}, account, *scene.cache, settings());
    renderTargetBytes(adaptive, account, scene.request(mode, side, side, false), method);
    EXPECT_LE(account.peak(), budget) << renderer::methodName(method);
  }
}

TEST(ImageBudget, TheGlBackEndChargesAtMostTheBytesPerPixelAndExactlyThemForOpbr) {
  REQUIRE_GPU();
  renderer::GpuContext context;
  const SmallScene scene;
  for (const bool meshes : {false, true}) {
    const std::int64_t counted = 24 * 16 * bridge::imageBytesPerPixel(BackEnd::Gl);
    {
      // O-PBR holds every per-pixel image the figure counts: the accumulator, its own two and
      // the mesh pass's (made with or without meshes: the fused passes read them).
      renderer::GpuMemoryAccount account("gl opbr", std::int64_t{64} << 20);
      renderer::AdaptiveRenderer adaptive(context, account, *scene.cache, settings());
      EXPECT_EQ(renderTargetBytes(adaptive, account, scene.request(renderer::ModeRequest::Opbr, 24, 16, meshes),
                                  renderer::Method::Opbr),
                counted)
          << "meshes " << meshes;
    }
    {
      renderer::GpuMemoryAccount account("gl ipbr", std::int64_t{64} << 20);
      renderer::AdaptiveRenderer adaptive(context, account, *scene.cache, settings());
      EXPECT_LE(renderTargetBytes(adaptive, account, scene.request(renderer::ModeRequest::Ipbr, 24, 16, meshes),
                                  renderer::Method::Ipbr),
                counted)
          << "meshes " << meshes;
    }
  }
}

TEST(ImageBudget, TheFigureIsTheImageShareOfTheBudgetOverTheBytesPerPixel) {
  const std::int64_t budget = std::int64_t{1} << 20;
  const auto share = static_cast<std::int64_t>(static_cast<double>(budget) * bridge::kImageShareOfBudget);
  EXPECT_EQ(bridge::largestImagePixels(budget, BackEnd::Cpu), share / 72);
  EXPECT_EQ(bridge::largestImagePixels(budget, BackEnd::Gl), share / 52);
  EXPECT_EQ(bridge::largestImagePixels(budget, std::nullopt), share / 72) << "unknown: the least of both";
  EXPECT_EQ(bridge::largestImagePixels(0, BackEnd::Cpu), 0);
  // The defaults (512 MiB a session): 4096 x 4096 fits neither back end.
  EXPECT_LT(bridge::largestImagePixels(std::int64_t{512} << 20, BackEnd::Cpu), 4096 * 4096);
  EXPECT_LT(bridge::largestImagePixels(std::int64_t{512} << 20, BackEnd::Gl), 4096 * 4096);
}

class ImageBudgetAnnounced : public ControllerFixture {};

TEST_F(ImageBudgetAnnounced, WelcomeSaysNothingBeforeTheBackEndIsKnownAndOpenedAlwaysCarriesTheFigure) {
  controller->handle(R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":48,"height":32}})");
  const auto budget = config.sessionBudgetMb << 20;
  ASSERT_EQ(transport.payloads<protocol::Welcome>().size(), 1u);
  EXPECT_FALSE(transport.payloads<protocol::Welcome>()[0].maxImagePixels);
  controller->handle(R"({"type":"open","id":2,"dataset":"tiny"})");
  ASSERT_EQ(transport.payloads<protocol::Opened>().size(), 1u);
  EXPECT_EQ(transport.payloads<protocol::Opened>()[0].maxImagePixels, bridge::largestImagePixels(budget, std::nullopt));
}

TEST_F(ImageBudgetAnnounced, WelcomeAndOpenedCarryTheBackEndsFigureAtMostTheLargestSideSquared) {
  render.backEndInUse = BackEnd::Gl;
  config.maxImageSize = 4096;
  config.sessionBudgetMb = 64;
  start();
  controller->handle(R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":48,"height":32}})");
  const auto welcome = transport.payloads<protocol::Welcome>().at(0);
  ASSERT_TRUE(welcome.maxImagePixels);
  EXPECT_EQ(*welcome.maxImagePixels, bridge::largestImagePixels(std::int64_t{64} << 20, BackEnd::Gl));
  controller->handle(R"({"type":"open","id":2,"dataset":"tiny"})");
  EXPECT_EQ(transport.payloads<protocol::Opened>().at(0).maxImagePixels, *welcome.maxImagePixels);
  // A small largest side bounds it too.
  transport.sent.clear();
  config.maxImageSize = 100;
  start();
  controller->handle(R"({"type":"hello","id":1,"protocol":1,"viewport":{"width":48,"height":32}})");
  EXPECT_EQ(transport.payloads<protocol::Welcome>().at(0).maxImagePixels, 100 * 100);
}

} // namespace
} // namespace apbr::server::test
