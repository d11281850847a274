#pragma once
// Small in-RAM volume scenes the I-PBR tests of every back end share (the GL pass's and the CPU
// back end's, against the reference): a Gaussian blob (float) and a torus (uint8) on a non-cubic,
// unequally spaced grid, with their TFs, a half-plane mesh through them, and the per-pixel error
// statistic the stochastic tests derive their bounds from. One definition, so both back ends face
// the same scenes.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <algorithm>
#include <cmath>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace apbr::renderer::test_scenes {

using VoxelFunction = std::function<double(std::int64_t, std::int64_t, std::int64_t)>;

struct FieldSpec {
  ScalarType type = ScalarType::Float32;
  VoxelFunction value;
  std::optional<double> missingValue;
};

/// A dataset in RAM, centred on the world origin, and the cache every renderer reads it through.
struct Volume {
  std::unique_ptr<MemoryDataset> data;
  std::unique_ptr<BrickCache> cache;

  Volume(Index3 dims, glm::dvec3 spacing, std::int64_t brickSize, const std::vector<FieldSpec>& fields) {
    DatasetInfo info;
    info.name = "volume-test";
    info.grid.dims = dims;
    info.grid.spacing = spacing;
    for (int a = 0; a < 3; ++a) info.grid.origin[a] = -spacing[a] * 0.5 * static_cast<double>(dims[a] - 1);
    info.brickSize = brickSize;
    for (std::size_t f = 0; f < fields.size(); ++f) {
      std::string name("f");
      name.append(std::to_string(f));
      info.fields.push_back({name, fields[f].type, 0.0, 1.0, fields[f].missingValue, ""});
    }
    data = std::make_unique<MemoryDataset>(info);
    for (std::size_t f = 0; f < fields.size(); ++f)
      for (std::int64_t z = 0; z < dims[2]; ++z)
        for (std::int64_t y = 0; y < dims[1]; ++y)
          for (std::int64_t x = 0; x < dims[0]; ++x) data->set(f, 0, {x, y, z}, fields[f].value(x, y, z));
    data->updateValueRanges();
    cache = std::make_unique<BrickCache>(*data, std::int64_t{1} << 30);
  }
  const GridGeometry& grid() const { return data->info().grid; }
  Camera framingCamera(double aspect = 1.0) const {
    glm::dvec3 lo, hi;
    grid().worldBounds(lo, hi);
    return frameBox(lo, hi, aspect);
  }
};

/// A Gaussian blob in [0, 1] (float field) of radius about 6.7 voxels above the TF's threshold.
inline double blob(std::int64_t x, std::int64_t y, std::int64_t z) {
  const double dx = double(x) - 22.0, dy = double(y) - 24.0, dz = double(z) - 20.0;
  return std::exp(-(dx * dx + dy * dy + dz * dz) / (2.0 * 4.0 * 4.0));
}

/// A torus in 0..255 (uint8 field) around (28, 22, 22), axis along z, tube about 2.4 voxels.
inline double ring(std::int64_t x, std::int64_t y, std::int64_t z) {
  const double dx = double(x) - 28.0, dy = double(y) - 22.0, dz = double(z) - 22.0;
  const double radial = std::sqrt(dx * dx + dy * dy) - 6.0;
  return std::round(255.0 * std::exp(-(radial * radial + dz * dz) / (2.0 * 2.0 * 2.0)));
}

inline TransferFunction blobTf() {
  return TransferFunction({{0.0, {1.0, 0.2, 0.1}}, {1.0, {1.0, 0.9, 0.2}}}, {{0.0, 0.0}, {0.25, 0.0}, {1.0, 0.35}}, 1.0);
}
inline TransferFunction ringTf() {
  return TransferFunction({{0.0, {0.1, 0.3, 1.0}}, {255.0, {0.2, 1.0, 0.9}}}, {{0.0, 0.0}, {80.0, 0.0}, {255.0, 0.5}}, 1.0);
}

/// Two fields, float and uint8, on a non-cubic grid with unequal spacing; brick size 8 gives
/// 6 x 6 x 5 bricks, the corner ones empty under both TFs (with their neighbourhoods).
struct TwoFieldScene {
  Volume volume;
  std::vector<FieldLayer> layers;
  Camera camera;
  explicit TwoFieldScene(std::int64_t brickSize = 8)
      : volume({48, 44, 40}, {1.0, 0.9, 1.2}, brickSize,
               {{ScalarType::Float32, blob, {}}, {ScalarType::UInt8, ring, {}}}),
        layers{{0, blobTf()}, {1, ringTf()}}, camera(volume.framingCamera()) {
    camera.fovYDegrees = 16.0; // the two features fill most of the view
  }
};

inline TriangleMesh halfPlane(float opacity) {
  // The plane z = 1 (world) through the blob, for x < 2: it covers the left part of the view
  // and leaves the ring's right side bare, where only the volume adds noise.
  TriangleMesh m;
  m.name = "plane";
  m.positions = {{-200, -200, 1}, {2, -200, 1}, {2, 200, 1}, {-200, 200, 1}};
  m.triangles = {{0, 1, 2}, {0, 2, 3}};
  m.colour = {0.8f, 0.8f, 0.85f};
  m.opacity = opacity;
  return m;
}

/// Mean squared error over pixels (each pixel's mean over RGBA) and its relative standard
/// error, from the dispersion of the per-pixel errors (pixels have independent RNG keys).
struct ErrorStats {
  double mse = 0.0;
  double relativeStandardError = 0.0;
};
inline ErrorStats errorStats(const Image& a, const Image& b) {
  const std::size_t n = a.pixelCount();
  double sum = 0.0, sumSquares = 0.0;
  for (std::size_t p = 0; p < n; ++p) {
    double e = 0.0;
    for (int c = 0; c < 4; ++c) {
      const double d = double(a.rgba[4 * p + c]) - double(b.rgba[4 * p + c]);
      e += 0.25 * d * d;
    }
    sum += e;
    sumSquares += e * e;
  }
  const double mean = sum / double(n);
  const double variance = sumSquares / double(n) - mean * mean;
  return {mean, mean > 0.0 ? std::sqrt(std::max(variance, 0.0) / double(n)) / mean : 0.0};
}

} // namespace apbr::renderer::test_scenes
