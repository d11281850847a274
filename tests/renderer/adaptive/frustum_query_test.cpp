#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/frustum.hpp"

#include <glm/gtc/matrix_transform.hpp>
#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <map>
#include <random>
#include <vector>

using namespace apbr::renderer;

namespace {

// ---- An independent model of the view volume, from the camera's own definition (camera.hpp:
// near and far planes perpendicular to the view direction, the image plane's half height
// tan(fov / 2) at distance 1 or orthoHeight / 2), not from its matrices.

struct View {
  glm::dvec3 eye, forward, right, up;
  double nearPlane, farPlane, aspect;
  bool perspective;
  double tanY, halfHeight; // perspective, orthographic

  View(const Camera& c, double imageAspect)
      : eye(c.eye), nearPlane(c.nearPlane), farPlane(c.farPlane), aspect(imageAspect),
        perspective(c.projection == Projection::Perspective), tanY(std::tan(glm::radians(c.fovYDegrees) * 0.5)),
        halfHeight(0.5 * c.orthoHeight) {
    forward = glm::normalize(c.target - c.eye);
    right = glm::normalize(glm::cross(forward, c.up));
    up = glm::cross(right, forward);
  }
  // Half width and height of the view at depth d.
  double halfY(double d) const { return perspective ? d * tanY : halfHeight; }
  double halfX(double d) const { return halfY(d) * aspect; }

  /// The brute force: does a point project inside the image and the depth range?
  bool sees(const glm::dvec3& p) const {
    const glm::dvec3 v = p - eye;
    const double d = glm::dot(v, forward);
    if (d < nearPlane || d > farPlane) return false;
    return std::abs(glm::dot(v, right)) <= halfX(d) && std::abs(glm::dot(v, up)) <= halfY(d);
  }

  /// World-space planes (n, dist), n . p + dist >= 0 inside: near, far, then the four sides.
  std::vector<glm::dvec4> planes() const {
    std::vector<glm::dvec4> out;
    auto plane = [&](const glm::dvec3& n, double dist) {
      const double l = glm::length(n);
      out.emplace_back(n / l, dist / l);
    };
    plane(forward, -glm::dot(forward, eye) - nearPlane);
    plane(-forward, glm::dot(forward, eye) + farPlane);
    for (double s : {1.0, -1.0}) {
      if (perspective) { // the side planes pass through the eye
        const glm::dvec3 nx = forward * (tanY * aspect) - s * right, ny = forward * tanY - s * up;
        plane(nx, -glm::dot(nx, eye));
        plane(ny, -glm::dot(ny, eye));
      } else {
        plane(-s * right, s * glm::dot(right, eye) + halfHeight * aspect);
        plane(-s * up, s * glm::dot(up, eye) + halfHeight);
      }
    }
    return out;
  }

