#include "io_test_util.hpp"

#include "apbr/renderer/mesh.hpp"

#include <algorithm>

namespace apbr::test {
namespace {

using renderer::loadMeshFile;

TEST(MeshLoader, SimplifyBrainObjHas9064TrianglesInCh2sWorld) {
  APBR_REQUIRE_SHARED_DATA();
  const auto mesh = loadMeshFile(sharedData("brain/simplify_brain.obj").string());
  EXPECT_EQ(mesh.name, "simplify_brain");
  EXPECT_EQ(mesh.triangles.size(), 9064u);
  EXPECT_EQ(mesh.positions.size(), 4553u);
  for (const auto& t : mesh.triangles)
    for (int c = 0; c < 3; ++c) ASSERT_LT(t[c], mesh.positions.size());
  // ch2's sform puts its box at x -90..90, y -126..91, z -72..109 mm; the surface lies inside.
  glm::vec3 lo(1e9f), hi(-1e9f);
  for (const auto& p : mesh.positions) {
    lo = glm::min(lo, p);
    hi = glm::max(hi, p);
  }
  EXPECT_GT(lo.x, -91.f);
  EXPECT_LT(hi.x, 91.f);
  EXPECT_GT(lo.y, -127.f);
  EXPECT_LT(hi.y, 92.f);
  EXPECT_GT(lo.z, -73.f);
  EXPECT_LT(hi.z, 110.f);
  EXPECT_GT(hi.x - lo.x, 100.f); // a brain, not a point
}

TEST(MeshLoader, AsciiPlyQuadIsTriangulated) {
  TempDir dir;
  writeText(dir / "q.ply", "ply\nformat ascii 1.0\nelement vertex 5\nproperty float x\nproperty float y\nproperty float z\n"
                           "element face 2\nproperty list uchar int vertex_indices\nend_header\n"
                           "0 0 0\n1 0 0\n1 1 0\n0 1 0\n0.5 0.5 2\n4 0 1 2 3\n3 0 1 4\n");
  const auto mesh = loadMeshFile((dir / "q.ply").string());
  EXPECT_EQ(mesh.triangles.size(), 3u);
  EXPECT_EQ(mesh.positions.size(), 5u);
  const auto top = std::find(mesh.positions.begin(), mesh.positions.end(), glm::vec3(0.5f, 0.5f, 2.0f));
  EXPECT_NE(top, mesh.positions.end()); // coordinates as stored
}

TEST(MeshLoader, BinaryStlVerticesAreJoined) {
  TempDir dir;
  // Two facets sharing an edge: STL repeats vertices per facet, 6 become 4.
  std::vector<std::uint8_t> bytes(80, 0);
  const std::uint32_t count = 2;
  const auto* c = reinterpret_cast<const std::uint8_t*>(&count);
  bytes.insert(bytes.end(), c, c + 4);
  const float facets[2][12] = {{0, 0, 1, 0, 0, 0, 1, 0, 0, 0, 1, 0}, {0, 0, 1, 1, 0, 0, 1, 1, 0, 0, 1, 0}};
  for (const auto& f : facets) {
    const auto* p = reinterpret_cast<const std::uint8_t*>(f);
    bytes.insert(bytes.end(), p, p + sizeof f);
    bytes.push_back(0);
    bytes.push_back(0);
  }
  writeValues(dir / "t.stl", bytes);
  const auto mesh = loadMeshFile((dir / "t.stl").string());
  EXPECT_EQ(mesh.triangles.size(), 2u);
  EXPECT_EQ(mesh.positions.size(), 4u);
}

TEST(MeshLoader, AsciiStlLoads) {
  TempDir dir;
  writeText(dir / "a.stl", "solid a\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 2 0 0\nvertex 0 3 0\nendloop\n"
                           "endfacet\nendsolid a\n");
  const auto mesh = loadMeshFile((dir / "a.stl").string());
  ASSERT_EQ(mesh.triangles.size(), 1u);
  EXPECT_EQ(mesh.positions[mesh.triangles[0][1]], glm::vec3(2, 0, 0));
}

TEST(MeshLoader, FilesWithoutTrianglesAreDataErrors) {
  TempDir dir;
  writeText(dir / "points.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\n");
  expectError<DataError>([&] { loadMeshFile((dir / "points.obj").string()); }, {"points.obj"});
  writeText(dir / "lines.obj", "v 0 0 0\nv 1 0 0\nv 0 1 0\nl 1 2\nl 2 3\n");
  expectError<DataError>([&] { loadMeshFile((dir / "lines.obj").string()); }, {"lines.obj"});
  writeText(dir / "junk.ply", "ply\nthis is not a ply header\n");
  expectError<DataError>([&] { loadMeshFile((dir / "junk.ply").string()); }, {"junk.ply"});
  expectError<DataError>([&] { loadMeshFile((dir / "absent.obj").string()); }, {"absent.obj", "no such file"});
}

} // namespace
} // namespace apbr::test
