#include "synth/scene_model.hpp"

#include "apbr/renderer/errors.hpp"
#include "synth/counter_hash.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <numbers>

namespace apbr::renderer::synth {

namespace {

constexpr double kPi = std::numbers::pi;

// Deformation: elongation along the flow at full saturation (D -> 1). Red cells in strong shear
// stretch to about 1.4 times their diameter before tank-treading (Fischer 2004), so 0.4.
constexpr double kStretchAtSaturation = 0.4;
// Clearance between an object's outermost point at rest and the wall, in voxels: half a voxel
// keeps a resting cell's transition band inside the lumen.
constexpr double kWallGapVoxels = 0.5;
// Platelets: discs 2-3 um across and about 1 um thick (resting platelets are 0.5-1 um thick; the
// upper end keeps them resolved at the default 0.5 um voxel).
constexpr double kPlateletMinSemiAxis = 1.0;
constexpr double kPlateletMaxSemiAxis = 1.5;
constexpr double kPlateletHalfThickness = 0.5;
// Margination: red cells crowd the axis and push platelets into the cell-poor layer by the wall
// (Tilles & Eckstein 1987). This share of platelets is drawn in the outer quarter of the radius,
// the rest uniformly over the cross-section.
constexpr double kMarginatedShare = 0.7;
constexpr double kMarginalInnerRadius = 0.75;
// Random sequential placement gives up after this many candidates per wanted object: near its
// jamming density it rejects most candidates, and a bound keeps construction time linear in the
// object count (about 0.5 us a candidate). 200 reaches 0.199 of the default 0.2 at the default
// dims; narrow vessels fall further short, as real ones do (the Fahraeus effect); the shortfall
// is reported (SyntheticScene::placedHaematocrit).
constexpr std::int64_t kAttemptsPerObject = 200;

std::uint64_t seedOf(const SynthOptions& options) { return static_cast<std::uint64_t>(options.seed); }

// Jeffery's orbit of a spheroid of aspect ratio re (axis / diameter) in simple shear of rate g
// (Jeffery 1922): period T = 2 pi (re + 1/re) / g, and the in-plane angle of the symmetry axis is
// atan(re tan(2 pi t / T)): an oblate body lingers with its axis along the gradient (lying flat in
// the flow) and flips quickly through the edge-on position.
double jefferyMeanRate(double shearRate, double aspect) { return shearRate / (aspect + 1.0 / aspect); }

double jefferyAngle(double phase, double aspect) { return std::atan2(aspect * std::sin(phase), std::cos(phase)); }

// A conservative stand-in for an object's volume at step 0, for the overlap test: red cells as a
// centre sphere and a ring of eight spheres along the torus-like rim, platelets as their bounding
// sphere. Offsets are world-space, relative to the object's centre.
struct Sphere {
  glm::vec3 offset;
  float radius;
};

void clusterOf(ObjectKind kind, const PlacedObject& object, const ObjectPose& pose, std::vector<Sphere>& out) {
  out.clear();
  if (kind == ObjectKind::Platelet) {
    out.push_back({glm::vec3(0.0f), static_cast<float>(object.semiAxis)});
    return;
  }
  // Ring spheres as thick as the crest, tangent to the rim; eight overlap along the ring (their
  // spacing 2 (R - c) sin(pi / 8) is below 2c). The centre sphere covers the dimple, leaving a thin
  // uncovered annulus where the cell is thinnest: small overlaps there are allowed by design.
  const double ringRadius = object.halfThickness;
  const double ringDistance = object.semiAxis - ringRadius;
  const double centreRadius = 0.26 * object.semiAxis;
  out.push_back({glm::vec3(SceneModel::bodyToWorld(pose, glm::dvec3(0.0)) - pose.centre),
                 static_cast<float>(centreRadius)});
  for (int k = 0; k < 8; ++k) {
    const double a = 2.0 * kPi * k / 8.0;
    const glm::dvec3 body{ringDistance * std::cos(a), ringDistance * std::sin(a), 0.0};
    out.push_back({glm::vec3(SceneModel::bodyToWorld(pose, body) - pose.centre), static_cast<float>(ringRadius)});
  }
}

// A uniform grid over the lumen's bounding box (periodic in x) for the overlap test: a cell is at
// least two bounding radii wide, so two objects that can touch are in neighbouring cells.
class PlacementGrid {
public:
  PlacementGrid(double period, glm::dvec2 lowYZ, double extentYZ, double cellSize) : low_(lowYZ) {
    counts_[0] = std::max<std::int64_t>(1, static_cast<std::int64_t>(period / cellSize));
    counts_[1] = std::max<std::int64_t>(1, static_cast<std::int64_t>(extentYZ / cellSize));
    counts_[2] = counts_[1];
    cellX_ = period / static_cast<double>(counts_[0]);
    cellYZ_ = extentYZ / static_cast<double>(counts_[1]);
    cells_.resize(static_cast<std::size_t>(counts_[0] * counts_[1] * counts_[2]));
  }

