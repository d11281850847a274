#pragma once
// One frame of I-PBR on the CPU, pixel by pixel: the reference's sampling rule (rules 1-9 of
// renderer/src/reference/reference_renderer.cpp) in float, with the GL back end's estimators and
// RNG keys (renderer/src/gl/shaders/ipbr.comp, mesh.frag).
#include "apbr/renderer/renderer.hpp"
#include "cpu/dense_tf.hpp"
#include "cpu/resident_volume.hpp"
#include "reference/mesh_scene.hpp"

#include <glm/glm.hpp>

#include <array>
#include <cstdint>
#include <limits>
#include <optional>
#include <vector>

namespace apbr::renderer::cpu {

/// Early termination: a ray stops once its transmittance T falls below this. What it leaves out
/// is the rest of the ray, at most T in every channel (colours and alphas are in [0, 1], so the
/// remaining medium adds at most T (1 - T_end) and the background term changes by at most
/// T - T_end), so the error of a pixel stays below 1/1024 of full scale. A request may ask for a
/// smaller threshold (the default 1e-4, as the reference), never for a larger one.
inline constexpr double kMaxTerminationTransmittance = 1.0 / 1024.0;

/// A rectangle of screen coordinates (x, y in [-1, 1] across the image, y up, as the pixel
/// rays' (2 (px + 0.5) / width - 1, 1 - 2 (py + 0.5) / height)).
struct ScreenBox {
  double xLow = std::numeric_limits<double>::infinity(), xHigh = -std::numeric_limits<double>::infinity();
  double yLow = std::numeric_limits<double>::infinity(), yHigh = -std::numeric_limits<double>::infinity();
};

/// Camera::pixelRay and Camera::farDistance with the camera's basis and tangent computed once
/// per frame instead of once per pixel; the same double operations, so the same rays.
struct PixelRays {
  explicit PixelRays(const Camera& camera, int width, int height);
  Ray ray(int x, int y) const;
  double farDistance(const Ray& ray) const { return (farPlane - nearPlane) / glm::dot(ray.direction, forward); }
  /// Where the box [low, high] (index space, placed by worldFromIndex) can meet a pixel ray: a
  /// pixel whose coordinates lie outside misses it. None where a corner is at or behind the eye
  /// (perspective), which leaves every pixel to the box test.
  std::optional<ScreenBox> boxOnScreen(const glm::dmat4& worldFromIndex, const glm::dvec3& low, const glm::dvec3& high) const;

  glm::dvec3 eye{0.0}, forward{0.0}, right{0.0}, up{0.0};
  bool perspective = true;
  double tanY = 0.0, halfHeight = 0.0, aspect = 1.0, nearPlane = 0.0, farPlane = 0.0;
  int width = 1, height = 1;
};

/// Everything fixed during one frame, shared read-only by every tile.
struct FrameSetup {
  const FrameRequest* request = nullptr;
  const PixelRays* rays = nullptr;
  std::vector<DenseTransferFunction> tfs;          // per layer
  std::vector<const VoxelBlock*> layerBlocks;      // [brick * layers + layer], null: nothing there
  std::vector<std::uint32_t> brickMask;            // per brick: layers occupied there
  /// Per brick: per skip cell, whether any layer can be non-zero there (empty: every cell may be).
  std::vector<std::vector<std::uint8_t>> cellOccupied;
  std::int64_t cellSize = 1, cellsPerBrick = 1;    // skip cell side (voxels) and cells per brick side
  std::vector<std::optional<float>> missingValues; // per layer: its field's missing value
  std::array<std::int64_t, 3> dims{};
  std::array<std::int64_t, 3> brickCounts{};
  std::int64_t brickSize = 1;
  glm::dmat4 indexFromWorld{1.0};
  glm::mat3 gradientToWorld{1.0f};
  glm::dvec3 boxLow{0.0}, boxHigh{0.0};
  double dt = 1.0;
  float termination = 0.0f;
  bool shading = false;
  float ambient = 0, diffuse = 0, specular = 0, shininess = 0;
  const reference::MeshScene* meshes = nullptr; // null without meshes
  /// Runs of one layer go through the SIMD batch (simd_samples.hpp); false keeps every sample on
  /// the scalar path, the SIMD path's reference.
  bool simd = true;
  /// The ensembles drawn are [firstEnsemble, firstEnsemble + settings.ensembles): the index keys
  /// the RNG, so a frame adding ensembles 4..7 continues the one that added 0..3.
  int firstEnsemble = 0;
};

struct TileCounters {
  std::int64_t samples = 0;
  std::int64_t skipped = 0;
};

/// Renders the pixels [x0, x1) x [y0, y1) of the request's image into `image`.
void renderTile(const FrameSetup& setup, int x0, int x1, int y0, int y1, Image& image, TileCounters& counters);

} // namespace apbr::renderer::cpu
