#pragma once
// Every intersection of a ray with a set of triangle meshes, through Embree 3: the reference
// renderer composites each one in depth order with the volume samples.
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/mesh.hpp"

#include <glm/glm.hpp>

#include <cstdint>
#include <memory>
#include <vector>

namespace apbr::renderer::reference {

struct MeshHit {
  double t = 0.0;            // world distance along the ray
  glm::dvec3 normal{0.0};    // the triangle's unit geometric normal, world space (either side)
  std::uint32_t mesh = 0;    // index into the meshes given to MeshScene
  std::uint32_t primitive = 0;
};

/// One Embree device and scene for one render (RAII: released with this object). The scene is
/// committed in the constructor; intersectAll() is safe to call from several threads at once.
class MeshScene {
public:
  /// Throws RequestError for a mesh with non-finite positions, triangle indices out of range, or
  /// colour / opacity outside [0, 1]. Meshes without triangles take part as nothing.
  explicit MeshScene(const std::vector<TriangleMesh>& meshes);
  ~MeshScene();
  MeshScene(const MeshScene&) = delete;
  MeshScene& operator=(const MeshScene&) = delete;

  bool empty() const;
  /// Replaces `hits` with every hit at t in [0, tMax], sorted by t (ties by mesh, then triangle),
  /// with one hit kept where a ray meets several triangles of one mesh at the same point (a shared
  /// edge or vertex: t equal to 1e-9 of the scene's size). t and normal are recomputed in double
  /// precision from the triangle Embree reports, so they do not carry Embree's float rounding.
  void intersectAll(const Ray& ray, double tMax, std::vector<MeshHit>& hits) const;

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::renderer::reference