  std::vector<glm::dvec3> corners() const {
    std::vector<glm::dvec3> out;
    for (double d : {nearPlane, farPlane})
      for (double sy : {-1.0, 1.0})
        for (double sx : {-1.0, 1.0}) out.push_back(eye + d * forward + sx * halfX(d) * right + sy * halfY(d) * up);
    return out;
  }
};

// ---- An exact intersection test of another kind than the separating axes: clip every face of
// the (world-space) box by the frustum's planes; if nothing is left of any face, the two
// convex bodies meet only if the frustum lies inside the box, which one frustum corner decides.
// `slack` moves every plane outward (> 0) or inward (< 0).

using Polygon = std::vector<glm::dvec3>;

Polygon clip(const Polygon& polygon, const glm::dvec4& plane, double slack) {
  Polygon out;
  for (std::size_t i = 0; i < polygon.size(); ++i) {
    const glm::dvec3& a = polygon[i];
    const glm::dvec3& b = polygon[(i + 1) % polygon.size()];
    const double da = glm::dot(glm::dvec3(plane), a) + plane.w + slack;
    const double db = glm::dot(glm::dvec3(plane), b) + plane.w + slack;
    if (da >= 0.0) out.push_back(a);
    if ((da >= 0.0) != (db >= 0.0)) out.push_back(a + (b - a) * (da / (da - db)));
  }
  return out;
}

bool clipIntersects(const View& view, const glm::dmat4& worldFromIndex, const IndexBox& box, double slack) {
  const std::vector<glm::dvec4> planes = view.planes();
  auto world = [&](double x, double y, double z) { return glm::dvec3(worldFromIndex * glm::dvec4(x, y, z, 1.0)); };
  const glm::dvec3 lo = box.lo, hi = box.hi;
  for (int axis = 0; axis < 3; ++axis)
    for (double side : {lo[axis], hi[axis]}) {
      const int u = (axis + 1) % 3, v = (axis + 2) % 3;
      Polygon face;
      for (int k = 0; k < 4; ++k) {
        glm::dvec3 p;
        p[axis] = side;
        p[u] = (k == 1 || k == 2) ? hi[u] : lo[u];
        p[v] = (k >= 2) ? hi[v] : lo[v];
        face.push_back(world(p.x, p.y, p.z));
      }
      for (const glm::dvec4& plane : planes) face = clip(face, plane, slack);
      if (!face.empty()) return true;
    }
  const glm::dvec3 c = glm::dvec3(glm::inverse(worldFromIndex) * glm::dvec4(view.corners()[0], 1.0));
  return glm::all(glm::greaterThanEqual(c, lo)) && glm::all(glm::lessThanEqual(c, hi));
}

// ---- Random scenes.

glm::dvec3 randomUnit(std::mt19937_64& rng) {
  std::normal_distribution<double> n;
  glm::dvec3 v;
  do v = {n(rng), n(rng), n(rng)};
  while (glm::length(v) < 1e-3);
  return glm::normalize(v);
}

struct Scene {
  GridGeometry grid;
  BrickGrid bricks;
  Camera camera;
  int width = 0, height = 0;
};

Scene randomScene(std::mt19937_64& rng) {
  auto uniform = [&](double a, double b) { return std::uniform_real_distribution<double>(a, b)(rng); };
  auto integer = [&](std::int64_t a, std::int64_t b) { return std::uniform_int_distribution<std::int64_t>(a, b)(rng); };
  Scene s;
  // 1 to 5 bricks per axis of 3 to 12 voxels, the last one often partial.
  s.bricks.brickSize = integer(3, 12);
  for (std::size_t a = 0; a < 3; ++a)
    s.grid.dims[a] = (integer(1, 5) - 1) * s.bricks.brickSize + integer(1, s.bricks.brickSize);
  s.bricks.dims = s.grid.dims;
  s.grid.spacing = {uniform(0.3, 2.0), uniform(0.3, 2.0), uniform(0.3, 2.0)};
  s.grid.origin = {uniform(-10, 10), uniform(-10, 10), uniform(-10, 10)};
  s.grid.transform = glm::rotate(glm::dmat4(1.0), uniform(0.0, 6.3), randomUnit(rng));
  if (integer(0, 3) == 0) { // a sheared grid: its bricks are parallelepipeds in world space
    glm::dmat4 shear(1.0);
    shear[1][0] = uniform(-0.8, 0.8);
    shear[2][1] = uniform(-0.8, 0.8);
    s.grid.transform = s.grid.transform * shear;
  }
  s.grid.transform[3] = glm::dvec4(uniform(-5, 5), uniform(-5, 5), uniform(-5, 5), 1.0);

  glm::dvec3 lo, hi;
  s.grid.worldBounds(lo, hi);
  const glm::dvec3 centre = 0.5 * (lo + hi);
  const double radius = 0.5 * glm::length(hi - lo);
  Camera& c = s.camera;
  if (integer(0, 2) == 0) { // inside the volume, looking anywhere
    const glm::dvec3 index = {uniform(-0.5, s.grid.dims[0] - 0.5), uniform(-0.5, s.grid.dims[1] - 0.5),
                              uniform(-0.5, s.grid.dims[2] - 0.5)};
    c.eye = glm::dvec3(s.grid.worldFromIndex() * glm::dvec4(index, 1.0));
    c.target = c.eye + randomUnit(rng);
  } else { // outside, looking near the volume (sometimes past it)
    c.eye = centre + randomUnit(rng) * radius * uniform(1.1, 4.0);
    c.target = centre + randomUnit(rng) * radius * uniform(0.0, 1.5);
  }
  do c.up = randomUnit(rng);
  while (glm::length(glm::cross(glm::normalize(c.target - c.eye), c.up)) < 0.1);
  c.projection = integer(0, 1) ? Projection::Perspective : Projection::Orthographic;
  c.fovYDegrees = uniform(5.0, 120.0);
  c.orthoHeight = radius * uniform(0.05, 2.5);
  c.nearPlane = radius * std::pow(10.0, uniform(-3.0, -0.3));
  c.farPlane = c.nearPlane + radius * uniform(0.1, 5.0); // often cuts through the volume
  c.validate();
  s.width = static_cast<int>(integer(8, 1024));
  s.height = static_cast<int>(integer(8, 1024));
  return s;
}

/// Brute force: samples on a lattice over the brick's box (faces, edges and corners included)
/// and at random inside it.
bool bruteForceSees(const View& view, const glm::dmat4& worldFromIndex, const IndexBox& box, std::mt19937_64& rng) {
  constexpr int kLattice = 5, kRandom = 75;
  auto seesIndex = [&](const glm::dvec3& p) { return view.sees(glm::dvec3(worldFromIndex * glm::dvec4(p, 1.0))); };
  for (int z = 0; z < kLattice; ++z)
    for (int y = 0; y < kLattice; ++y)
      for (int x = 0; x < kLattice; ++x) {
        const glm::dvec3 t = glm::dvec3(x, y, z) / double(kLattice - 1);
        if (seesIndex(box.lo + t * (box.hi - box.lo))) return true;
      }
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int i = 0; i < kRandom; ++i)
    if (seesIndex(box.lo + glm::dvec3(u(rng), u(rng), u(rng)) * (box.hi - box.lo))) return true;
  return false;
}

