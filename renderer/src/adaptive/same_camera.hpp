#pragma once
// Whether two cameras give the same view (every field equal): a still frame of the adaptive
// renderer, the same accumulation of the progressive refinement.
#include "apbr/renderer/camera.hpp"

namespace apbr::renderer {

inline bool sameCamera(const Camera& a, const Camera& b) {
  return a.eye == b.eye && a.target == b.target && a.up == b.up && a.projection == b.projection &&
         a.fovYDegrees == b.fovYDegrees && a.orthoHeight == b.orthoHeight && a.nearPlane == b.nearPlane &&
         a.farPlane == b.farPlane;
}

} // namespace apbr::renderer
