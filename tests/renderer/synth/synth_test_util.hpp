#pragma once
// Helpers for the synthetic scene's tests: whole steps read through the scene's SlabReader.
#include "apbr/renderer/synthetic_scene.hpp"

#include <cstdint>
#include <vector>

namespace apbr::test {

/// One field's step, x fastest, read `slab` slices at a time (the last slab may be shorter).
inline std::vector<std::uint8_t> readStep(const renderer::SyntheticScene& scene, renderer::SceneField field,
                                          std::int64_t step, std::int64_t slab = 64) {
  const renderer::Index3 dims = scene.options().dims;
  const std::int64_t slice = dims[0] * dims[1];
  std::vector<std::uint8_t> voxels(static_cast<std::size_t>(slice * dims[2]));
  const auto reader = scene.slabReader(field, step);
  for (std::int64_t z0 = 0; z0 < dims[2]; z0 += slab) {
    const std::int64_t count = std::min(slab, dims[2] - z0);
    reader->readSlab(z0, count,
                     std::as_writable_bytes(std::span<std::uint8_t>(voxels.data() + z0 * slice,
                                                                    static_cast<std::size_t>(count * slice))));
  }
  return voxels;
}

/// Distance of voxel (j, k)'s centre from the vessel axis, in um.
inline double radialDistance(const renderer::SyntheticScene& scene, std::int64_t j, std::int64_t k) {
  const double s = scene.options().spacing;
  const glm::dvec2 axis = scene.vesselAxis();
  return std::hypot(s * static_cast<double>(j) - axis.x, s * static_cast<double>(k) - axis.y);
}

} // namespace apbr::test