/// Plane-only culling (the 8 corners against each frustum plane), for comparison.
bool planeTestAccepts(const FrustumQuery& q, const IndexBox& box) {
  for (const glm::dvec4& p : q.planes()) {
    bool anyInside = false;
    for (int c = 0; c < 8 && !anyInside; ++c) {
      const glm::dvec3 x((c & 1) ? box.hi.x : box.lo.x, (c & 2) ? box.hi.y : box.lo.y, (c & 4) ? box.hi.z : box.lo.z);
      anyInside = glm::dot(glm::dvec3(p), x) + p.w >= 0.0;
    }
    if (!anyInside) return false;
  }
  return true;
}

/// A slack far above rounding and far below a sample spacing: the scene's largest length times
/// 1e-7 (the query's own tolerance is 1e-9 relative).
double slackOf(const Scene& s) {
  glm::dvec3 lo, hi;
  s.grid.worldBounds(lo, hi);
  return 1e-7 * std::max({s.camera.farPlane, glm::length(s.camera.eye), glm::length(lo), glm::length(hi)});
}

} // namespace

// The brute force is only as good as its model of the view: every point of every pixel ray
// between the near and far planes must be inside it, and points just past the image's edges not.
TEST(FrustumQuery, TheBruteForceModelAgreesWithPixelRays) {
  std::mt19937_64 rng(99);
  std::uniform_real_distribution<double> u(0.0, 1.0);
  for (int i = 0; i < 100; ++i) {
    const Scene s = randomScene(rng);
    const View view(s.camera, double(s.width) / s.height);
    for (int k = 0; k < 20; ++k) {
      const double px = 0.5 + u(rng) * (s.width - 1), py = 0.5 + u(rng) * (s.height - 1);
      const Ray ray = s.camera.pixelRay(px, py, s.width, s.height);
      const double t = (1e-9 + u(rng) * (1.0 - 2e-9)) * s.camera.farDistance(ray); // off the planes by rounding
      ASSERT_TRUE(view.sees(ray.origin + t * ray.direction)) << "camera " << i;
      const Ray outside = s.camera.pixelRay(k % 2 ? -1e-3 : s.width + 1e-3, py, s.width, s.height);
      ASSERT_FALSE(view.sees(outside.origin + t * outside.direction)) << "camera " << i;
    }
  }
}