  void insert(glm::dvec3 centre, std::uint32_t id) { cells_[linear(cellOf(centre))].push_back(id); }

  template <typename Visit> bool anyNear(glm::dvec3 centre, Visit&& visit) const {
    const std::array<std::int64_t, 3> c = cellOf(centre);
    // With fewer than three cells along x the periodic neighbours would repeat; visit each once.
    std::array<std::int64_t, 3> xs{};
    std::size_t xCount = 0;
    if (counts_[0] < 3) {
      for (std::int64_t x = 0; x < counts_[0]; ++x) xs[xCount++] = x;
    } else {
      for (std::int64_t dx = -1; dx <= 1; ++dx) xs[xCount++] = (c[0] + dx + counts_[0]) % counts_[0];
    }
    for (std::int64_t z = std::max<std::int64_t>(0, c[2] - 1); z <= std::min(counts_[2] - 1, c[2] + 1); ++z)
      for (std::int64_t y = std::max<std::int64_t>(0, c[1] - 1); y <= std::min(counts_[1] - 1, c[1] + 1); ++y)
        for (std::size_t xi = 0; xi < xCount; ++xi)
          for (std::uint32_t id : cells_[linear({xs[xi], y, z})])
            if (visit(id)) return true;
    return false;
  }

private:
  std::array<std::int64_t, 3> cellOf(glm::dvec3 p) const {
    auto clampIndex = [](double v, std::int64_t n) {
      return std::clamp<std::int64_t>(static_cast<std::int64_t>(std::floor(v)), 0, n - 1);
    };
    return {clampIndex(p.x / cellX_, counts_[0]), clampIndex((p.y - low_.x) / cellYZ_, counts_[1]),
            clampIndex((p.z - low_.y) / cellYZ_, counts_[2])};
  }
  std::size_t linear(const std::array<std::int64_t, 3>& c) const {
    return static_cast<std::size_t>((c[2] * counts_[1] + c[1]) * counts_[0] + c[0]);
  }

