#pragma once
// The scene of the adaptive tests: a 48^3 float volume in bricks of 8 (216 bricks, most of them
// occupied), small enough for llvmpipe and the CPU reference, with S_D that crosses small budgets.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <cmath>
#include <memory>
#include <vector>

namespace apbr::renderer {

struct AdaptiveScene {
  std::unique_ptr<MemoryDataset> data;
  std::unique_ptr<BrickCache> cache;
  std::vector<FieldLayer> layers;

  explicit AdaptiveScene(std::int64_t edge = 48, std::int64_t brickSize = 8) {
    DatasetInfo info;
    info.name = "adaptive-test";
    info.grid.dims = {edge, edge, edge};
    info.grid.origin = glm::dvec3(-0.5 * static_cast<double>(edge - 1));
    info.brickSize = brickSize;
    info.fields.push_back({"f", ScalarType::Float32, 0.0, 1.0, {}, ""});
    data = std::make_unique<MemoryDataset>(info);
    // Lumps on a lattice filling the volume, so almost every brick is occupied and a zoomed-in
    // view sees only a few of them.
    const double c = 0.5 * static_cast<double>(edge - 1);
    for (std::int64_t z = 0; z < edge; ++z)
      for (std::int64_t y = 0; y < edge; ++y)
        for (std::int64_t x = 0; x < edge; ++x) {
          const double r2 = (double(x) - c) * (double(x) - c) + (double(y) - c) * (double(y) - c) + (double(z) - c) * (double(z) - c);
          const double lattice = 0.5 + 0.5 * std::sin(0.45 * double(x)) * std::sin(0.4 * double(y)) * std::sin(0.35 * double(z));
          data->set(0, 0, {x, y, z}, lattice * std::exp(-r2 / (0.6 * c * c)));
        }
    data->updateValueRanges();
    cache = std::make_unique<BrickCache>(*data, std::int64_t{1} << 28);
    layers.push_back({0, tf(0.1)});
  }

  /// Opaque above `threshold`: a lower one opens more bricks.
  static TransferFunction tf(double threshold) {
    return TransferFunction({{0.0, {1.0, 0.3, 0.1}}, {1.0, {0.9, 0.9, 0.3}}}, {{0.0, 0.0}, {threshold, 0.0}, {1.0, 0.3}}, 1.0);
  }

  /// Looking at the volume's centre from +z at `distance` voxels, with a field of view of `fov`.
  static Camera camera(double distance, double fov = 30.0) {
    Camera camera;
    camera.eye = glm::dvec3(0.0, 0.0, distance);
    camera.target = glm::dvec3(0.0);
    camera.fovYDegrees = fov;
    camera.nearPlane = 0.5;
    camera.farPlane = 1000.0;
    return camera;
  }
};

} // namespace apbr::renderer
