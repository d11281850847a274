#pragma once
// One renderer interface for every back end (DESIGN.md 3): the double-precision reference, the GL
// back end (hardware GPUs through EGL; llvmpipe in tests) and the CPU back end (SIMD + threads)
// take the same FrameRequest and fill the same FrameStats, so a caller (apbr render, the
// benchmarks, the adaptive controller) picks a back end once and never again.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp" // FieldLayer
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/render_limits.hpp"

#include <glm/vec4.hpp>

#include <cstdint>
#include <string_view>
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

/// What every renderer shares: the image, the samples along a ray, shading and background.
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
  /// Exact: the image is bit-identical either way (only the stats and the time change).
  bool skipEmptyBricks = true;
};

/// The back ends. Reference: exact emission-absorption in double precision, the ground truth
/// (it ignores the method, ensembles and seed). Gl: EGL + OpenGL 4.5. Cpu: SIMD lanes and threads.
enum class Backend : std::uint8_t { Reference, Gl, Cpu };
std::string_view backendName(Backend backend); // "reference", "gl", "cpu"

/// The particle-based methods of DESIGN.md 2.
enum class Method : std::uint8_t { Opbr, Ipbr };
std::string_view methodName(Method method); // "opbr", "ipbr"

enum class IpbrEstimator : std::uint8_t {
  Stochastic, // the paper's: the first Bernoulli birth along the ray gives the pixel
  Expected,   // the same samples composited front to back: no volume variance
};

/// Where O-PBR particles are generated. Auto: the GPU's compute shader on a hardware device, the
/// multi-threaded CPU generator on a software rasteriser (on llvmpipe the CPU one is about 5x
/// faster) and on the CPU back end.
enum class ParticleGenerator : std::uint8_t { Auto, Cpu, Gpu };

struct ParticleSettings {
  /// Particle radius in world units; 0 picks one that covers about one pixel at the distance
  /// from the eye to the volume's centre.
  double radius = 0.0;
  /// Hard caps; a cell or set that would exceed them is clipped and counted in the stats
  /// (it happens where alpha is near 1).
  std::int64_t maxPerCell = 64;
  std::int64_t maxParticles = std::int64_t{1} << 26;
  ParticleGenerator generator = ParticleGenerator::Auto;
};

/// How to render: the shared settings, the method and its estimator, and the RNG keys.
struct FrameSettings {
  RenderSettings base;        // size, sample step, termination, shading, background
  Method method = Method::Ipbr;
  int ensembles = 16;         // Lr (O-PBR) or N (I-PBR); 1..kMaxEnsembles
  IpbrEstimator estimator = IpbrEstimator::Stochastic;
  std::uint32_t seed = 1;
  std::uint32_t frame = 0;    // part of the I-PBR RNG key, so successive frames differ
  ParticleSettings particles;
};

/// What to render: one step of a brick source, its field layers (at most kMaxFieldLayers) and
/// the meshes fused with them. `bricks` is not owned and must outlive the call.
struct FrameScene {
  BrickCache* bricks = nullptr;
  std::int64_t step = 0;
  std::vector<FieldLayer> layers;
  std::vector<TriangleMesh> meshes;
};

/// One frame: the scene, the camera and the settings.
struct FrameRequest {
  FrameScene scene;
  Camera camera;
  FrameSettings settings;
};

/// What one render did. Fields a back end has no use for stay 0.
struct FrameStats {
  Backend backend = Backend::Reference;
  Method method = Method::Ipbr;
  int ensembles = 0;
  double seconds = 0.0;            // whole render, finished
  double generationSeconds = 0.0;  // O-PBR particle generation
  std::int64_t particles = 0;      // over all Lr sets
  std::int64_t particleBytes = 0;
  std::int64_t cappedCells = 0;    // cells clipped by maxPerCell
  bool particleCapReached = false; // maxParticles clipped the set
  std::int64_t residentBricks = 0; // I-PBR
  std::int64_t brickBytes = 0;
  std::int64_t skippedBricks = 0;  // empty under the TFs: never uploaded, never sampled
  std::int64_t samples = 0;        // volume samples evaluated (ray casters that count them)
  std::int64_t skippedSamples = 0; // samples in bricks empty under the TFs
};

/// The checks every back end makes before it renders (RequestError naming the bad part): a
/// scene with bricks, a step and layer fields inside the dataset, at most kMaxFieldLayers
/// layers, a valid camera, image sides and ensembles within render_limits.hpp, a finite step
/// fraction in [kMinStepFraction, kMaxStepFraction], finite non-negative particle settings,
/// shading and background as validateRenderSettings says.
void validateFrameRequest(const FrameRequest& request);
/// Its parts, for callers that hold a request's pieces apart (the adaptive controller, the entry
/// points from before FrameRequest): each makes exactly the checks validateFrameRequest makes
/// for its part, with the same messages.
/// RenderSettings: image sides in [1, kMaxImageSide], the step fraction, a termination
/// transmittance in [0, 1], finite non-negative shading coefficients, background components in
/// [0, 1], threads >= 0.
void validateRenderSettings(const RenderSettings& settings);
/// FrameSettings: its base, ensembles in [1, kMaxEnsembles], the particle radius and caps.
void validateFrameSettings(const FrameSettings& settings);
/// The scene's selection of one dataset: the step, at most kMaxFieldLayers layers, each naming
/// a field the dataset has.
void validateFrameScene(const DatasetInfo& info, std::int64_t step, const std::vector<FieldLayer>& layers);

/// The radius `ParticleSettings::radius = 0` resolves to for this camera, image and volume: one
/// pixel's world footprint at the volume's centre (every back end that draws particles uses it).
double defaultParticleRadius(const Camera& camera, int width, int height, const GridGeometry& grid);

/// A back end. Not thread-safe: one caller at a time (a back end may use threads inside).
class Renderer {
public:
  virtual ~Renderer() = default;
  Renderer() = default;
  Renderer(const Renderer&) = delete;
  Renderer& operator=(const Renderer&) = delete;

  virtual Backend backend() const = 0;

  /// Renders one finished frame. Throws RequestError for an invalid request (naming it), a
  /// budget error (GpuBudgetExceeded) when the back end's memory account cannot hold what the
  /// method needs (nothing stays charged), DataError for unreadable bricks.
  virtual Image render(const FrameRequest& request, FrameStats* stats = nullptr) = 0;
};

} // namespace apbr::renderer
