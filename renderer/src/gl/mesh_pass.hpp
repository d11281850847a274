#pragma once
// Draws the scene's triangle meshes for one ensemble with stochastic transparency into a colour
// and a ray-distance target, which the O-PBR and I-PBR passes then fuse with the volume.
#include "apbr/renderer/mesh.hpp"
#include "gl/gl_objects.hpp"

#include <vector>

namespace apbr::renderer::gl {

class EnsembleAccumulator;

class MeshPass {
public:
  /// Uploads the meshes (charged as GpuMemoryUse::Meshes), expanded per triangle with flat normals.
  MeshPass(GpuMemoryAccount& account, const std::vector<TriangleMesh>& meshes);
  bool empty() const { return vertexCount_ == 0; }
  /// Renders ensemble `ensemble` (FrameUniforms.image.z must hold it; the caller's frame UBO is
  /// bound at Binding::kFrameUniforms). Targets are (re)allocated for the size on demand.
  void render(int width, int height);
  /// RGBA32F shaded colour of the surviving nearest surface (alpha 1), or 0 where none.
  GLuint colourTexture() const { return colour_.get(); }
  /// R32F ray distance t of that surface, or +inf where none.
  GLuint distanceTexture() const { return distance_.get(); }

private:
  void ensureTargets(int width, int height);

  GpuMemoryAccount& account_;
  Program program_;
  VertexArray vertexArray_;
  Buffer vertices_;
  Buffer meshColours_;
  GLsizei vertexCount_ = 0;
  int width_ = 0;
  int height_ = 0;
  Texture colour_;
  Texture distance_;
  Texture depth_;
  Framebuffer framebuffer_;
};

/// Binds what every pass fusing volume and meshes uses at its image unit (ImageUnit in
/// shader_shared.hpp): the accumulator's sum (read-write) and depth (write-only), and the mesh
/// pass's surface colour and distance (read-only).
void bindFusionImages(const EnsembleAccumulator& accumulator, const MeshPass& meshes);

} // namespace apbr::renderer::gl
