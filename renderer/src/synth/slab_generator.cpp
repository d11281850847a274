#include "synth/slab_generator.hpp"

#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <exception>
#include <thread>
#include <vector>

namespace apbr::renderer::synth {

namespace {

// An object's pose prepared for the voxel loop: centre in index units (the grid's origin is 0
// and its spacing isotropic), the rest in um as the shapes are.
struct VoxelPose {
  double centreI = 0.0;
  double centreJ = 0.0;
  double centreK = 0.0;
  float axisX = 0.0f;
  float axisY = 0.0f;
  float axisZ = 1.0f;
  float inverseStretch = 1.0f;
  float sqrtStretch = 1.0f;
  float bendRate = 0.0f;
  float offsetY = 0.0f;
  float offsetZ = 0.0f;
  float semiAxis = 0.0f;      // platelets
  float halfThickness = 0.0f; // platelets
  double boundVoxels = 0.0;
};

// The occupancy from a signed distance in voxels: 255 (1 - smoothstep) across [-w/2, w/2], the
// Hermite smoothstep so the field and its gradient are continuous at both ends of the band.
std::uint8_t occupancy(float distance) {
  constexpr float w = static_cast<float>(SceneModel::kTransitionVoxels);
  const float t = std::clamp(distance / w + 0.5f, 0.0f, 1.0f);
  const float value = 255.0f * (1.0f - t * t * (3.0f - 2.0f * t));
  return static_cast<std::uint8_t>(value + 0.5f);
}

class SceneSlabReader final : public SlabReader {
public:
  SceneSlabReader(std::shared_ptr<const SceneModel> model, ObjectKind kind, std::int64_t step, int threads)
      : model_(std::move(model)), kind_(kind), threads_(threads) {
    APBR_CHECK(threads_ >= 1, "a slab reader needs at least one thread");
    const double s = model_->spacing();
    double maxBound = 1.0;
    for (const PlacedObject& object : model_->objects(kind_)) {
      const ObjectPose p = model_->pose(kind_, object, static_cast<double>(step));
      VoxelPose v;
      v.centreI = p.centre.x / s;
      v.centreJ = p.centre.y / s;
      v.centreK = p.centre.z / s;
      v.axisX = static_cast<float>(p.axis.x);
      v.axisY = static_cast<float>(p.axis.y);
      v.axisZ = static_cast<float>(p.axis.z);
      v.inverseStretch = static_cast<float>(1.0 / p.stretch);
      v.sqrtStretch = static_cast<float>(std::sqrt(p.stretch));
      v.bendRate = static_cast<float>(p.bendRate);
      v.offsetY = static_cast<float>(p.radialOffset.x);
      v.offsetZ = static_cast<float>(p.radialOffset.y);
      v.semiAxis = static_cast<float>(object.semiAxis);
      v.halfThickness = static_cast<float>(object.halfThickness);
      // Half a voxel more, so rounding an interval's ends to voxel centres never cuts the band.
      v.boundVoxels = p.boundRadius / s + 0.5;
      maxBound = std::max(maxBound, v.boundVoxels);
      poses_.push_back(v);
    }
    // Bins about half a bounding radius wide: a row then meets few objects that miss it, and an
    // object is listed in about 25 bins of a slab it crosses.
    binSize_ = std::max<std::int64_t>(2, static_cast<std::int64_t>(std::ceil(0.5 * maxBound)));
  }

  ScalarType type() const override { return ScalarType::UInt8; }
  Index3 dims() const override { return model_->options().dims; }

