#pragma once
// The bounds of one render request, the same for every back end (renderer.hpp). Where the
// protocol states the same bound (protocol/limits.hpp), the bridge asserts that both agree.
#include <cstddef>

namespace apbr::renderer {

/// Image sides, pixels: a 16384^2 RGBA32F accumulation is 4 GiB, the most one session could use.
inline constexpr int kMaxImageSide = 16384;
/// Ensembles (Lr or N) per render: 4096 keep the float sum of values in [0, 1] exact to about
/// 2^-12 relative in an RGBA32F accumulation.
inline constexpr int kMaxEnsembles = 4096;
/// Field layers fused in one scene: the occupancy keeps one bit per layer in 32 bits, and the
/// shaders' layer table has this many entries (gl/shader_shared.hpp).
inline constexpr std::size_t kMaxFieldLayers = 32;
/// Sample spacing as a fraction of the grid's smallest spacing: below 1/1000 a ray through a
/// 16384-voxel axis takes 1.6e7 samples; above 16 voxels most features are stepped over.
inline constexpr double kMinStepFraction = 1e-3;
inline constexpr double kMaxStepFraction = 16.0;

} // namespace apbr::renderer
