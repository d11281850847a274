#include "apbr/renderer/frustum.hpp"

#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <cmath>

namespace apbr::renderer {

IndexBox brickIndexBox(const BrickGrid& grid, const Index3& brick) {
  IndexBox box;
  for (int a = 0; a < 3; ++a) {
    APBR_CHECK(brick[a] >= 0 && brick[a] * grid.brickSize < grid.dims[a], "brick outside the grid");
    box.lo[a] = brick[a] == 0 ? -0.5 : static_cast<double>(brick[a] * grid.brickSize);
    box.hi[a] = std::min(static_cast<double>((brick[a] + 1) * grid.brickSize), static_cast<double>(grid.dims[a]) - 0.5);
  }
  return box;
}

namespace {

// Row r of a GLM matrix (GLM stores columns: m[column][row]).
glm::dvec4 row(const glm::dmat4& m, int r) { return {m[0][r], m[1][r], m[2][r], m[3][r]}; }

} // namespace

FrustumQuery::FrustumQuery(const Camera& camera, int width, int height, const GridGeometry& grid) {
  camera.validate();
  APBR_CHECK(width > 0 && height > 0, "image size must be positive");
  const double aspect = static_cast<double>(width) / height;
  // Clip coordinates of an index-space point: what the GPU would compute for it.
  const glm::dmat4 clipFromIndex = camera.projectionMatrix(aspect) * camera.viewMatrix() * grid.worldFromIndex();
  // Camera::validate() takes each number on its own; together they can still make a view volume
  // that double precision cannot project (an ortho height of 1e-300): a bad request, not a defect.
  const auto unprojectable = [] {
    return RequestError("camera: the view cannot be projected in double precision (ortho_height, fov_y_deg, near or "
                        "far too extreme for this volume)");
  };
  const double determinant = glm::determinant(clipFromIndex);
  if (!(std::abs(determinant) > 0.0) || !std::isfinite(determinant)) throw unprojectable();

  // Gribb and Hartmann: -w <= x, y, z <= w (GL clip space) are the half-spaces row3 +- row_i >= 0.
  const glm::dvec4 r0 = row(clipFromIndex, 0), r1 = row(clipFromIndex, 1), r2 = row(clipFromIndex, 2),
                   r3 = row(clipFromIndex, 3);
  planes_ = {r3 + r0, r3 - r0, r3 + r1, r3 - r1, r3 + r2, r3 - r2};
  for (glm::dvec4& p : planes_) p /= glm::length(glm::dvec3(p));

  const glm::dmat4 indexFromClip = glm::inverse(clipFromIndex);
  for (int c = 0; c < 8; ++c) {
    const glm::dvec4 ndc((c & 1) ? 1.0 : -1.0, (c & 2) ? 1.0 : -1.0, (c & 4) ? 1.0 : -1.0, 1.0);
    const glm::dvec4 p = indexFromClip * ndc;
    corners_[static_cast<std::size_t>(c)] = glm::dvec3(p) / p.w;
    const glm::dvec3& corner = corners_[static_cast<std::size_t>(c)];
    if (!std::isfinite(corner.x) || !std::isfinite(corner.y) || !std::isfinite(corner.z)) throw unprojectable();
  }

  auto addAxis = [&](const glm::dvec3& direction) {
    Axis axis;
    axis.direction = glm::normalize(direction);
    axis.magnitude = glm::abs(axis.direction);
    axis.frustumMin = INFINITY;
    axis.frustumMax = -INFINITY;
    for (const glm::dvec3& corner : corners_) {
      const double t = glm::dot(axis.direction, corner);
      axis.frustumMin = std::min(axis.frustumMin, t);
      axis.frustumMax = std::max(axis.frustumMax, t);
      axis.scale = std::max(axis.scale, std::abs(t));
    }
    axes_[static_cast<std::size_t>(axisCount_++)] = axis;
  };
  // Cheapest and most often decisive first: the frustum's planes, then the box's faces.
  for (const glm::dvec4& p : planes_) addAxis(glm::dvec3(p));
  for (int a = 0; a < 3; ++a) {
    glm::dvec3 e(0.0);
    e[a] = 1.0;
    addAxis(e);
  }
  // Frustum edge directions: near rectangle along x (corner 0 -> 1) and y (0 -> 2), and the four
  // lateral edges (near corner c -> far corner c + 4).
  std::array<glm::dvec3, 6> edges{corners_[1] - corners_[0], corners_[2] - corners_[0]};
  for (int c = 0; c < 4; ++c)
    edges[static_cast<std::size_t>(2 + c)] = corners_[static_cast<std::size_t>(c + 4)] - corners_[static_cast<std::size_t>(c)];
  for (int a = 0; a < 3; ++a) {
    glm::dvec3 boxEdge(0.0);
    boxEdge[a] = 1.0;
    for (const glm::dvec3& edge : edges) {
      const glm::dvec3 axis = glm::cross(boxEdge, edge);
      // Parallel edges give no axis of their own (the face normals cover that case); the
      // threshold is relative to the edge, so it does not depend on the grid's units.
      if (glm::length(axis) > 1e-12 * glm::length(edge)) addAxis(axis);
    }
  }
}

bool FrustumQuery::intersects(const IndexBox& box) const {
  const glm::dvec3 centre = 0.5 * (box.lo + box.hi);
  const glm::dvec3 half = 0.5 * (box.hi - box.lo);
  for (int i = 0; i < axisCount_; ++i) {
    const Axis& axis = axes_[static_cast<std::size_t>(i)];
    const double c = glm::dot(axis.direction, centre);
    const double r = glm::dot(axis.magnitude, half);
    const double tolerance = kRelativeTolerance * (axis.scale + std::abs(c) + r);
    if (c - r > axis.frustumMax + tolerance || c + r < axis.frustumMin - tolerance) return false;
  }
  return true;
}

std::vector<std::uint8_t> FrustumQuery::intersectingBricks(const BrickGrid& grid) const {
  const std::int64_t count = grid.count();
  std::vector<std::uint8_t> result(static_cast<std::size_t>(count), 0);
  for (std::int64_t b = 0; b < count; ++b)
    result[static_cast<std::size_t>(b)] = intersectsBrick(grid, grid.fromLinear(b)) ? 1 : 0;
  return result;
}

std::vector<std::int64_t> FrustumQuery::visibleBricks(const BrickOccupancy& occupancy) const {
  const BrickGrid& grid = occupancy.grid();
  std::vector<std::int64_t> result;
  for (std::int64_t b = 0; b < grid.count(); ++b) {
    const Index3 brick = grid.fromLinear(b);
    if (occupancy.occupied(brick) && intersectsBrick(grid, brick)) result.push_back(b);
  }
  return result;
}

} // namespace apbr::renderer