  void readSlab(std::int64_t z0, std::int64_t count, std::span<std::byte> out) override {
    const Index3 d = dims();
    APBR_CHECK(z0 >= 0 && count >= 0 && z0 + count <= d[2], "slab outside the grid");
    APBR_CHECK(out.size() == static_cast<std::size_t>(d[0] * d[1] * count), "slab buffer of the wrong size");
    if (count == 0) return;
    const Bins bins = binObjects(z0, count);

    const std::int64_t rows = d[1] * count;
    const std::int64_t workers = std::min<std::int64_t>(threads_, rows);
    std::vector<std::exception_ptr> errors(static_cast<std::size_t>(workers));
    auto work = [&](std::int64_t worker) {
      try {
        std::vector<float> nearest(static_cast<std::size_t>(d[0]));
        const std::int64_t begin = rows * worker / workers;
        const std::int64_t end = rows * (worker + 1) / workers;
        for (std::int64_t row = begin; row < end; ++row) {
          const std::int64_t j = row % d[1];
          const std::int64_t k = z0 + row / d[1];
          auto* target = reinterpret_cast<std::uint8_t*>(out.data()) + row * d[0];
          fillRow(bins, z0, j, k, nearest, std::span<std::uint8_t>(target, static_cast<std::size_t>(d[0])));
        }
      } catch (...) {
        errors[static_cast<std::size_t>(worker)] = std::current_exception();
      }
    };
    {
      // Joins on every exit, so a failed thread start cannot leave a joinable thread behind
      // (whose destructor would terminate the process).
      struct JoinAll {
        std::vector<std::thread> threads;
        ~JoinAll() {
          for (std::thread& t : threads) t.join();
        }
      } pool;
      for (std::int64_t w = 1; w < workers; ++w) pool.threads.emplace_back(work, w);
      work(0);
    }
    for (const std::exception_ptr& e : errors)
      if (e) std::rethrow_exception(e);
  }

private:
  // A uniform grid over (y, z) of one slab, listing the objects whose bounding box meets each
  // cell (compressed rows: `first` has one entry per bin plus one). Bins span the whole x extent:
  // a row then needs one bin, and each object appears at most once per row.
  struct Bins {
    std::int64_t countY = 0;
    std::int64_t countZ = 0;
    std::vector<std::uint32_t> first;
    std::vector<std::uint32_t> objects;
  };

  Bins binObjects(std::int64_t z0, std::int64_t count) const {
    const Index3 d = dims();
    Bins bins;
    bins.countY = (d[1] + binSize_ - 1) / binSize_;
    bins.countZ = (count + binSize_ - 1) / binSize_;
    const std::size_t binCount = static_cast<std::size_t>(bins.countY * bins.countZ);
    bins.first.assign(binCount + 1, 0);

    // The bin ranges each object covers; objects wholly outside the slab cover none.
    auto range = [&](const VoxelPose& v, std::array<std::int64_t, 4>& r) {
      const std::int64_t kLow = std::max(z0, static_cast<std::int64_t>(std::ceil(v.centreK - v.boundVoxels)));
      const std::int64_t kHigh =
          std::min(z0 + count - 1, static_cast<std::int64_t>(std::floor(v.centreK + v.boundVoxels)));
      const std::int64_t jLow = std::max<std::int64_t>(0, static_cast<std::int64_t>(std::ceil(v.centreJ - v.boundVoxels)));
      const std::int64_t jHigh =
          std::min(d[1] - 1, static_cast<std::int64_t>(std::floor(v.centreJ + v.boundVoxels)));
      if (kLow > kHigh || jLow > jHigh) return false;
      r = {jLow / binSize_, jHigh / binSize_, (kLow - z0) / binSize_, (kHigh - z0) / binSize_};
      return true;
    };
    std::array<std::int64_t, 4> r{};
    for (const VoxelPose& v : poses_) {
      if (!range(v, r)) continue;
      for (std::int64_t bz = r[2]; bz <= r[3]; ++bz)
        for (std::int64_t by = r[0]; by <= r[1]; ++by) ++bins.first[static_cast<std::size_t>(bz * bins.countY + by) + 1];
    }
    for (std::size_t b = 0; b < binCount; ++b) bins.first[b + 1] += bins.first[b];
    bins.objects.resize(bins.first[binCount]);
    std::vector<std::uint32_t> fill(bins.first.begin(), bins.first.end() - 1);
    for (std::size_t o = 0; o < poses_.size(); ++o) {
      if (!range(poses_[o], r)) continue;
      for (std::int64_t bz = r[2]; bz <= r[3]; ++bz)
        for (std::int64_t by = r[0]; by <= r[1]; ++by)
          bins.objects[fill[static_cast<std::size_t>(bz * bins.countY + by)]++] = static_cast<std::uint32_t>(o);
    }
    return bins;
  }

