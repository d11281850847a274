// The vessel-wall mesh: an open cylinder at the lumen radius over the volume's x extent, closed
// around, consistently wound with normals facing out.
#include "apbr/renderer/synthetic_scene.hpp"

#include <gtest/gtest.h>

#include <map>
#include <utility>

using namespace apbr::renderer;

namespace {

SynthOptions wallOptions() {
  SynthOptions options;
  options.dims = {160, 48, 56}; // z wider than y: the radius comes from y
  return options;
}

} // namespace

TEST(VesselWall, NameColourAndOpacity) {
  const SyntheticScene scene(wallOptions());
  const TriangleMesh mesh = scene.vesselWall();
  EXPECT_EQ(mesh.name, "vessel_wall");
  EXPECT_LT(mesh.opacity, 0.5f);
  EXPECT_GT(mesh.opacity, 0.0f);
  const DatasetInfo info = scene.datasetInfo();
  ASSERT_EQ(info.meshes.size(), 1u);
  EXPECT_EQ(info.meshes[0].name, mesh.name);
  EXPECT_EQ(info.meshes[0].colour, mesh.colour);
}

TEST(VesselWall, VerticesLieAtTheVesselRadius) {
  const SyntheticScene scene(wallOptions());
  const TriangleMesh mesh = scene.vesselWall();
  const double radius = scene.vesselRadius();
  EXPECT_DOUBLE_EQ(radius, scene.options().spacing * (48.0 / 2.0 - 1.0));
  ASSERT_FALSE(mesh.positions.empty());
  for (const glm::vec3& p : mesh.positions) {
    const double r = glm::length(glm::dvec2(p.y, p.z) - scene.vesselAxis());
    ASSERT_NEAR(r / radius, 1.0, 1e-5);
  }
}

TEST(VesselWall, SpansTheVolumeBoxAlongX) {
  const SyntheticScene scene(wallOptions());
  const TriangleMesh mesh = scene.vesselWall();
  const GridGeometry grid = scene.grid();
  const double low = grid.spacing.x * grid.indexBoxMin().x;
  const double high = grid.spacing.x * grid.indexBoxMax().x;
  float minX = mesh.positions[0].x;
  float maxX = minX;
  for (const glm::vec3& p : mesh.positions) {
    minX = std::min(minX, p.x);
    maxX = std::max(maxX, p.x);
  }
  EXPECT_NEAR(minX, low, 1e-5);
  EXPECT_NEAR(maxX, high, 1e-4);
  // The axis is the volume's centre line in y and z.
  EXPECT_NEAR(scene.vesselAxis().x, 0.5 * (grid.spacing.y * grid.indexBoxMin().y + grid.spacing.y * grid.indexBoxMax().y), 1e-12);
  EXPECT_NEAR(scene.vesselAxis().y, 0.5 * (grid.spacing.z * grid.indexBoxMin().z + grid.spacing.z * grid.indexBoxMax().z), 1e-12);
}

TEST(VesselWall, TrianglesFaceOutward) {
  const SyntheticScene scene(wallOptions());
  const TriangleMesh mesh = scene.vesselWall();
  ASSERT_FALSE(mesh.triangles.empty());
  for (const glm::uvec3& t : mesh.triangles) {
    ASSERT_LT(std::max({t.x, t.y, t.z}), mesh.positions.size());
    const glm::dvec3 a = mesh.positions[t.x];
    const glm::dvec3 b = mesh.positions[t.y];
    const glm::dvec3 c = mesh.positions[t.z];
    const glm::dvec3 normal = glm::cross(b - a, c - a);
    const glm::dvec3 centroid = (a + b + c) / 3.0;
    const glm::dvec3 outward{0.0, centroid.y - scene.vesselAxis().x, centroid.z - scene.vesselAxis().y};
    ASSERT_GT(glm::dot(normal, outward), 0.0);
    ASSERT_GT(glm::length(normal), 0.0) << "degenerate triangle";
  }
}

TEST(VesselWall, IsAClosedRingWithOpenEnds) {
  // Consistent orientation: every directed edge appears once, and an inner edge's reverse appears
  // too. The edges without a reverse are the two end rings, at the box's x faces.
  const SyntheticScene scene(wallOptions());
  const TriangleMesh mesh = scene.vesselWall();
  std::map<std::pair<std::uint32_t, std::uint32_t>, int> directed;
  for (const glm::uvec3& t : mesh.triangles)
    for (auto edge : {std::pair{t.x, t.y}, std::pair{t.y, t.z}, std::pair{t.z, t.x}}) ++directed[edge];
  const GridGeometry grid = scene.grid();
  const double low = grid.spacing.x * grid.indexBoxMin().x;
  const double high = grid.spacing.x * grid.indexBoxMax().x;
  std::size_t boundary = 0;
  for (const auto& [edge, count] : directed) {
    ASSERT_EQ(count, 1) << "edge used twice in one direction: inconsistent winding";
    if (directed.count({edge.second, edge.first})) continue;
    ++boundary;
    const float x0 = mesh.positions[edge.first].x;
    const float x1 = mesh.positions[edge.second].x;
    EXPECT_EQ(x0, x1);
    EXPECT_TRUE(std::abs(x0 - low) < 1e-4 || std::abs(x0 - high) < 1e-4) << "a hole at x " << x0;
  }
  // Two rings, each as many edges as there are vertices around.
  std::size_t around = 0;
  for (const glm::vec3& p : mesh.positions) around += p.x == mesh.positions[0].x;
  EXPECT_EQ(boundary, 2 * around);
}
