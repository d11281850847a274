#pragma once
// Scenes shared by the O-PBR tests (opbr_*_test.cpp): small in-memory volumes centred on the
// origin, their TFs, and writing the images of a failing comparison.
#include "apbr/renderer/brick_cache.hpp"
#include "require_gpu.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <functional>
#include <iostream>
#include <memory>
#include <string>
#include <vector>

namespace apbr::renderer::opbr_test {

using VoxelFunction = std::function<double(std::int64_t, std::int64_t, std::int64_t)>;

/// Float fields on a grid centred on the world origin, read through one cache.
struct Volume {
  std::unique_ptr<MemoryDataset> data;
  std::unique_ptr<BrickCache> cache;

  Volume(Index3 dims, std::int64_t brickSize, const std::vector<VoxelFunction>& fields, glm::dvec3 spacing = glm::dvec3(1.0)) {
    DatasetInfo info;
    info.name = "opbr-test";
    info.grid.dims = dims;
    info.grid.spacing = spacing;
    for (int a = 0; a < 3; ++a) info.grid.origin[a] = -spacing[a] * 0.5 * static_cast<double>(dims[a] - 1);
    info.brickSize = brickSize;
    for (std::size_t f = 0; f < fields.size(); ++f)
      info.fields.push_back({"f" + std::to_string(f), ScalarType::Float32, 0.0, 1.0, std::nullopt, ""});
    data = std::make_unique<MemoryDataset>(info);
    for (std::size_t f = 0; f < fields.size(); ++f)
      for (std::int64_t z = 0; z < dims[2]; ++z)
        for (std::int64_t y = 0; y < dims[1]; ++y)
          for (std::int64_t x = 0; x < dims[0]; ++x) data->set(f, 0, {x, y, z}, fields[f](x, y, z));
    data->updateValueRanges();
    cache = std::make_unique<BrickCache>(*data, std::int64_t{1} << 30);
  }
  const GridGeometry& grid() const { return data->info().grid; }
  Camera framingCamera() const {
    glm::dvec3 lo, hi;
    grid().worldBounds(lo, hi);
    return frameBox(lo, hi, 1.0);
  }
};

/// exp(-r^2 / (2 s^2)) around a voxel-space centre.
inline VoxelFunction gaussian(glm::dvec3 centre, double s) {
  return [=](std::int64_t x, std::int64_t y, std::int64_t z) {
    const glm::dvec3 d = glm::dvec3(double(x), double(y), double(z)) - centre;
    return std::exp(-glm::dot(d, d) / (2.0 * s * s));
  };
}

inline VoxelFunction constant(double v) {
  return [v](std::int64_t, std::int64_t, std::int64_t) { return v; };
}

/// Alpha rising from 0 at `threshold` to `top` at 1, with a colour ramp (shaded, so normals count).
inline TransferFunction rampTf(double threshold, double top, glm::dvec3 low = {0.1, 0.3, 1.0},
                               glm::dvec3 high = {1.0, 0.6, 0.1}) {
  return TransferFunction({{threshold, low}, {1.0, high}}, {{0.0, 0.0}, {threshold, 0.0}, {1.0, top}}, 1.0);
}

inline TransferFunction constantTf(double alpha, glm::dvec3 colour = {0.8, 0.5, 0.2}) {
  return TransferFunction({{0.0, colour}}, {{0.0, alpha}, {1.0, alpha}}, 1.0);
}

inline double meanChannel(const Image& image, int channel) {
  double sum = 0.0;
  for (std::size_t p = 0; p < image.pixelCount(); ++p) sum += image.rgba[4 * p + channel];
  return sum / double(image.pixelCount());
}

/// Writes actual, expected and difference images (PNG) under testOutputDir() and prints where.
/// Tests call it on failure, and also when OPBR_WRITE is set (to look at passing images).
inline void writeComparison(const std::string& name, const Image& actual, const Image& expected) {
  const auto dir = apbr::test::testOutputDir();
  const std::string a = (dir / (name + "_actual.png")).string();
  const std::string e = (dir / (name + "_expected.png")).string();
  const std::string d = (dir / (name + "_difference.png")).string();
  writeImage(actual, a);
  writeImage(expected, e);
  writeImage(differenceImage(actual, expected), d);
  std::cout << "[ images   ] " << a << "\n             " << e << "\n             " << d << "\n";
}

} // namespace apbr::renderer::opbr_test
