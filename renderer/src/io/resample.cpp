// Non-uniform axes: given sample positions along an axis, either resample linearly onto a uniform
// axis (streaming: a z-resampled slice needs only the two input slices around it) or reject.
#include "io/volume_base.hpp"

#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <sstream>

namespace apbr::renderer::io {

namespace {

// A uniform axis may be at most this many times finer than the input axis: the smallest input
// gap sets the output spacing, and one tiny gap should not explode the grid.
constexpr std::int64_t kMaxRefinement = 8;

// Output sample o takes input samples lower[o] and lower[o] + 1 with weights 1 - weight[o] and
// weight[o]; weight 0 or 1 means one input sample only (exactly, even next to a missing one).
struct AxisMap {
  std::vector<std::int64_t> lower;
  std::vector<double> weight;
  std::int64_t size() const { return static_cast<std::int64_t>(lower.size()); }
};

AxisMap identityMap(std::int64_t n) {
  AxisMap map;
  for (std::int64_t i = 0; i < n; ++i) {
    map.lower.push_back(i);
    map.weight.push_back(0.0);
  }
  return map;
}

float blend(float a, float b, double w) {
  if (w == 0.0) return a;
  if (w == 1.0) return b;
  if (std::isnan(a) || std::isnan(b)) return std::numeric_limits<float>::quiet_NaN(); // next to a missing sample
  return static_cast<float>(a + w * (static_cast<double>(b) - a));
}

class ResampledVolume;

class ResampledSlabReader final : public SlabReader {
public:
  ResampledSlabReader(const ResampledVolume& volume, std::unique_ptr<SlabReader> inner)
      : volume_(volume), inner_(std::move(inner)) {}
  ScalarType type() const override;
  Index3 dims() const override;
  void readSlab(std::int64_t z0, std::int64_t count, std::span<std::byte> out) override;

private:
  const std::vector<float>& slice(std::int64_t z); // input slice z, resampled in x and y

  const ResampledVolume& volume_;
  std::unique_ptr<SlabReader> inner_;
  struct CachedSlice {
    std::int64_t z = -1;
    std::vector<float> values;
  };
  std::array<CachedSlice, 2> cache_; // the two input slices around the current output slice
  std::int64_t nextInner_ = 0;        // inner slabs must be read with increasing z
  std::vector<std::byte> raw_;
  std::vector<float> row_;
};

class ResampledVolume final : public VolumeBase {
public:
  ResampledVolume(std::unique_ptr<VolumeBase> inner, VolumeDescription description, std::array<AxisMap, 3> maps,
                  bool resampling)
      : inner_(std::move(inner)), description_(std::move(description)), maps_(std::move(maps)), resampling_(resampling) {}

  const VolumeDescription& description() const override { return description_; }
  MissingCounts missingCounts() const override { return inner_->missingCounts(); }
  std::vector<std::string> readingNotes() const override { return inner_->readingNotes(); }
  std::unique_ptr<SlabReader> openStep(std::int64_t step) override {
    if (!resampling_) return inner_->openStep(step); // only spacing and origin changed
    return std::make_unique<ResampledSlabReader>(*this, inner_->openStep(step));
  }

