// Triangle meshes through Assimp. Assimp holds the whole mesh in memory; meshes are small next to
// the volumes (the brain surface is 9,064 triangles).
#include "apbr/renderer/mesh.hpp"

#include "apbr/renderer/errors.hpp"
#include "io/byte_stream.hpp"

#include <assimp/Importer.hpp>
#include <assimp/postprocess.h>
#include <assimp/scene.h>

#include <algorithm>
#include <cmath>
#include <limits>

namespace apbr::renderer {

namespace {

void collect(const aiScene& scene, const aiNode& node, const aiMatrix4x4& parent, TriangleMesh& out,
             const std::string& source) {
  const aiMatrix4x4 transform = parent * node.mTransformation;
  for (unsigned m = 0; m < node.mNumMeshes; ++m) {
    const aiMesh& mesh = *scene.mMeshes[node.mMeshes[m]];
    if (!(mesh.mPrimitiveTypes & aiPrimitiveType_TRIANGLE)) continue; // points and lines are dropped
    const std::size_t base = out.positions.size();
    if (base + mesh.mNumVertices > std::numeric_limits<std::uint32_t>::max())
      throw DataError(source + ": too many vertices for 32-bit indices");
    for (unsigned v = 0; v < mesh.mNumVertices; ++v) {
      const aiVector3D p = transform * mesh.mVertices[v];
      if (!std::isfinite(p.x) || !std::isfinite(p.y) || !std::isfinite(p.z))
        throw DataError(source + ": vertex " + std::to_string(v) + " is not finite");
      out.positions.emplace_back(p.x, p.y, p.z);
    }
    for (unsigned f = 0; f < mesh.mNumFaces; ++f) {
      const aiFace& face = mesh.mFaces[f];
      if (face.mNumIndices != 3) continue; // aiProcess_Triangulate leaves only lines and points
      out.triangles.emplace_back(static_cast<std::uint32_t>(base + face.mIndices[0]),
                                 static_cast<std::uint32_t>(base + face.mIndices[1]),
                                 static_cast<std::uint32_t>(base + face.mIndices[2]));
    }
  }
  for (unsigned c = 0; c < node.mNumChildren; ++c) collect(scene, *node.mChildren[c], transform, out, source);
}

} // namespace

TriangleMesh loadMeshFile(const std::string& path) {
  io::fileSize(path); // "no such file" before Assimp's vaguer message
  Assimp::Importer importer;
  // Only positions are kept, so vertices that differ only in normals or texture coordinates (STL
  // repeats every vertex per facet) must be merged: drop those components before joining.
  importer.SetPropertyInteger(AI_CONFIG_PP_RVC_FLAGS, aiComponent_NORMALS | aiComponent_TANGENTS_AND_BITANGENTS |
                                                          aiComponent_COLORS | aiComponent_TEXCOORDS |
                                                          aiComponent_BONEWEIGHTS | aiComponent_MATERIALS);
  importer.SetPropertyInteger(AI_CONFIG_PP_SBP_REMOVE, aiPrimitiveType_POINT | aiPrimitiveType_LINE);
  const aiScene* scene = importer.ReadFile(path, aiProcess_Triangulate | aiProcess_RemoveComponent |
                                                     aiProcess_JoinIdenticalVertices | aiProcess_SortByPType);
  if (!scene || !scene->mRootNode) {
    std::string reason = importer.GetErrorString();
    std::replace(reason.begin(), reason.end(), '\n', ' '); // messages are one line
    throw DataError(path + ": cannot read the mesh (" + reason + ")");
  }
  TriangleMesh mesh;
  mesh.name = std::filesystem::path(path).stem().string();
  collect(*scene, *scene->mRootNode, aiMatrix4x4(), mesh, path);
  if (mesh.triangles.empty()) throw DataError(path + ": the mesh holds no triangles");
  return mesh;
}

} // namespace apbr::renderer
