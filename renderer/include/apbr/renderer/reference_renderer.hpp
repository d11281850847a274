#pragma once
// The deterministic CPU ray caster: ground truth for every accuracy test and benchmark.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp" // FieldLayer
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <vector>

namespace apbr::renderer {

/// Blinn-Phong headlight shading, used identically by every renderer (volume samples and mesh
/// hits): with the light along the view ray, l = v = h = -direction, and two-sided,
///   c' = c * (ambient + diffuse * |n.l|) + specular * |n.h|^shininess   (specular is white).
/// A sample whose gradient is zero or not finite has no direction: c' = c * (ambient + diffuse).
/// With `enabled` false, c' = c.
struct Shading {
  bool enabled = true;
  double ambient = 0.3;
  double diffuse = 0.6;
  double specular = 0.3;
  double shininess = 32.0;
};

struct RenderSettings {
  int width = 512;
  int height = 512;
  /// Sample spacing along the ray as a fraction of the grid's smallest spacing.
  double stepFraction = 0.5;
  /// Rays stop once the transmittance falls below this (the rest changes a pixel by less).
  double terminationTransmittance = 1e-4;
  Shading shading;
  glm::dvec4 background{0.0}; // premultiplied, composited behind everything
  int threads = 0;            // 0: hardware concurrency; the image does not depend on it
  /// Skip samples whose interpolation voxels lie only in bricks empty under every layer's TF.
  /// Exact: the image is bit-identical either way (only ReferenceStats and the time change).
  bool skipEmptyBricks = true;
};

/// Limits renderReference enforces (RequestError beyond them): they bound one render's work.
inline constexpr int kMaxReferenceImageSide = 16384;
inline constexpr double kMinStepFraction = 1e-3;

struct ReferenceStats {
  std::int64_t samples = 0;        // volume samples evaluated
  std::int64_t skippedSamples = 0; // samples in bricks empty under the TFs
  double seconds = 0.0;
};

/// The nominal sample spacing dt in world units: stepFraction times the grid's smallest world
/// spacing (the length of the shortest index axis after worldFromIndex, which is the smallest
/// `spacing` for a rigid placement). Every ray interval of length L gets ceil(L / dt) equal
/// segments, so the real step is at most dt.
double referenceStepLength(const GridGeometry& grid, double stepFraction);

/// Renders one step: emission-absorption in double precision over every field layer and mesh
/// (meshes composited exactly in depth order with the volume samples). See the .cpp for the
/// sampling rule. Throws RequestError for a bad camera, settings, layer, step or mesh, DataError
/// if a brick cannot be read.
Image renderReference(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                      const std::vector<TriangleMesh>& meshes, const Camera& camera,
                      const RenderSettings& settings, ReferenceStats* stats = nullptr);

} // namespace apbr::renderer