  glm::dvec2 low_;
  std::array<std::int64_t, 3> counts_{};
  double cellX_ = 1.0;
  double cellYZ_ = 1.0;
  std::vector<std::vector<std::uint32_t>> cells_;
};

} // namespace

SceneModel::SceneModel(const SynthOptions& options)
    : options_(options),
      cutoff_(0.5 * kTransitionVoxels * options.spacing),
      // The occupancy's outer cutoff is in world um; the table must reach at least that far.
      table_(profile_, 0.5 * kTransitionVoxels * options.spacing) {
  const double s = options_.spacing;
  const Index3& dims = options_.dims;
  period_ = s * static_cast<double>(dims[0]);
  gridStartX_ = -0.5 * s;
  axis_ = {s * 0.5 * static_cast<double>(dims[1] - 1), s * 0.5 * static_cast<double>(dims[2] - 1)};
  vesselRadius_ = s * (0.5 * static_cast<double>(std::min(dims[1], dims[2])) - 1.0);
  maxSpeed_ = options_.flowSpeed * s;
  targetRedCells_ = static_cast<std::size_t>(std::llround(options_.haematocrit * lumenVolume() / redCellVolume()));
  placeObjects();
}

double SceneModel::lumenVolume() const { return kPi * vesselRadius_ * vesselRadius_ * period_; }

double SceneModel::axialSpeed(double radius) const {
  if (radius >= vesselRadius_) return 0.0;
  return maxSpeed_ * (1.0 - (radius * radius) / (vesselRadius_ * vesselRadius_));
}

double SceneModel::shearRate(double radius) const {
  // |du/dr| of the Poiseuille profile: 2 u_max r / R^2.
  return 2.0 * maxSpeed_ * std::min(radius, vesselRadius_) / (vesselRadius_ * vesselRadius_);
}

void SceneModel::completeFrame(glm::dvec3 axis, glm::dvec3& b1, glm::dvec3& b2) {
  // Pick the world axis least aligned with `axis` as the seed, so the cross product never degenerates.
  const glm::dvec3 a = glm::abs(axis);
  const glm::dvec3 seed = (a.x <= a.y && a.x <= a.z) ? glm::dvec3(1, 0, 0)
                          : (a.y <= a.z)              ? glm::dvec3(0, 1, 0)
                                                      : glm::dvec3(0, 0, 1);
  b1 = glm::normalize(glm::cross(seed, axis));
  b2 = glm::cross(axis, b1);
}

glm::dvec3 SceneModel::bodyToWorld(const ObjectPose& pose, glm::dvec3 body) {
  glm::dvec3 b1;
  glm::dvec3 b2;
  completeFrame(pose.axis, b1, b2);
  glm::dvec3 q = body.x * b1 + body.y * b2 + body.z * pose.axis;
  // Stretch along the flow (volume-preserving), then bend: the inverse of the generator's map.
  q.x *= pose.stretch;
  const double shrink = 1.0 / std::sqrt(pose.stretch);
  q.y *= shrink;
  q.z *= shrink;
  const glm::dvec2 qyz{q.y, q.z};
  q.x += -pose.bendRate * (2.0 * glm::dot(pose.radialOffset, qyz) + glm::dot(qyz, qyz));
  return pose.centre + q;
}

ObjectPose SceneModel::pose(ObjectKind kind, const PlacedObject& object, double step) const {
  ObjectPose p;
  const double r = object.radius;
  const glm::dvec3 radial{0.0, std::cos(object.azimuth), std::sin(object.azimuth)};
  const glm::dvec3 azimuthal{0.0, -std::sin(object.azimuth), std::cos(object.azimuth)}; // e_x x e_r
  const glm::dvec3 flow{1.0, 0.0, 0.0};

  // Advection with the Poiseuille profile, periodic in x so the scene lasts any number of steps.
  p.axialSpeed = axialSpeed(r);
  double x = std::fmod(object.x0 + p.axialSpeed * step, period_);
  if (x < 0.0) x += period_;
  p.radialOffset = r * glm::dvec2(radial.y, radial.z);
  p.centre = {gridStartX_ + x, axis_.x + p.radialOffset.x, axis_.y + p.radialOffset.y};

  // Tumbling: the flow's vorticity at the centre points along +e_theta (u decreases with r), so
  // the symmetry axis turns about e_theta, from e_r towards -e_x, on its Jeffery orbit.
  p.shearRate = shearRate(r);
  const double aspect = object.halfThickness / object.semiAxis;
  p.tumbleRate = jefferyMeanRate(p.shearRate, aspect);
  const double phi = jefferyAngle(object.jefferyPhase + p.tumbleRate * step, aspect);
  const double tiltCosine = std::sqrt(std::max(0.0, 1.0 - object.tiltSine * object.tiltSine));
  p.axis = glm::normalize(tiltCosine * (std::cos(phi) * radial - std::sin(phi) * flow) + object.tiltSine * azimuthal);

  if (kind == ObjectKind::RedCell) {
    // Deformation from the capillary number Ca = (relaxation time) x (shear rate), saturating as
    // a Taylor deformation parameter D = Ca / (1 + Ca): smooth, 0 on the axis, growing to the wall.
    const double capillary = options_.deformability * p.shearRate;
    p.deformation = capillary / (1.0 + capillary);
    p.stretch = 1.0 + kStretchAtSaturation * p.deformation;
    // Bend: the membrane is displaced by the flow relative to the centre over the relaxation
    // time: u(c + q) - u(c) = -(u_max / R^2)(2 c.q + |q|^2). Near the axis that is quadratic (a
    // parachute: the centre leads, the rim trails); off the axis the linear shear term dominates
    // (a slipper). It saturates like the stretch, with the capillary number of the whole velocity
    // difference across the cell, Cb = relaxation x (u_max / R^2)(2 r + a) (shear plus the
    // profile's curvature): the rim's displacement a Cb / (1 + Cb) stays below the cell radius a
    // even on the axis, where the shear, and so Ca, is zero.
    const double curvature = maxSpeed_ / (vesselRadius_ * vesselRadius_);
    const double bendCapillary = options_.deformability * curvature * (2.0 * r + object.semiAxis);
    p.bendRate = options_.deformability / (1.0 + bendCapillary) * curvature;
  }

  // Bounding sphere: everything within `cutoff` of the body is within semiAxis + cutoff of its
  // centre in body space; the stretch lengthens that by at most `stretch`, the bend shifts along x
  // by at most its value at that radius.
  const double reach = object.semiAxis + cutoff_;
  p.boundRadius = p.stretch * reach + p.bendRate * (2.0 * r * reach + reach * reach);
  return p;
}

void SceneModel::placeObjects() {
  const std::uint64_t seed = seedOf(options_);
  const double s = options_.spacing;
  const double gap = kWallGapVoxels * s;
  const std::size_t wantedPlatelets =
      static_cast<std::size_t>(std::llround(options_.plateletsPerRedCell * static_cast<double>(targetRedCells_)));

  // The largest bounding radius any object can have: the stretch grows with r, and the bend's
  // reach is monotonic in r (its derivative has one sign for all r), so the two ends bound it.
  const double redCellMaxRadius = vesselRadius_ - profile_.radius - gap;
  const double redCellHalfThickness = 0.5 * profile_.maxThickness();
  double maxBound = kPlateletMaxSemiAxis + cutoff_;
  if (redCellMaxRadius > 0.0) {
    PlacedObject probe;
    probe.semiAxis = profile_.radius;
    probe.halfThickness = redCellHalfThickness;
    const ObjectPose inner = pose(ObjectKind::RedCell, probe, 0.0);
    probe.radius = redCellMaxRadius;
    const ObjectPose outer = pose(ObjectKind::RedCell, probe, 0.0);
    const double reach = profile_.radius + cutoff_;
    const double bendReach = std::max(inner.boundRadius - inner.stretch * reach, outer.boundRadius - outer.stretch * reach);
    maxBound = std::max(maxBound, outer.stretch * reach + bendReach);
  }
  PlacementGrid grid(period_, axis_ - glm::dvec2(vesselRadius_), 2.0 * vesselRadius_, 2.0 * maxBound);

  struct Placed {
    glm::dvec3 centre; // x in [0, period)
    double bound;
    std::size_t firstSphere;
    std::size_t sphereCount;
  };
  std::vector<Placed> placed;
  std::vector<Sphere> spheres;
  std::vector<Sphere> candidate;

  auto tryPlace = [&](ObjectKind kind, const PlacedObject& object) {
    const ObjectPose p = pose(kind, object, 0.0);
    clusterOf(kind, object, p, candidate);
    const glm::dvec3 centre{p.centre.x - gridStartX_, p.centre.y, p.centre.z};
    const bool overlaps = grid.anyNear(centre, [&](std::uint32_t id) {
      const Placed& other = placed[id];
      glm::dvec3 d = centre - other.centre;
      d.x -= period_ * std::round(d.x / period_); // nearest periodic image
      const double reach = p.boundRadius + other.bound;
      if (glm::dot(d, d) >= reach * reach) return false;
      for (const Sphere& a : candidate) {
        // Skip the other's spheres when this one cannot reach its bounding sphere at all.
        const glm::dvec3 fromOther = d + glm::dvec3(a.offset);
        const double reachOther = other.bound + static_cast<double>(a.radius);
        if (glm::dot(fromOther, fromOther) >= reachOther * reachOther) continue;
        for (std::size_t k = 0; k < other.sphereCount; ++k) {
          const Sphere& b = spheres[other.firstSphere + k];
          const glm::dvec3 between = fromOther - glm::dvec3(b.offset);
          const double touch = static_cast<double>(a.radius) + static_cast<double>(b.radius);
          if (glm::dot(between, between) < touch * touch) return true;
        }
      }
      return false;
    });
    if (overlaps) return false;
    grid.insert(centre, static_cast<std::uint32_t>(placed.size()));
    placed.push_back({centre, p.boundRadius, spheres.size(), candidate.size()});
    spheres.insert(spheres.end(), candidate.begin(), candidate.end());
    return true;
  };

  // Candidate k of each kind draws its values from keys (seed, k, purpose); red cells use even
  // object ids and platelets odd ones, so the two streams never share a key.
  auto uniform = [&](ObjectKind kind, std::int64_t k, Purpose purpose) {
    const std::uint64_t id = 2 * static_cast<std::uint64_t>(k) + (kind == ObjectKind::Platelet ? 1 : 0);
    return unitUniform(seed, id, purpose);
  };
  auto drawCommon = [&](ObjectKind kind, std::int64_t k, PlacedObject& o) {
    o.x0 = period_ * uniform(kind, k, Purpose::PositionX);
    o.azimuth = 2.0 * kPi * uniform(kind, k, Purpose::Azimuth);
    o.jefferyPhase = 2.0 * kPi * uniform(kind, k, Purpose::JefferyPhase);
    // sin(tilt) uniform in [-1, 1]: together with the uniform phase, axes cover the sphere evenly.
    o.tiltSine = 2.0 * uniform(kind, k, Purpose::TiltSine) - 1.0;
  };

  if (redCellMaxRadius > 0.0) {
    const std::int64_t attempts = kAttemptsPerObject * static_cast<std::int64_t>(targetRedCells_);
    for (std::int64_t k = 0; k < attempts && redCells_.size() < targetRedCells_; ++k) {
      PlacedObject o;
      drawCommon(ObjectKind::RedCell, k, o);
      // Area-uniform over the disc the centres may occupy.
      o.radius = redCellMaxRadius * std::sqrt(uniform(ObjectKind::RedCell, k, Purpose::Radius));
      o.semiAxis = profile_.radius;
      o.halfThickness = redCellHalfThickness;
      if (tryPlace(ObjectKind::RedCell, o)) redCells_.push_back(o);
    }
  }

  const std::int64_t plateletAttempts = kAttemptsPerObject * static_cast<std::int64_t>(wantedPlatelets);
  for (std::int64_t k = 0; k < plateletAttempts && platelets_.size() < wantedPlatelets; ++k) {
    PlacedObject o;
    drawCommon(ObjectKind::Platelet, k, o);
    o.semiAxis = kPlateletMinSemiAxis +
                 (kPlateletMaxSemiAxis - kPlateletMinSemiAxis) * uniform(ObjectKind::Platelet, k, Purpose::Size);
    o.halfThickness = kPlateletHalfThickness;
    const double maxRadius = vesselRadius_ - o.semiAxis - gap;
    if (maxRadius <= 0.0) continue;
    const bool marginated = uniform(ObjectKind::Platelet, k, Purpose::Margination) < kMarginatedShare;
    const double inner = marginated ? kMarginalInnerRadius : 0.0;
    // Area-uniform over the annulus [inner, 1] x maxRadius.
    o.radius = maxRadius * std::sqrt(inner * inner + (1.0 - inner * inner) * uniform(ObjectKind::Platelet, k, Purpose::Radius));
    if (tryPlace(ObjectKind::Platelet, o)) platelets_.push_back(o);
  }
}

} // namespace apbr::renderer::synth