TEST(BrickIndexBox, BoxesTileTheVolumeBoxAsSamplesAreOwned) {
  const BrickGrid grid{{20, 8, 5}, 8}; // 3 x 1 x 1 bricks, the last along x partial
  const IndexBox first = brickIndexBox(grid, {0, 0, 0});
  const IndexBox middle = brickIndexBox(grid, {1, 0, 0});
  const IndexBox last = brickIndexBox(grid, {2, 0, 0});
  EXPECT_EQ(first.lo, glm::dvec3(-0.5)) << "samples below voxel 0 clamp into the first brick";
  EXPECT_EQ(first.hi, glm::dvec3(8.0, 7.5, 4.5));
  EXPECT_EQ(middle.lo.x, 8.0);
  EXPECT_EQ(middle.hi.x, 16.0);
  EXPECT_EQ(last.lo.x, 16.0);
  EXPECT_EQ(last.hi.x, 19.5) << "the last brick ends at the volume's face";
  EXPECT_THROW(brickIndexBox(grid, {3, 0, 0}), InvariantError);
}

TEST(FrustumQuery, FramedVolumeIsAllVisibleAndAViewAwaySeesNothing) {
  GridGeometry grid;
  grid.dims = {64, 32, 48};
  const BrickGrid bricks{grid.dims, 16};
  glm::dvec3 lo, hi;
  grid.worldBounds(lo, hi);
  Camera camera = frameBox(lo, hi, 1.5);
  const FrustumQuery framed(camera, 300, 200, grid);
  const std::vector<std::uint8_t> all = framed.intersectingBricks(bricks);
  EXPECT_EQ(std::count(all.begin(), all.end(), 1), bricks.count());

  camera.target = camera.eye + (camera.eye - camera.target); // turned round
  const FrustumQuery away(camera, 300, 200, grid);
  const std::vector<std::uint8_t> none = away.intersectingBricks(bricks);
  EXPECT_EQ(std::count(none.begin(), none.end(), 1), 0);
}

// A camera that passes Camera::validate but whose projection cannot be inverted in double
// precision (a view 1e-300 high) is the caller's error, named as the camera's, not a defect.
TEST(FrustumQuery, AViewTooSmallToProjectIsARequestError) {
  GridGeometry grid;
  grid.dims = {64, 32, 48};
  glm::dvec3 lo, hi;
  grid.worldBounds(lo, hi);
  Camera camera = frameBox(lo, hi, 1.5);
  camera.projection = Projection::Orthographic;
  camera.orthoHeight = 1e-300;
  ASSERT_NO_THROW(camera.validate());
  try {
    const FrustumQuery query(camera, 64, 64, grid);
    ADD_FAILURE() << "a 1e-300 high view was accepted";
  } catch (const RequestError& e) {
    EXPECT_NE(std::string(e.what()).find("camera"), std::string::npos) << e.what();
  }
  camera.orthoHeight = 1.0; // the same camera with a usable height is fine
  EXPECT_NO_THROW(FrustumQuery(camera, 64, 64, grid));
}

