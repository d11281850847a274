// The level-of-detail choice (level_of_detail.hpp); the level views themselves are the store's
// (store/level_source.cpp, BrickCache::level).
#include "apbr/renderer/level_of_detail.hpp"

#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/frustum.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <utility>

namespace apbr::renderer {

double worldPerPixel(const Camera& camera, int height, double depth) {
  if (camera.projection == Projection::Orthographic) return camera.orthoHeight / height;
  return 2.0 * std::max(depth, camera.nearPlane) * std::tan(glm::radians(camera.fovYDegrees) * 0.5) / height;
}

double largestVoxelEdge(const GridGeometry& grid) {
  const glm::dmat3 j(grid.worldFromIndex());
  return std::max({glm::length(j[0]), glm::length(j[1]), glm::length(j[2])});
}

int coarsestLevelWithin(const GridGeometry& grid, int levelCount, double worldSize) {
  const double edge = largestVoxelEdge(grid);
  int level = 0;
  while (level + 1 < levelCount && std::ldexp(edge, level + 1) <= worldSize) ++level;
  return level;
}

namespace {

/// View depth (along the view direction) of the nearest corner of each brick of `bricks`.
class BrickDepth {
public:
  BrickDepth(const Camera& camera, const GridGeometry& grid, const BrickGrid& bricks) : bricks_(bricks) {
    const glm::dmat4 world = grid.worldFromIndex();
    const glm::dvec3 forward = glm::normalize(camera.target - camera.eye);
    // Depth is affine in the index, so a box's nearest depth is at one of its corners: with
    // depth(p) = c + g . p, the corner taking lo or hi per axis by the sign of g.
    g_ = glm::transpose(glm::dmat3(world)) * forward;
    c_ = glm::dot(glm::dvec3(world[3]) - camera.eye, forward);
  }
  double operator()(std::int64_t brick) const {
    const IndexBox box = brickIndexBox(bricks_, bricks_.fromLinear(brick));
    double depth = c_;
    for (int a = 0; a < 3; ++a) depth += g_[a] * (g_[a] >= 0.0 ? box.lo[a] : box.hi[a]);
    return depth;
  }

private:
  const BrickGrid& bricks_;
  glm::dvec3 g_;
  double c_ = 0.0;
};

} // namespace

double nearestBrickDepth(const Camera& camera, const GridGeometry& grid, const BrickGrid& bricks,
                         const std::vector<std::int64_t>& visible) {
  const BrickDepth depth(camera, grid, bricks);
  double nearest = std::numeric_limits<double>::infinity();
  for (const std::int64_t b : visible) nearest = std::min(nearest, depth(b));
  return nearest;
}

std::vector<std::int64_t> nearestFirst(const Camera& camera, const GridGeometry& grid, const BrickGrid& bricks,
                                       std::vector<std::int64_t> visible) {
  const BrickDepth depth(camera, grid, bricks);
  std::vector<std::pair<double, std::int64_t>> keyed;
  keyed.reserve(visible.size());
  for (const std::int64_t b : visible) keyed.emplace_back(depth(b), b);
  std::sort(keyed.begin(), keyed.end()); // ties by brick index: the same order on every call
  for (std::size_t i = 0; i < keyed.size(); ++i) visible[i] = keyed[i].second;
  return visible;
}

int ipbrLevel(const Camera& camera, int height, const GridGeometry& grid, const BrickGrid& bricks,
              const std::vector<std::int64_t>& visible, int levelCount, const LevelOfDetailSettings& settings) {
  if (!settings.enabled || levelCount <= 1) return 0;
  if (visible.empty()) return levelCount - 1;
  const double depth = nearestBrickDepth(camera, grid, bricks, visible);
  return coarsestLevelWithin(grid, levelCount, settings.pixelsPerVoxel * worldPerPixel(camera, height, depth));
}

int opbrLevel(double radius, const GridGeometry& grid, int levelCount, const LevelOfDetailSettings& settings) {
  if (!settings.enabled || levelCount <= 1) return 0;
  return coarsestLevelWithin(grid, levelCount, 2.0 * radius);
}

int frameLevel(BrickCache& whole, const FrameRequest& request, const LevelOfDetailSettings& settings) {
  const int levels = whole.levelCount();
  if (!settings.enabled || levels <= 1) return 0;
  const GridGeometry& grid = whole.source().info().grid;
  const RenderSettings& base = request.settings.base;
  if (request.settings.method == Method::Opbr) {
    const double radius = request.settings.particles.radius > 0.0
                              ? request.settings.particles.radius
                              : defaultParticleRadius(request.camera, base.width, base.height, grid);
    return opbrLevel(radius, grid, levels, settings);
  }
  const BrickOccupancy occupancy(whole.source(), request.scene.step, request.scene.layers);
  const FrustumQuery frustum(request.camera, base.width, base.height, grid);
  return ipbrLevel(request.camera, base.height, grid, occupancy.grid(), frustum.visibleBricks(occupancy), levels,
                   settings);
}

} // namespace apbr::renderer