  void fillRow(const Bins& bins, std::int64_t z0, std::int64_t j, std::int64_t k, std::vector<float>& nearest,
               std::span<std::uint8_t> out) const {
    const Index3 d = dims();
    const double s = model_->spacing();
    constexpr float halfWidth = 0.5f * static_cast<float>(SceneModel::kTransitionVoxels);
    // The lumen as a shape intersected with every object: max(object, wall) with the wall's
    // distance shifted by half the band, so voxels at or beyond the wall radius are exactly 0
    // while the cut stays as smooth as any other surface.
    const glm::dvec2 axis = model_->axis() / s;
    const double radius = std::hypot(static_cast<double>(j) - axis.x, static_cast<double>(k) - axis.y);
    const float wall = static_cast<float>(radius - model_->vesselRadius() / s) + halfWidth;
    if (wall >= halfWidth) {
      std::fill(out.begin(), out.end(), std::uint8_t{0});
      return;
    }
    std::fill(nearest.begin(), nearest.end(), halfWidth);

    const std::size_t bin = static_cast<std::size_t>(((k - z0) / binSize_) * bins.countY + j / binSize_);
    for (std::uint32_t b = bins.first[bin]; b < bins.first[bin + 1]; ++b) {
      const VoxelPose& v = poses_[bins.objects[b]];
      const double dj = static_cast<double>(j) - v.centreJ;
      const double dk = static_cast<double>(k) - v.centreK;
      const double left = v.boundVoxels * v.boundVoxels - dj * dj - dk * dk;
      if (left <= 0.0) continue;
      const double halfChord = std::sqrt(left);
      // Periodic images along x: every shift by the grid's length whose chord meets [0, dims x).
      const double length = static_cast<double>(d[0]);
      const auto firstImage = static_cast<std::int64_t>(std::ceil((-0.5 - v.centreI - halfChord) / length));
      const auto lastImage = static_cast<std::int64_t>(std::floor((length - 0.5 - v.centreI + halfChord) / length));
      for (std::int64_t image = firstImage; image <= lastImage; ++image) {
        const double centreI = v.centreI + static_cast<double>(image) * length;
        const std::int64_t iLow = std::max<std::int64_t>(0, static_cast<std::int64_t>(std::ceil(centreI - halfChord)));
        const std::int64_t iHigh =
            std::min(d[0] - 1, static_cast<std::int64_t>(std::floor(centreI + halfChord)));
        if (iLow > iHigh) continue;
        if (kind_ == ObjectKind::RedCell)
          spanDistances<ObjectKind::RedCell>(v, centreI, dj, dk, iLow, iHigh, nearest);
        else
          spanDistances<ObjectKind::Platelet>(v, centreI, dj, dk, iLow, iHigh, nearest);
      }
    }
    for (std::size_t i = 0; i < out.size(); ++i) out[i] = occupancy(std::max(nearest[i], wall));
  }

  // Signed distances (voxels) of one object along voxels [iLow, iHigh] of a row, folded into
  // `nearest` by min (the union of objects). The world-to-body map inverts SceneModel's forward
  // map: unbend (an x shift, constant along the row), unstretch, project on the axis. Along a row
  // that map is affine in i, so the voxels whose body point can lie within `cutoff` of the shape
  // (inside the cylinder |z| <= halfThickness + cutoff, r <= semiAxis + cutoff) form one interval,
  // found in closed form; voxels outside it would read "far" anyway. For a thin disc this skips
  // about half of its bounding sphere's voxels.
  template <ObjectKind kind>
  void spanDistances(const VoxelPose& v, double centreI, double dj, double dk, std::int64_t iLow,
                     std::int64_t iHigh, std::vector<float>& nearest) const {
    const float s = static_cast<float>(model_->spacing());
    const float inverseSpacing = 1.0f / s;
    const float qy = static_cast<float>(dj) * s;
    const float qz = static_cast<float>(dk) * s;
    const float bend = -v.bendRate * (2.0f * (v.offsetY * qy + v.offsetZ * qz) + qy * qy + qz * qz);
    const float by = qy * v.sqrtStretch;
    const float bz = qz * v.sqrtStretch;
    const float alongFromYZ = v.axisY * by + v.axisZ * bz;
    const float squaredYZ = by * by + bz * bz;
    if (!clipToBody(v, centreI, bend, alongFromYZ, squaredYZ, iLow, iHigh)) return;
    const ProfileDistanceTable& table = model_->redCellTable();
    for (std::int64_t i = iLow; i <= iHigh; ++i) {
      const float qx = static_cast<float>(static_cast<double>(i) - centreI) * s;
      const float bx = (qx - bend) * v.inverseStretch;
      const float along = v.axisX * bx + alongFromYZ;
      const float radial = std::sqrt(std::max(0.0f, bx * bx + squaredYZ - along * along));
      float distance;
      if constexpr (kind == ObjectKind::RedCell)
        distance = table.distance(radial, std::abs(along));
      else
        distance = ellipsoidDistance(radial, along, v.semiAxis, v.halfThickness);
      float& slot = nearest[static_cast<std::size_t>(i)];
      slot = std::min(slot, distance * inverseSpacing);
    }
  }