  const VolumeDescription& innerDescription() const { return inner_->description(); }
  const AxisMap& map(int axis) const { return maps_[static_cast<std::size_t>(axis)]; }

private:
  std::unique_ptr<VolumeBase> inner_;
  VolumeDescription description_;
  std::array<AxisMap, 3> maps_;
  bool resampling_;
};

ScalarType ResampledSlabReader::type() const { return ScalarType::Float32; }
Index3 ResampledSlabReader::dims() const { return volume_.description().grid.dims; }

const std::vector<float>& ResampledSlabReader::slice(std::int64_t z) {
  for (auto& c : cache_)
    if (c.z == z) return c.values;
  APBR_CHECK(z >= nextInner_, "resampler needs an input slice it has passed");
  const VolumeDescription& in = volume_.innerDescription();
  const std::int64_t nx = in.grid.dims[0], ny = in.grid.dims[1];
  // Skipped input slices (a coarser output) are read and dropped: the inner reader only goes forward.
  raw_.resize(static_cast<std::size_t>(nx * ny) * bytesPerVoxel(in.type));
  std::int64_t at = nextInner_;
  for (; at <= z; ++at) inner_->readSlab(at, 1, raw_);
  nextInner_ = at;
  std::vector<float> values(static_cast<std::size_t>(nx * ny));
  for (std::size_t i = 0; i < values.size(); ++i) {
    double v = decodeVoxel(in.type, raw_.data() + i * bytesPerVoxel(in.type));
    if (in.missingValue && v == *in.missingValue) v = std::numeric_limits<double>::quiet_NaN();
    values[i] = static_cast<float>(v);
  }
  // Resample along x, then y, within the slice.
  const AxisMap& mx = volume_.map(0);
  const AxisMap& my = volume_.map(1);
  std::vector<float> alongX(static_cast<std::size_t>(mx.size() * ny));
  for (std::int64_t y = 0; y < ny; ++y)
    for (std::int64_t x = 0; x < mx.size(); ++x) {
      const auto lo = static_cast<std::size_t>(y * nx + mx.lower[static_cast<std::size_t>(x)]);
      const double w = mx.weight[static_cast<std::size_t>(x)];
      alongX[static_cast<std::size_t>(y * mx.size() + x)] = blend(values[lo], w > 0.0 ? values[lo + 1] : values[lo], w);
    }
  std::vector<float> result(static_cast<std::size_t>(mx.size() * my.size()));
  for (std::int64_t y = 0; y < my.size(); ++y) {
    const std::int64_t lo = my.lower[static_cast<std::size_t>(y)];
    const double w = my.weight[static_cast<std::size_t>(y)];
    for (std::int64_t x = 0; x < mx.size(); ++x) {
      const float a = alongX[static_cast<std::size_t>(lo * mx.size() + x)];
      const float b = w > 0.0 ? alongX[static_cast<std::size_t>((lo + 1) * mx.size() + x)] : a;
      result[static_cast<std::size_t>(y * mx.size() + x)] = blend(a, b, w);
    }
  }
  // Replace the older of the two cached slices.
  CachedSlice& victim = cache_[0].z < cache_[1].z ? cache_[0] : cache_[1];
  victim.z = z;
  victim.values = std::move(result);
  return victim.values;
}

void ResampledSlabReader::readSlab(std::int64_t z0, std::int64_t count, std::span<std::byte> out) {
  const Index3 d = dims();
  APBR_CHECK(z0 >= 0 && count >= 0 && z0 + count <= d[2], "slab outside the grid");
  const auto sliceVoxels = static_cast<std::size_t>(d[0] * d[1]);
  APBR_CHECK(out.size() == sliceVoxels * static_cast<std::size_t>(count) * sizeof(float), "slab buffer has the wrong size");
  const AxisMap& mz = volume_.map(2);
  row_.resize(sliceVoxels);
  for (std::int64_t k = 0; k < count; ++k) {
    const auto z = static_cast<std::size_t>(z0 + k);
    const std::int64_t lo = mz.lower[z];
    const double w = mz.weight[z];
    const std::vector<float>& a = slice(lo);
    if (w > 0.0) {
      // Loading lo + 1 evicts the older cached slice, which is below lo (lower[] never
      // decreases), so `a` stays valid.
      const std::vector<float>& b = slice(lo + 1);
      for (std::size_t i = 0; i < sliceVoxels; ++i) row_[i] = blend(a[i], b[i], w);
    } else {
      row_ = a;
    }
    std::memcpy(out.data() + static_cast<std::size_t>(k) * sliceVoxels * sizeof(float), row_.data(),
                sliceVoxels * sizeof(float));
  }
}

} // namespace

std::unique_ptr<VolumeBase> applyAxisPositions(std::unique_ptr<VolumeBase> volume, const ReadOptions& options) {
  bool any = false;
  for (const auto& p : options.axisPositions) any = any || !p.empty();
  if (!any) return volume;
  const VolumeDescription& in = volume->description();
  VolumeDescription out = in;
  std::array<AxisMap, 3> maps;
  bool resampling = false;
  for (int a = 0; a < 3; ++a) {
    const auto& positions = options.axisPositions[static_cast<std::size_t>(a)];
    const std::int64_t n = in.grid.dims[a];
    maps[static_cast<std::size_t>(a)] = identityMap(n);
    if (positions.empty()) continue;
    const std::string axis(1, "xyz"[a]);
    if (static_cast<std::int64_t>(positions.size()) != n)
      throw RequestError("axis " + axis + " positions: " + std::to_string(positions.size()) + " given, but " + in.source +
                         " has " + std::to_string(n) + " samples along " + axis);
    for (std::size_t i = 0; i < positions.size(); ++i) {
      if (!std::isfinite(positions[i])) throw RequestError("axis " + axis + " positions must be finite");
      if (i > 0 && !(positions[i] > positions[i - 1])) throw RequestError("axis " + axis + " positions must increase");
    }
    out.grid.origin[a] = positions.front();
    if (n == 1) continue;
    double minGap = std::numeric_limits<double>::infinity(), maxGap = 0.0;
    for (std::size_t i = 1; i < positions.size(); ++i) {
      minGap = std::min(minGap, positions[i] - positions[i - 1]);
      maxGap = std::max(maxGap, positions[i] - positions[i - 1]);
    }
    const double span = positions.back() - positions.front();
    const double mean = span / static_cast<double>(n - 1);
    if (maxGap - minGap <= 1e-6 * mean) {
      out.grid.spacing[a] = mean;
      out.notes.push_back(in.source + ": axis " + axis + " positions are uniform: spacing " + formatNumber(mean) + ", origin " +
                          formatNumber(positions.front()));
      continue;
    }
    const std::string shape = std::to_string(n) + " positions from " + formatNumber(positions.front()) + " to " +
                              formatNumber(positions.back()) + ", gaps " + formatNumber(minGap) + " to " + formatNumber(maxGap);
    if (options.nonUniform == NonUniformAxis::Reject)
      throw DataError(in.source + ": axis " + axis + " is non-uniform (" + shape +
                      "); rejected as asked (--non-uniform reject); use resample to interpolate onto a uniform axis");
    const std::int64_t wanted = static_cast<std::int64_t>(std::llround(span / minGap)) + 1;
    const std::int64_t count = std::min(wanted, kMaxRefinement * n);
    const double step = span / static_cast<double>(count - 1);
    AxisMap map;
    std::size_t i = 0;
    for (std::int64_t o = 0; o < count; ++o) {
      const double q = o == count - 1 ? positions.back() : positions.front() + static_cast<double>(o) * step;
      while (i + 2 < positions.size() && positions[i + 1] <= q) ++i;
      double w = (q - positions[i]) / (positions[i + 1] - positions[i]);
      // An output sample that lands on an input sample takes it exactly.
      if (std::abs(w) < 1e-9) w = 0.0;
      if (std::abs(w - 1.0) < 1e-9) w = 1.0;
      w = std::clamp(w, 0.0, 1.0);
      if (w == 1.0) { // use sample i + 1 alone
        map.lower.push_back(static_cast<std::int64_t>(i + 1));
        map.weight.push_back(0.0);
      } else {
        map.lower.push_back(static_cast<std::int64_t>(i));
        map.weight.push_back(w);
      }
    }
    maps[static_cast<std::size_t>(a)] = std::move(map);
    out.grid.dims[a] = count;
    out.grid.spacing[a] = step;
    resampling = true;
    out.notes.push_back(in.source + ": axis " + axis + " is non-uniform (" + shape + "); resampled linearly to " +
                        std::to_string(count) + " samples at spacing " + formatNumber(step) +
                        (count < wanted ? " (the smallest gap asked for " + std::to_string(wanted) + ", capped at " +
                                              std::to_string(kMaxRefinement) + "x the input samples)"
                                        : std::string()) +
                        " (a sample between a valid and a missing one is missing)");
  }
  if (resampling) {
    out.type = ScalarType::Float32;
    out.missingValue.reset();
    if (in.type != ScalarType::Float32)
      out.notes.push_back(in.source + ": " + std::string(scalarTypeName(in.type)) + " voxels converted to float32 for resampling" +
                          (in.missingValue ? " (the missing value " + formatNumber(*in.missingValue) + " becomes NaN)" : ""));
  }
  return std::make_unique<ResampledVolume>(std::move(volume), std::move(out), std::move(maps), resampling);
}

} // namespace apbr::renderer::io
