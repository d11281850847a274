#pragma once
// The scene of the level-of-detail tests of both back ends (tests/renderer/cpu/adaptive_lod_test,
// tests/renderer/gl/adaptive_lod_test): smooth data in a multiscale store, seen zoomed out.
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/renderer.hpp"
#include "apbr/renderer/transfer_function.hpp"
#include "apbr/renderer/zarr_store.hpp"
#include "test_support.hpp"

#include <algorithm>
#include <cmath>
#include <memory>
#include <vector>

namespace apbr::renderer::test_scenes {

/// The image the scene's camera frames: 64 x 32 pixels.
inline constexpr int kLodWidth = 64, kLodHeight = 32;

/// Two smooth uint8 blobs in a 256 x 128 x 128 grid (bricks of 32: a pyramid of 4 levels),
/// written to a multiscale store, seen whole from the front by an orthographic camera 32 pixels
/// high: 128 voxels over 32 pixels, so level 2's voxel is one pixel.
struct LodScene {
  test::TempDir dir;
  std::unique_ptr<ZarrStore> store;
  std::unique_ptr<BrickCache> cache;
  std::vector<FieldLayer> layers;
  Camera camera;

  LodScene() {
    DatasetInfo info;
    info.name = "lod-test";
    info.grid.dims = {256, 128, 128};
    info.brickSize = 32;
    info.fields.push_back({"density", ScalarType::UInt8, 0.0, 255.0, std::nullopt, ""});
    MemoryDataset data(info);
    const auto blob = [](double x, double y, double z, double cx, double cy, double cz, double sigma) {
      const double dx = x - cx, dy = y - cy, dz = z - cz;
      return std::exp(-(dx * dx + dy * dy + dz * dz) / (2.0 * sigma * sigma));
    };
    for (std::int64_t z = 0; z < 128; ++z)
      for (std::int64_t y = 0; y < 128; ++y)
        for (std::int64_t x = 0; x < 256; ++x) {
          const double v = blob(x, y, z, 80, 64, 64, 22) + 0.8 * blob(x, y, z, 180, 70, 60, 16);
          data.set(0, 0, {x, y, z}, std::round(255.0 * std::min(1.0, v)));
        }
    data.updateValueRanges();
    ZarrStoreWriter writer(dir / "lod.zarr", data.info(), StoreWriteOptions{});
    writer.writeStep(0, 0, *data.slabReader(0, 0));
    writer.commit();
    store = std::make_unique<ZarrStore>(dir / "lod.zarr");
    cache = std::make_unique<BrickCache>(*store, std::int64_t{512} << 20);
    layers.push_back({0, TransferFunction({{0.0, {0.2, 0.4, 1.0}}, {255.0, {1.0, 0.8, 0.3}}},
                                          {{0.0, 0.0}, {40.0, 0.0}, {255.0, 0.5}}, 1.0)});
    camera.projection = Projection::Orthographic;
    camera.orthoHeight = 128.0;
    camera.eye = {127.5, 63.5, 600.0};
    camera.target = {127.5, 63.5, 63.5};
    camera.nearPlane = 1.0;
    camera.farPlane = 2000.0;
  }
};

/// A constant field in a 37 x 21 x 19 grid (bricks of 8) written to a multiscale store: its
/// dimensions are no multiple of 4, so level 2's last voxels overhang level 0's box (by up to
/// three level-0 voxels, x: 40 against 37), and O-PBR from level 2 must clip its particles to the
/// box. `boxHigh`: the world far corner of level 0's box.
struct OverhangLevels {
  test::TempDir dir;
  std::unique_ptr<ZarrStore> store;
  std::unique_ptr<BrickCache> cache;
  std::vector<FieldLayer> layers;
  glm::dvec3 boxLow{0.0}, boxHigh{0.0};

  OverhangLevels() {
    DatasetInfo info;
    info.name = "overhang";
    info.grid.dims = {37, 21, 19};
    info.grid.spacing = {1.0, 0.5, 2.0};
    info.brickSize = 8;
    info.fields.push_back({"value", ScalarType::UInt8, 0.0, 255.0, std::nullopt, ""});
    MemoryDataset data(info);
    for (std::int64_t z = 0; z < 19; ++z)
      for (std::int64_t y = 0; y < 21; ++y)
        for (std::int64_t x = 0; x < 37; ++x) data.set(0, 0, {x, y, z}, 200.0);
    data.updateValueRanges();
    ZarrStoreWriter writer(dir / "overhang.zarr", data.info(), StoreWriteOptions{});
    writer.writeStep(0, 0, *data.slabReader(0, 0));
    writer.commit();
    store = std::make_unique<ZarrStore>(dir / "overhang.zarr");
    cache = std::make_unique<BrickCache>(*store, std::int64_t{64} << 20);
    layers.push_back({0, TransferFunction({{0.0, {1.0, 1.0, 1.0}}, {255.0, {1.0, 1.0, 1.0}}},
                                          {{0.0, 0.3}, {255.0, 0.3}}, 1.0)});
    const GridGeometry& grid = store->info().grid;
    boxLow = glm::dvec3(grid.worldFromIndex() * glm::dvec4(grid.indexBoxMin(), 1.0));
    boxHigh = glm::dvec3(grid.worldFromIndex() * glm::dvec4(grid.indexBoxMax(), 1.0));
  }
};

/// The adaptive request of the scene's view: kLodWidth x kLodHeight, unshaded, two threads.
inline AdaptiveFrameRequest lodRequest(const LodScene& scene, ModeRequest mode, IpbrEstimator estimator, int ensembles,
                                       std::uint32_t seed) {
  AdaptiveFrameRequest r;
  r.camera = scene.camera;
  r.layers = scene.layers;
  r.mode = mode;
  r.render.base.width = kLodWidth;
  r.render.base.height = kLodHeight;
  r.render.base.threads = 2;
  r.render.base.shading.enabled = false;
  r.render.estimator = estimator;
  r.render.ensembles = ensembles;
  r.render.seed = seed;
  return r;
}

} // namespace apbr::renderer::test_scenes