  // Narrows [iLow, iHigh] to the voxels whose body point is inside the cutoff-grown cylinder
  // around the shape; false if none is. With bx = a i + b and along = g i + e (affine in i), the
  // slab |along| <= H is an interval, and r^2 = bx^2 + yz^2 - along^2 <= Rc^2 is a quadratic with
  // leading coefficient a^2 (1 - axisX^2) >= 0, so another interval.
  bool clipToBody(const VoxelPose& v, double centreI, float bend, float alongFromYZ, float squaredYZ,
                  std::int64_t& iLow, std::int64_t& iHigh) const {
    const double s = model_->spacing();
    const double cut = model_->cutoff();
    const double halfHeight = static_cast<double>(v.halfThickness) + cut;
    const double reach = static_cast<double>(v.semiAxis) + cut;
    const double a = s * static_cast<double>(v.inverseStretch);
    const double b = (-centreI * s - static_cast<double>(bend)) * static_cast<double>(v.inverseStretch);
    const double g = static_cast<double>(v.axisX) * a;
    const double e = static_cast<double>(v.axisX) * b + static_cast<double>(alongFromYZ);
    double low = static_cast<double>(iLow);
    double high = static_cast<double>(iHigh);
    if (std::abs(g) > 1e-9 * a) {
      const double t1 = (-halfHeight - e) / g;
      const double t2 = (halfHeight - e) / g;
      low = std::max(low, std::min(t1, t2));
      high = std::min(high, std::max(t1, t2));
    } else if (std::abs(e) > halfHeight) {
      return false;
    }
    const double quadratic = a * a - g * g;
    const double linear = 2.0 * (a * b - g * e);
    const double constant = b * b - e * e + static_cast<double>(squaredYZ) - reach * reach;
    if (quadratic > 1e-9 * a * a) {
      const double discriminant = linear * linear - 4.0 * quadratic * constant;
      if (discriminant < 0.0) return false;
      const double root = std::sqrt(discriminant);
      low = std::max(low, (-linear - root) / (2.0 * quadratic));
      high = std::min(high, (-linear + root) / (2.0 * quadratic));
    } else if (constant > 0.0 && std::abs(linear) <= 1e-9 * a) {
      return false; // axis along x: r is constant along the row, and too large
    }
    // A hundredth of a voxel of slack covers the float rounding of the evaluation loop; a voxel
    // at the interval's end reads a distance of about the cutoff, which is occupancy 0 either way.
    iLow = std::max(iLow, static_cast<std::int64_t>(std::ceil(low - 0.01)));
    iHigh = std::min(iHigh, static_cast<std::int64_t>(std::floor(high + 0.01)));
    return iLow <= iHigh;
  }

  std::shared_ptr<const SceneModel> model_;
  ObjectKind kind_;
  int threads_;
  std::int64_t binSize_ = 2;
  std::vector<VoxelPose> poses_;
};

} // namespace

std::unique_ptr<SlabReader> makeSceneSlabReader(std::shared_ptr<const SceneModel> model, ObjectKind kind,
                                                std::int64_t step, int threads) {
  return std::make_unique<SceneSlabReader>(std::move(model), kind, step, threads);
}

} // namespace apbr::renderer::synth
