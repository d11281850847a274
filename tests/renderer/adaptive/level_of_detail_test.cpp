// The level-of-detail choice (level_of_detail.hpp): the coarsest level whose voxel projects to at
// most the pixel size at the nearest visible brick (I-PBR) or fits the particle's diameter
// (O-PBR), against the same quantities worked out by hand and by brute force.
#include "apbr/renderer/level_of_detail.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <limits>
#include <vector>

namespace apbr::renderer {
namespace {

GridGeometry unitGrid(Index3 dims) {
  GridGeometry g;
  g.dims = dims;
  return g;
}

Camera orthoCamera(double height) {
  Camera c;
  c.projection = Projection::Orthographic;
  c.orthoHeight = height;
  c.eye = {64.0, 64.0, 500.0};
  c.target = {64.0, 64.0, 0.0};
  return c;
}

std::vector<std::int64_t> allBricks(const BrickGrid& grid) {
  std::vector<std::int64_t> all;
  for (std::int64_t b = 0; b < grid.count(); ++b) all.push_back(b);
  return all;
}

TEST(LevelOfDetail, CoarsestLevelWithinTakesTheLargestVoxelThatFits) {
  const GridGeometry g = unitGrid({128, 128, 128});
  EXPECT_EQ(coarsestLevelWithin(g, 5, 0.5), 0); // even level 0 is larger: level 0
  EXPECT_EQ(coarsestLevelWithin(g, 5, 1.0), 0);
  EXPECT_EQ(coarsestLevelWithin(g, 5, 1.99), 0);
  EXPECT_EQ(coarsestLevelWithin(g, 5, 2.0), 1);
  EXPECT_EQ(coarsestLevelWithin(g, 5, 7.9), 2);
  EXPECT_EQ(coarsestLevelWithin(g, 5, 8.0), 3);
  EXPECT_EQ(coarsestLevelWithin(g, 5, 1e6), 4); // no coarser level than the pyramid has
  EXPECT_EQ(coarsestLevelWithin(g, 1, 1e6), 0);
}

TEST(LevelOfDetail, TheLongestEdgeOfAnAnisotropicVoxelDecides) {
  GridGeometry g = unitGrid({64, 64, 64});
  g.spacing = {0.5, 3.0, 1.0};
  EXPECT_DOUBLE_EQ(largestVoxelEdge(g), 3.0);
  EXPECT_EQ(coarsestLevelWithin(g, 4, 5.9), 0);
  EXPECT_EQ(coarsestLevelWithin(g, 4, 6.0), 1);
  // A rotation keeps the edge lengths.
  g.transform = glm::dmat4(glm::dvec4(0, 1, 0, 0), glm::dvec4(-1, 0, 0, 0), glm::dvec4(0, 0, 1, 0), glm::dvec4(5, 6, 7, 1));
  EXPECT_DOUBLE_EQ(largestVoxelEdge(g), 3.0);
}

TEST(LevelOfDetail, WorldPerPixelFollowsDepthInPerspectiveOnly) {
  Camera c;
  c.fovYDegrees = 90.0;
  c.nearPlane = 0.1;
  EXPECT_NEAR(worldPerPixel(c, 100, 50.0), 2.0 * 50.0 / 100.0, 1e-12);
  EXPECT_NEAR(worldPerPixel(c, 100, -3.0), 2.0 * 0.1 / 100.0, 1e-12); // behind the eye: the near plane
  const Camera o = orthoCamera(40.0);
  EXPECT_DOUBLE_EQ(worldPerPixel(o, 100, 1.0), 0.4);
  EXPECT_DOUBLE_EQ(worldPerPixel(o, 100, 1e6), 0.4);
}

TEST(LevelOfDetail, NearestBrickDepthIsTheBruteForceMinimumOverCorners) {
  GridGeometry g = unitGrid({100, 70, 90});
  g.spacing = {1.0, 2.0, 0.5};
  g.origin = {-3.0, 4.0, 1.0};
  const BrickGrid bricks{g.dims, 32};
  Camera c;
  c.eye = {250.0, -120.0, 300.0};
  c.target = {40.0, 60.0, 20.0};
  const glm::dvec3 forward = glm::normalize(c.target - c.eye);
  const glm::dmat4 world = g.worldFromIndex();
  for (const std::vector<std::int64_t>& visible :
       {allBricks(bricks), std::vector<std::int64_t>{5}, std::vector<std::int64_t>{0, bricks.count() - 1}}) {
    double brute = std::numeric_limits<double>::infinity();
    for (const std::int64_t b : visible) {
      const IndexBox box = brickIndexBox(bricks, bricks.fromLinear(b));
      for (int corner = 0; corner < 8; ++corner) {
        const glm::dvec3 p((corner & 1) ? box.hi.x : box.lo.x, (corner & 2) ? box.hi.y : box.lo.y,
                           (corner & 4) ? box.hi.z : box.lo.z);
        brute = std::min(brute, glm::dot(glm::dvec3(world * glm::dvec4(p, 1.0)) - c.eye, forward));
      }
    }
    EXPECT_NEAR(nearestBrickDepth(c, g, bricks, visible), brute, 1e-9 * std::abs(brute));
  }
  EXPECT_EQ(nearestBrickDepth(c, g, bricks, {}), std::numeric_limits<double>::infinity());
}

TEST(LevelOfDetail, NearestFirstOrdersBricksByTheirNearestDepth) {
  GridGeometry g = unitGrid({100, 70, 90});
  g.spacing = {1.0, 2.0, 0.5};
  const BrickGrid bricks{g.dims, 32};
  Camera c;
  c.eye = {250.0, -120.0, 300.0};
  c.target = {40.0, 60.0, 20.0};
  std::vector<std::int64_t> all = allBricks(bricks);
  std::reverse(all.begin(), all.end());
  const std::vector<std::int64_t> ordered = nearestFirst(c, g, bricks, all);
  ASSERT_EQ(ordered.size(), all.size());
  EXPECT_TRUE(std::is_permutation(ordered.begin(), ordered.end(), all.begin()));
  for (std::size_t i = 1; i < ordered.size(); ++i)
    EXPECT_LE(nearestBrickDepth(c, g, bricks, {ordered[i - 1]}), nearestBrickDepth(c, g, bricks, {ordered[i]}));
  EXPECT_EQ(ordered.front(), [&] { // the brick holding the nearest corner of the box
    std::int64_t best = all.front();
    for (const std::int64_t b : all)
      if (nearestBrickDepth(c, g, bricks, {b}) < nearestBrickDepth(c, g, bricks, {best})) best = b;
    return best;
  }());
  EXPECT_TRUE(nearestFirst(c, g, bricks, {}).empty());
}

TEST(LevelOfDetail, IpbrTakesTheCoarsestLevelWhoseVoxelIsAtMostAPixel) {
  const GridGeometry g = unitGrid({128, 128, 128});
  const BrickGrid bricks{g.dims, 32};
  const std::vector<std::int64_t> all = allBricks(bricks);
  LevelOfDetailSettings lod;
  // 128 voxels over 32 pixels: 4 voxels a pixel, level 2's voxel is one pixel.
  EXPECT_EQ(ipbrLevel(orthoCamera(128.0), 32, g, bricks, all, 3, lod), 2);
  EXPECT_EQ(ipbrLevel(orthoCamera(128.0), 33, g, bricks, all, 3, lod), 1); // a voxel of level 2 is > 1 pixel
  EXPECT_EQ(ipbrLevel(orthoCamera(128.0), 32, g, bricks, all, 2, lod), 1); // the pyramid ends at level 1
  EXPECT_EQ(ipbrLevel(orthoCamera(128.0), 512, g, bricks, all, 3, lod), 0);
  lod.pixelsPerVoxel = 2.0;
  EXPECT_EQ(ipbrLevel(orthoCamera(128.0), 64, g, bricks, all, 3, lod), 2);
  lod.pixelsPerVoxel = 1.0;
  lod.enabled = false;
  EXPECT_EQ(ipbrLevel(orthoCamera(128.0), 32, g, bricks, all, 3, lod), 0);
  lod.enabled = true;
  EXPECT_EQ(ipbrLevel(orthoCamera(128.0), 32, g, bricks, {}, 3, lod), 2); // nothing visible: the coarsest
}

TEST(LevelOfDetail, IpbrInPerspectiveIsDecidedByTheNearestVisibleBrick) {
  const GridGeometry g = unitGrid({256, 64, 64});
  const BrickGrid bricks{g.dims, 32};
  Camera c;
  c.fovYDegrees = 60.0;
  c.eye = {-2000.0, 32.0, 32.0};
  c.target = {128.0, 32.0, 32.0};
  const LevelOfDetailSettings lod;
  const std::vector<std::int64_t> all = allBricks(bricks);
  // Seen end-on from 2000 voxels away: at 64 pixels a pixel spans 2 * 2000 * tan(30 deg) / 64 =
  // 36 voxels at the near end, so the coarsest of 4 levels (8 voxels) fits.
  EXPECT_EQ(ipbrLevel(c, 64, g, bricks, all, 4, lod), 3);
  // The far bricks alone (x >= 224) are farther away than the others: their pixel is larger.
  std::vector<std::int64_t> far, near;
  for (const std::int64_t b : all) (bricks.fromLinear(b)[0] == 7 ? far : near).push_back(b);
  const double nearPixel = worldPerPixel(c, 1024, nearestBrickDepth(c, g, bricks, near));
  const double farPixel = worldPerPixel(c, 1024, nearestBrickDepth(c, g, bricks, far));
  EXPECT_LT(nearPixel, farPixel);
  EXPECT_EQ(ipbrLevel(c, 1024, g, bricks, near, 6, lod), coarsestLevelWithin(g, 6, nearPixel));
  EXPECT_EQ(ipbrLevel(c, 1024, g, bricks, far, 6, lod), coarsestLevelWithin(g, 6, farPixel));
  // From inside the data every voxel nearby is huge on screen: level 0.
  c.eye = {128.0, 32.0, 32.0};
  c.target = {300.0, 32.0, 32.0};
  EXPECT_EQ(ipbrLevel(c, 64, g, bricks, all, 4, lod), 0);
}

TEST(LevelOfDetail, OpbrTakesTheCoarsestLevelWhoseVoxelFitsTheParticleDiameter) {
  GridGeometry g = unitGrid({128, 128, 128});
  g.spacing = glm::dvec3(0.5);
  LevelOfDetailSettings lod;
  EXPECT_EQ(opbrLevel(0.2, g, 4, lod), 0);  // diameter 0.4 < the voxel 0.5
  EXPECT_EQ(opbrLevel(0.5, g, 4, lod), 1);  // diameter 1: level 1's voxel
  EXPECT_EQ(opbrLevel(1.0, g, 4, lod), 2);
  EXPECT_EQ(opbrLevel(100.0, g, 4, lod), 3);
  lod.enabled = false;
  EXPECT_EQ(opbrLevel(100.0, g, 4, lod), 0);
}

TEST(LevelOfDetail, SettingsRejectANonPositivePixelSize) {
  LevelOfDetailSettings lod;
  lod.pixelsPerVoxel = 0.0;
  EXPECT_THROW(lod.validate(), RequestError);
  lod.pixelsPerVoxel = std::numeric_limits<double>::infinity();
  EXPECT_THROW(lod.validate(), RequestError);
  lod.pixelsPerVoxel = 1.5;
  EXPECT_NO_THROW(lod.validate());
}

TEST(LevelOfDetail, ACoarseLevelsBoxEndsWhereLevelZerosDoes) {
  GridGeometry g = unitGrid({181, 217, 64});
  g.spacing = {1.0, 0.5, 2.0};
  g.origin = {3.0, -1.0, 0.5};
  glm::dvec3 lo0, hi0;
  g.worldBounds(lo0, hi0);
  for (int level = 1; level <= 4; ++level) {
    const GridGeometry coarse = levelGrid(g, level);
    glm::dvec3 lo, hi;
    coarse.worldBounds(lo, hi);
    for (int a = 0; a < 3; ++a) {
      EXPECT_NEAR(lo[a], lo0[a], 1e-9) << "level " << level << " axis " << a;
      EXPECT_NEAR(hi[a], hi0[a], 1e-9) << "level " << level << " axis " << a;
    }
    // z (64 = 4 * 16) divides evenly: the box is the level's own, and unset where all axes do.
    EXPECT_DOUBLE_EQ(coarse.indexBoxMax().z, static_cast<double>(coarse.dims[2]) - 0.5);
  }
  EXPECT_FALSE(levelGrid(unitGrid({64, 128, 32}), 3).boxEnd.has_value());
}

} // namespace
} // namespace apbr::renderer
