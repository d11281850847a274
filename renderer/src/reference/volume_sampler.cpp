#include "reference/volume_sampler.hpp"

#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <string>

namespace apbr::renderer::reference {

Stencil stencilAt(const glm::dvec3& p, const Index3& dims) {
  Stencil s;
  for (int a = 0; a < 3; ++a) {
    const std::int64_t last = dims[a] - 1;
    // Written so that a NaN coordinate lands on voxel 0 instead of reaching the integer cast.
    const double q = p[a] > 0.0 ? std::min(p[a], static_cast<double>(last)) : 0.0;
    const std::int64_t lo = std::min(static_cast<std::int64_t>(std::floor(q)), last);
    s.lo[a] = lo;
    s.hi[a] = std::min(lo + 1, last);
    s.fraction[a] = s.hi[a] == lo ? 0.0 : q - static_cast<double>(lo);
  }
  return s;
}

VolumeModel::VolumeModel(const BrickSource& source, std::int64_t step, const std::vector<FieldLayer>& layers,
                         bool skipEmptyBricks)
    : skipping_(skipEmptyBricks) {
  const DatasetInfo& info = source.info();
  const BrickGrid grid = info.brickGrid();
  dims_ = grid.dims;
  brickSize_ = grid.brickSize;
  brickCounts_ = grid.counts();
  fieldCount_ = info.fields.size();
  const std::int64_t brickCount = grid.count();
  const double inf = std::numeric_limits<double>::infinity();
  for (const FieldLayer& layer : layers) {
    LayerModel m;
    m.field = layer.field;
    m.tf = &layer.tf;
    m.infLow = layer.tf.valueLow();
    m.infHigh = layer.tf.valueHigh();
    const FieldInfo& field = info.fields[layer.field];
    m.missingValue = field.missingValue; // documented for integer fields; honoured for any
    if (skipping_) {
      m.rangeLow.resize(static_cast<std::size_t>(brickCount));
      m.rangeHigh.resize(static_cast<std::size_t>(brickCount));
      m.empty.resize(static_cast<std::size_t>(brickCount));
      for (std::int64_t b = 0; b < brickCount; ++b) {
        const BrickRange r = source.brickRange(layer.field, step, grid.fromLinear(b));
        double lo = r.min, hi = r.max;
        if (!r.allMissing()) {
          // An infinite voxel is used as the TF's end value (see interpolate), which may lie
          // outside the brick's finite range: widen the range to hold it.
          if (hi == inf) lo = std::min(lo, m.infHigh);
          if (lo == -inf) hi = std::max(hi, m.infLow);
        }
        const auto i = static_cast<std::size_t>(b);
        m.rangeLow[i] = lo;
        m.rangeHigh[i] = hi;
        m.empty[i] = r.allMissing() || layer.tf.maxAlpha(lo, hi) == 0.0;
      }
    }
    layers_.push_back(std::move(m));
  }
}

bool VolumeModel::emptyAt(std::size_t layerIndex, const Stencil& s) const {
  const LayerModel& layer = layers_[layerIndex];
  std::array<std::int64_t, 3> b0{}, b1{};
  for (int a = 0; a < 3; ++a) {
    b0[a] = s.lo[a] / brickSize_;
    b1[a] = s.hi[a] / brickSize_;
  }
  auto linear = [&](std::int64_t x, std::int64_t y, std::int64_t z) {
    return static_cast<std::size_t>((z * brickCounts_[1] + y) * brickCounts_[0] + x);
  };
  if (b0 == b1) return layer.empty[linear(b0[0], b0[1], b0[2])] != 0;
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  bool any = false;
  for (int c = 0; c < 8; ++c) {
    const std::size_t i = linear((c & 1) ? b1[0] : b0[0], (c & 2) ? b1[1] : b0[1], (c & 4) ? b1[2] : b0[2]);
    if (std::isnan(layer.rangeLow[i])) continue; // all missing: contributes no value
    any = true;
    lo = std::min(lo, layer.rangeLow[i]);
    hi = std::max(hi, layer.rangeHigh[i]);
  }
  return !any || layer.tf->maxAlpha(lo, hi) == 0.0;
}

BrickReader::BrickReader(BrickCache& cache, std::int64_t step, const VolumeModel& volume)
    : cache_(cache), step_(step), volume_(volume) {}

const BrickData& BrickReader::brick(std::size_t field, const Index3& b) {
  const Index3& counts = volume_.brickCounts();
  const std::int64_t linear = (b[2] * counts[1] + b[1]) * counts[0] + b[0];
  const std::int64_t key = linear * static_cast<std::int64_t>(volume_.fieldCount()) + static_cast<std::int64_t>(field);
  // Neighbouring bricks along x have consecutive keys (per field), so they never collide.
  Slot& slot = slots_[static_cast<std::size_t>(key) % kSlots];
  if (slot.key != key) {
    std::shared_ptr<const BrickData> data = cache_.get(BrickKey{field, step_, b});
    if (!data || data->edge() != volume_.brickSize())
      throw DataError("brick (" + std::to_string(b[0]) + ", " + std::to_string(b[1]) + ", " + std::to_string(b[2]) +
                      ") of field " + std::to_string(field) + " has the wrong size");
    slot.data = std::move(data);
    slot.key = key;
  }
  return *slot.data;
}

void BrickReader::corners(std::size_t field, const Stencil& s, std::array<double, 8>& out) {
  const std::int64_t size = volume_.brickSize();
  Index3 b0{}, b1{};
  for (int a = 0; a < 3; ++a) {
    b0[a] = s.lo[a] / size;
    b1[a] = s.hi[a] / size;
  }
  if (b0 == b1) { // the common case: one brick holds all eight
    const BrickData& data = brick(field, b0);
    const std::int64_t x0 = s.lo[0] - b0[0] * size, x1 = s.hi[0] - b0[0] * size;
    const std::int64_t y0 = s.lo[1] - b0[1] * size, y1 = s.hi[1] - b0[1] * size;
    const std::int64_t z0 = s.lo[2] - b0[2] * size, z1 = s.hi[2] - b0[2] * size;
    out[0] = data.value(x0, y0, z0);
    out[1] = data.value(x1, y0, z0);
    out[2] = data.value(x0, y1, z0);
    out[3] = data.value(x1, y1, z0);
    out[4] = data.value(x0, y0, z1);
    out[5] = data.value(x1, y0, z1);
    out[6] = data.value(x0, y1, z1);
    out[7] = data.value(x1, y1, z1);
    return;
  }
  for (int c = 0; c < 8; ++c) {
    const Index3 v{(c & 1) ? s.hi[0] : s.lo[0], (c & 2) ? s.hi[1] : s.lo[1], (c & 4) ? s.hi[2] : s.lo[2]};
    const Index3 b{v[0] / size, v[1] / size, v[2] / size};
    out[static_cast<std::size_t>(c)] = brick(field, b).value(v[0] - b[0] * size, v[1] - b[1] * size, v[2] - b[2] * size);
  }
}

FieldSample interpolate(BrickReader& reader, const LayerModel& layer, const Stencil& s) {
  std::array<double, 8> v{};
  reader.corners(layer.field, s, v);
  const double fx = s.fraction[0], fy = s.fraction[1], fz = s.fraction[2];
  bool allValid = true;
  for (double& x : v) {
    if (std::isnan(x) || (layer.missingValue && x == *layer.missingValue)) {
      x = std::numeric_limits<double>::quiet_NaN();
      allValid = false;
    } else if (std::isinf(x)) {
      // An infinite voxel would make the interpolation infinite or NaN (inf - inf); beyond its
      // end points the TF is constant, so the end value stands for it without changing alpha.
      x = x > 0.0 ? layer.infHigh : layer.infLow;
    }
  }
  double value = 0.0, weight = 0.0;
  if (allValid) {
    // Nested lerps a + f (b - a): equal corners give exactly their value (a constant field is
    // exactly constant, so its gradient is exactly zero).
    auto lerp = [](double a, double b, double f) { return a + f * (b - a); };
    const double c00 = lerp(v[0], v[1], fx), c10 = lerp(v[2], v[3], fx);
    const double c01 = lerp(v[4], v[5], fx), c11 = lerp(v[6], v[7], fx);
    value = lerp(lerp(c00, c10, fy), lerp(c01, c11, fy), fz);
    weight = 1.0;
  } else {
    // Missing voxels drop out and the rest are renormalised; `weight` then scales the
    // extinction, so the medium thins out smoothly towards a coastline instead of ending in a
    // hard edge (or a NaN).
    double sum = 0.0;
    for (int c = 0; c < 8; ++c) {
      if (std::isnan(v[static_cast<std::size_t>(c)])) continue;
      const double w = ((c & 1) ? fx : 1.0 - fx) * ((c & 2) ? fy : 1.0 - fy) * ((c & 4) ? fz : 1.0 - fz);
      sum += w * v[static_cast<std::size_t>(c)];
      weight += w;
    }
    if (!(weight > 0.0)) return {0.0, 0.0};
    value = sum / weight;
  }
  // Rounding may put a convex combination an ulp outside its corners; keep it inside them, which
  // the empty-brick test relies on (skipping must be exact).
  double lo = std::numeric_limits<double>::infinity(), hi = -lo;
  for (double x : v)
    if (!std::isnan(x)) {
      lo = std::min(lo, x);
      hi = std::max(hi, x);
    }
  return {std::clamp(value, lo, hi), std::min(weight, 1.0)};
}

} // namespace apbr::renderer::reference
