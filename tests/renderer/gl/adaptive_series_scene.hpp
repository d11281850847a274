#pragma once
// A small time series for the adaptive playback and out-of-core tests: lumps on a lattice that
// drifts with the step, so every step renders differently, and a BrickSource wrapper whose
// bricks can be made unreadable mid-run.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <atomic>
#include <cmath>
#include <memory>
#include <string>

namespace apbr::renderer {

inline std::unique_ptr<MemoryDataset> makeSeries(std::int64_t edge, std::int64_t steps, std::int64_t brickSize = 8) {
  DatasetInfo info;
  info.name = "adaptive-series";
  info.grid.dims = {edge, edge, edge};
  info.grid.origin = glm::dvec3(-0.5 * static_cast<double>(edge - 1));
  info.brickSize = brickSize;
  info.fields.push_back({"f", ScalarType::Float32, 0.0, 1.0, {}, ""});
  info.timeValues.clear();
  for (std::int64_t t = 0; t < steps; ++t) info.timeValues.push_back(static_cast<double>(t));
  auto data = std::make_unique<MemoryDataset>(info);
  const double c = 0.5 * static_cast<double>(edge - 1);
  for (std::int64_t t = 0; t < steps; ++t) {
    const double shift = 2.5 * static_cast<double>(t); // voxels per step: a visible drift
    for (std::int64_t z = 0; z < edge; ++z)
      for (std::int64_t y = 0; y < edge; ++y)
        for (std::int64_t x = 0; x < edge; ++x) {
          const double r2 =
              (double(x) - c) * (double(x) - c) + (double(y) - c) * (double(y) - c) + (double(z) - c) * (double(z) - c);
          const double lattice = 0.5 + 0.5 * std::sin(0.45 * (double(x) + shift)) * std::sin(0.4 * double(y)) *
                                           std::sin(0.35 * (double(z) - shift));
          data->set(0, t, {x, y, z}, lattice * std::exp(-r2 / (0.6 * c * c)));
        }
  }
  data->updateValueRanges();
  return data;
}

/// Opaque above `threshold`, as AdaptiveScene::tf.
inline TransferFunction seriesTf(double threshold, double alpha = 0.3) {
  return TransferFunction({{0.0, {1.0, 0.3, 0.1}}, {1.0, {0.9, 0.9, 0.3}}},
                          {{0.0, 0.0}, {threshold, 0.0}, {1.0, alpha}}, 1.0);
}

/// Delegates to a dataset; while `failingStep` is set, every brick of that step reads as a
/// missing file (DataError), as a store whose chunk went away would.
class FlakySource final : public BrickSource {
public:
  explicit FlakySource(const BrickSource& inner) : inner_(inner) {}
  const DatasetInfo& info() const override { return inner_.info(); }
  BrickData readBrick(std::size_t field, std::int64_t step, const Index3& brick) const override {
    if (step == failingStep.load())
      throw DataError("brick (" + std::to_string(brick[0]) + ", " + std::to_string(brick[1]) + ", " +
                      std::to_string(brick[2]) + ") of field " + std::to_string(field) + " step " +
                      std::to_string(step) + ": chunk file missing");
    return inner_.readBrick(field, step, brick);
  }
  BrickRange brickRange(std::size_t field, std::int64_t step, const Index3& brick) const override {
    return inner_.brickRange(field, step, brick);
  }
  std::atomic<std::int64_t> failingStep{-1};

private:
  const BrickSource& inner_;
};

} // namespace apbr::renderer
