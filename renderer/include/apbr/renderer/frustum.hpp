#pragma once
// Which bricks of a grid the camera can see (DESIGN.md 2, APBR): the view frustum of a camera and
// an image, and an exact box-frustum test in the grid's index space.
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/dataset.hpp"

#include <glm/glm.hpp>

#include <array>
#include <cstdint>
#include <vector>

namespace apbr::renderer {

/// An axis-aligned box in a grid's index space.
struct IndexBox {
  glm::dvec3 lo{0.0};
  glm::dvec3 hi{0.0};
};

/// The points whose samples a renderer takes from brick `brick`: a sample belongs to the brick of
/// its clamped lower interpolation corner (BrickOccupancy::brickOfVoxel, ipbr.comp), so brick b
/// owns [b * size, (b + 1) * size) on each axis, the first brick extended down to the volume's
/// face at -0.5 and the last one ending at the face dims - 0.5. The boxes tile the volume box.
IndexBox brickIndexBox(const BrickGrid& grid, const Index3& brick);

/// The view frustum of a camera rendering a width x height image, seen from one grid: its six
/// planes (from projection * view * worldFromIndex, so in index space, where a brick is an
/// axis-aligned box even when the grid is rotated, scaled or sheared) and its eight corners.
///
/// The box test is a full separating-axis test of two convex polyhedra: the frustum's 6 face
/// normals, the box's 3, and the 18 cross products of the box's 3 edge directions with the
/// frustum's 6 (4 lateral edges, 2 along the near rectangle; the far rectangle's are parallel
/// to those, affine maps keep parallels). Two convex polyhedra are disjoint exactly when one of
/// those axes separates them, so the test has no false negatives and no false positives apart
/// from boxes that touch the frustum or miss it by rounding: a gap up to kRelativeTolerance times
/// the size of the numbers involved counts as touching, and touching counts as intersecting
/// (a brick whose sample region only meets the frustum's boundary is kept, never dropped).
class FrustumQuery {
public:
  /// Relative size of a gap treated as touching: a few thousand ulps of a double, far below any
  /// distance that holds a sample, far above the rounding of the plane and corner arithmetic.
  static constexpr double kRelativeTolerance = 1e-9;

  /// Throws RequestError for an invalid camera (Camera::validate) and for a valid one whose view
  /// of this grid double precision cannot project (a singular or overflowing clip transform);
  /// width, height > 0 are preconditions.
  FrustumQuery(const Camera& camera, int width, int height, const GridGeometry& grid);

  /// Whether the box (index space) meets the frustum, closed sets, within the tolerance above.
  bool intersects(const IndexBox& box) const;
  bool intersectsBrick(const BrickGrid& grid, const Index3& brick) const { return intersects(brickIndexBox(grid, brick)); }
  /// Per brick (BrickGrid linear order, one entry per brick): 1 where it meets the frustum.
  std::vector<std::uint8_t> intersectingBricks(const BrickGrid& grid) const;
  /// Linear indices, ascending, of the bricks that are occupied (any layer, BrickOccupancy) and
  /// meet the frustum: the bricks I-PBR needs resident. At most occupancy.grid().count() entries.
  std::vector<std::int64_t> visibleBricks(const BrickOccupancy& occupancy) const;

  /// Planes (n, d) in index space, n . x + d >= 0 inside, |n| = 1: left, right, bottom, top,
  /// near, far.
  const std::array<glm::dvec4, 6>& planes() const { return planes_; }
  /// Corners in index space; corner c is at NDC x = c & 1, y = c & 2, z = c & 4 (1: +1, 0: -1).
  const std::array<glm::dvec3, 8>& corners() const { return corners_; }

private:
  static constexpr int kAxisCount = 6 + 3 + 18;
  struct Axis {
    glm::dvec3 direction{0.0}; // unit length
    glm::dvec3 magnitude{0.0}; // |direction| per component, for the box's half extent
    double frustumMin = 0.0, frustumMax = 0.0;
    double scale = 0.0;        // largest |projection| of a frustum corner: the tolerance's unit
  };
  std::array<glm::dvec4, 6> planes_{};
  std::array<glm::dvec3, 8> corners_{};
  std::array<Axis, kAxisCount> axes_{};
  int axisCount_ = 0; // degenerate cross products (parallel edges) are left out
};

} // namespace apbr::renderer
