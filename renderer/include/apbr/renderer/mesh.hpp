#pragma once
// Triangle meshes: the semi-transparent surfaces fused with the volumes.
#include <glm/glm.hpp>

#include <cstdint>
#include <string>
#include <vector>

namespace apbr::renderer {

/// An indexed triangle mesh in world coordinates with one colour and one opacity.
struct TriangleMesh {
  std::string name;
  std::vector<glm::vec3> positions;
  std::vector<glm::uvec3> triangles;
  glm::vec3 colour{1.0f};
  float opacity = 1.0f;
};

/// Loads OBJ, PLY or STL (chosen by the file's content and extension). Throws DataError naming the
/// file on failure or when the file holds no triangles.
TriangleMesh loadMeshFile(const std::string& path);

} // namespace apbr::renderer