TEST(FrustumQuery, BricksBehindTheEyeOrPastTheFarPlaneAreNotVisible) {
  GridGeometry grid;
  grid.dims = {64, 64, 64};
  const BrickGrid bricks{grid.dims, 16};
  Camera camera;
  camera.eye = {31.5, 31.5, 31.5}; // inside, looking along +x
  camera.target = {40.0, 31.5, 31.5};
  camera.fovYDegrees = 60.0;
  camera.nearPlane = 0.1;
  camera.farPlane = 10.0; // reaches x = 41.5 at most
  const FrustumQuery q(camera, 100, 100, grid);
  for (std::int64_t z = 0; z < 4; ++z)
    for (std::int64_t y = 0; y < 4; ++y) {
      EXPECT_FALSE(q.intersectsBrick(bricks, {0, y, z})) << "behind the eye";
      EXPECT_FALSE(q.intersectsBrick(bricks, {3, y, z})) << "beyond the far plane";
    }
  EXPECT_TRUE(q.intersectsBrick(bricks, {1, 1, 1}));
  EXPECT_TRUE(q.intersectsBrick(bricks, {2, 2, 2}));
  EXPECT_FALSE(q.intersectsBrick(bricks, {2, 0, 0})) << "outside the 60-degree cone";
}

TEST(FrustumQuery, VisibleBricksAreOccupiedAndIntersecting) {
  class Ranges final : public BrickSource {
  public:
    Ranges() {
      info_.grid.dims = {32, 8, 8};
      info_.brickSize = 8; // 4 bricks along x
      info_.fields = {{"f", ScalarType::UInt8, 0, 255, std::nullopt, ""}};
    }
    const DatasetInfo& info() const override { return info_; }
    BrickData readBrick(std::size_t, std::int64_t, const Index3&) const override { throw DataError("not used"); }
    BrickRange brickRange(std::size_t, std::int64_t, const Index3& b) const override {
      return b[0] == 3 ? BrickRange{200.0f, 200.0f} : BrickRange{0.0f, 0.0f};
    }

  private:
    DatasetInfo info_;
  } source;
  // Opaque only at 200: bricks 2 (neighbour hull) and 3 are occupied.
  const TransferFunction tf({{0, glm::dvec3(1)}}, {{0, 0.0}, {150, 0.0}, {200, 1.0}}, 1.0);
  const BrickOccupancy occupancy(source, 0, {{0, tf}});
  Camera camera;
  camera.eye = {-10.0, 3.5, 3.5};
  camera.target = {0.0, 3.5, 3.5};
  camera.nearPlane = 1.0;
  camera.farPlane = 34.0; // ends at x = 24: brick 3 [24, 31.5] only touches the far plane
  camera.fovYDegrees = 60.0;
  EXPECT_EQ(FrustumQuery(camera, 64, 64, source.info().grid).visibleBricks(occupancy), (std::vector<std::int64_t>{2, 3}));
  camera.farPlane = 30.0;
  EXPECT_EQ(FrustumQuery(camera, 64, 64, source.info().grid).visibleBricks(occupancy), (std::vector<std::int64_t>{2}));
  camera.farPlane = 40.0;
  camera.eye = {12.0, 3.5, 3.5}; // inside brick 1, looking towards -x: nothing occupied ahead
  EXPECT_TRUE(FrustumQuery(camera, 64, 64, source.info().grid).visibleBricks(occupancy).empty());
}

// The main test: on hundreds of random grids and cameras (perspective and orthographic, eye
// inside and outside the volume, rotated and sheared grids, far planes cutting the volume):
// - no false negatives: every brick in which the brute force finds a point inside the image and
//   the depth range is reported;
// - no false positives beyond a tolerance region: every reported brick meets the frustum
//   enlarged by a slack of 1e-7 of the scene's size (checked by clipping the box's faces, a test
//   of another kind), and every brick not reported misses the frustum shrunk by that slack
//   (which also catches false negatives too thin for the sampling to find). Bricks reported but
//   not seen by the sampling are then boxes whose overlap is too thin for 200 samples, or that
//   touch the frustum: the tolerance region.
TEST(FrustumQuery, MatchesBruteForceOnRandomCameras) {
  std::mt19937_64 rng(20240611);
  constexpr int kCameras = 400;
  std::int64_t bricksTested = 0, seen = 0, reported = 0, reportedUnseen = 0, perspectiveCameras = 0, insideCameras = 0;
  for (int i = 0; i < kCameras; ++i) {
    const Scene s = randomScene(rng);
    const View view(s.camera, double(s.width) / s.height);
    const FrustumQuery q(s.camera, s.width, s.height, s.grid);
    const glm::dmat4 worldFromIndex = s.grid.worldFromIndex();
    const double slack = slackOf(s);
    perspectiveCameras += s.camera.projection == Projection::Perspective;
    {
      const glm::dvec3 e = glm::dvec3(glm::inverse(worldFromIndex) * glm::dvec4(s.camera.eye, 1.0));
      insideCameras += glm::all(glm::greaterThan(e, s.grid.indexBoxMin())) && glm::all(glm::lessThan(e, s.grid.indexBoxMax()));
    }
    for (std::int64_t b = 0; b < s.bricks.count(); ++b) {
      const IndexBox box = brickIndexBox(s.bricks, s.bricks.fromLinear(b));
      const bool visible = q.intersects(box);
      const bool sampled = bruteForceSees(view, worldFromIndex, box, rng);
      ++bricksTested;
      seen += sampled;
      reported += visible;
      if (sampled) {
        ASSERT_TRUE(visible) << "false negative: camera " << i << ", brick " << b;
      }
      if (visible) {
        ASSERT_TRUE(clipIntersects(view, worldFromIndex, box, slack)) << "false positive: camera " << i << ", brick " << b;
        reportedUnseen += !sampled;
      } else {
        ASSERT_FALSE(clipIntersects(view, worldFromIndex, box, -slack)) << "missed overlap: camera " << i << ", brick " << b;
      }
    }
  }
  // The scenes exercise every case, and most visible bricks are found by the sampling.
  EXPECT_GT(perspectiveCameras, kCameras / 4);
  EXPECT_LT(perspectiveCameras, 3 * kCameras / 4);
  EXPECT_GT(insideCameras, kCameras / 5);
  EXPECT_GT(seen, bricksTested / 10);
  EXPECT_LT(reported, bricksTested * 9 / 10);
  EXPECT_LT(reportedUnseen, reported / 10);
  RecordProperty("bricks", static_cast<int>(bricksTested));
  RecordProperty("sampled", static_cast<int>(seen));
  RecordProperty("reported", static_cast<int>(reported));
  RecordProperty("reported_not_sampled", static_cast<int>(reportedUnseen));
}

// Why the full separating-axis test: near the frustum's edges and corners the six planes alone
// accept boxes that miss the frustum. The random scenes contain such boxes, and the query
// rejects them, rightly (they miss even a slightly grown frustum).
TEST(FrustumQuery, RejectsBoxesThePlaneTestAloneWouldAccept) {
  std::mt19937_64 rng(7);
  std::int64_t planeOnly = 0;
  for (int i = 0; i < 400; ++i) {
    const Scene s = randomScene(rng);
    const View view(s.camera, double(s.width) / s.height);
    const FrustumQuery q(s.camera, s.width, s.height, s.grid);
    for (std::int64_t b = 0; b < s.bricks.count(); ++b) {
      const IndexBox box = brickIndexBox(s.bricks, s.bricks.fromLinear(b));
      if (!planeTestAccepts(q, box) || q.intersects(box)) continue;
      ++planeOnly;
      ASSERT_FALSE(clipIntersects(view, s.grid.worldFromIndex(), box, slackOf(s))) << "camera " << i << ", brick " << b;
    }
  }
  EXPECT_GT(planeOnly, 0) << "no scene needed the edge axes: the test lost its point";
  RecordProperty("plane_only_accepts", static_cast<int>(planeOnly));
}

TEST(FrustumQuery, InvalidCameraIsARequestError) {
  Camera camera;
  camera.target = camera.eye;
  EXPECT_THROW(FrustumQuery(camera, 10, 10, GridGeometry{}), RequestError);
}
