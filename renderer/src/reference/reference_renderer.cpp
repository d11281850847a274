// The CPU reference ray caster: the ground truth for every accuracy test and benchmark. Later
// renderers (O-PBR, I-PBR) must converge to what this file computes, so the rule is written out
// here in full; a change to it is a change to every accuracy number.
//
// THE SAMPLING RULE
//
// 1. Rays. Pixel (i, j) of a W x H image (row 0 at the top) casts Camera::pixelRay(i + 0.5,
//    j + 0.5): origin on the near plane, unit direction d, parameter t = world distance from the
//    origin, ending on the far plane (Camera::farDistance). All distances and steps are world
//    units.
// 2. The volume is the box [-0.5, dims - 0.5]^3 of index space (cell-centred voxels). The ray is
//    mapped into index space by inverse(worldFromIndex) only to intersect that box and to find
//    sample positions; the map is affine, so index point o' + t d' belongs to the same t.
// 3. Intervals. The ray's span inside the box, [tIn, tOut] clipped to [0, tFar], is cut at every
//    mesh hit into intervals. An interval of length L gets n = ceil(L / dt) equal segments of
//    length h = L / n, dt = referenceStepLength() (stepFraction x smallest world spacing), with
//    one sample at each segment's midpoint standing for the whole segment. A homogeneous slab of
//    extinction sigma and colour c over length L therefore gives exactly c (1 - exp(-sigma L)),
//    for any step.
// 4. A sample, for each field layer: the field is interpolated trilinearly in double precision,
//    the point clamped to [0, dims - 1] first (clamp-to-edge: a constant field is constant up to
//    the box faces). Missing voxels (NaN, or the field's missingValue) drop out: the valid
//    corners are renormalised, and their total trilinear weight w scales the extinction, so
//    a_i = 1 - (1 - a_tf(v))^(w h / dtRef) and sigma_i = w sigma_tf(v); no valid corner means no
//    medium. Infinite voxels count as the TF's end values (TransferFunction::valueLow/High).
//    Colour c_i = TF colour, shaded (5). The layers are independent media in one segment: their
//    extinctions add and each emits in proportion to its share of the extinction,
//        alpha = 1 - prod_i (1 - a_i),   colour = sum_i sigma_i c_i / sum_i sigma_i
//    (equal weights over the contributing layers if every sigma_i rounds to 0). Both are
//    symmetric, so the layer order does not matter, and exact for homogeneous media.
// 5. Shading (RenderSettings::shading, see Shading): each layer's colour is shaded with its own
//    field's gradient, and only where its a_i > 0. Gradient: central differences of the
//    interpolated field (the same function as in 4) at +-1 voxel along each index axis, mapped to
//    world by the inverse transpose of the index-to-world Jacobian; where one side has no valid
//    voxel the one-sided difference with the sample itself is used, where neither has, 0.
//    Headlight Blinn-Phong, two-sided: c (ambient + diffuse |n.l|) + specular |n.h|^shininess
//    with l = h = -d; a zero or non-finite gradient gives c (ambient + diffuse).
// 6. Meshes: every crossing of the ray with every mesh in [0, tFar] (inside or outside the box),
//    found by Embree and refined in double precision (reference/mesh_scene.hpp), is composited
//    at its t with the mesh's opacity and its colour shaded as in 5 with the triangle's normal,
//    in exact order with the volume segments (a hit lies between the intervals it separates).
// 7. Compositing, front to back, premultiplied: C += T alpha c, A += T alpha, T *= 1 - alpha.
//    The ray stops once T < terminationTransmittance; the background is composited behind with
//    whatever T is left: rgba = (C + T bg.rgb, A + T bg.a). Output as float (premultiplied).
// 8. Depth: the t at which A first reaches 0.5; inside a segment, found from the segment's own
//    exponential fall of T (so it moves smoothly with the camera); a mesh hit's own t; +inf if A
//    never reaches 0.5 (the background does not count).
// 9. Empty-space skipping (RenderSettings::skipEmptyBricks) leaves a sample out when, for every
//    layer, the TF's largest alpha over the hull of the value ranges (BrickSource::brickRange,
//    widened for infinite voxels) of the bricks holding the sample's 8 voxels is 0. Every
//    interpolated value lies in that hull (the interpolation is clamped to its corners' range),
//    so such a sample has alpha exactly 0 and leaving it out changes no bit of the image.
// 10. Determinism: each pixel is computed alone, by one thread, in a fixed order; the image is
//    bit-identical for any thread count and any run.
#include "apbr/renderer/reference_renderer.hpp"

#include "core/parallel.hpp"

#include "apbr/renderer/errors.hpp"
#include "reference/mesh_scene.hpp"
#include "reference/volume_sampler.hpp"

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <exception>
#include <limits>
#include <mutex>
#include <string>
#include <thread>

namespace apbr::renderer {

double referenceStepLength(const GridGeometry& grid, double stepFraction) {
  const glm::dmat3 jacobian(grid.worldFromIndex());
  return stepFraction * std::min({glm::length(jacobian[0]), glm::length(jacobian[1]), glm::length(jacobian[2])});
}

namespace {

using reference::BrickReader;
using reference::FieldSample;
using reference::LayerModel;
using reference::MeshHit;
using reference::MeshScene;
using reference::Stencil;
using reference::VolumeModel;

constexpr double kInfinity = std::numeric_limits<double>::infinity();

bool finite(double v) { return std::isfinite(v); }

/// Blinn-Phong headlight, two-sided (see Shading): with the light at the eye, h = l = -d.
glm::dvec3 shade(const glm::dvec3& c, const glm::dvec3& normal, bool hasNormal, const glm::dvec3& direction,
                 const Shading& s) {
  if (!s.enabled) return c;
  if (!hasNormal) return c * (s.ambient + s.diffuse);
  const double nl = std::min(std::abs(glm::dot(normal, direction)), 1.0);
  return c * (s.ambient + s.diffuse * nl) + glm::dvec3(s.specular * std::pow(nl, s.shininess));
}

/// Front-to-back accumulation of one pixel (rule 7 and 8).
struct Accumulator {
  glm::dvec3 colour{0.0};
  double opacity = 0.0; // A, summed directly: 1 - T would cancel for thin media
  double transmittance = 1.0;
  double depth = kInfinity;
  bool done = false;

  /// A segment [start, start + length] (length 0 for a surface) of opacity alpha, whose
  /// transmittance 1 - alpha the caller passes as computed without cancellation.
  void add(double alpha, double segmentTransmittance, const glm::dvec3& c, double start, double length,
           double termination) {
    const double before = opacity;
    const double t0 = transmittance;
    const double weight = t0 * alpha;
    colour += weight * c;
    opacity += weight;
    if (depth == kInfinity && before < 0.5 && opacity >= 0.5) {
      // Inside a homogeneous segment T(s) = T0 exp(-sigma s) with exp(-sigma length) = 1 - alpha,
      // so A reaches 0.5 at s = length ln(1 - (0.5 - A0) / T0) / ln(1 - alpha).
      double s = 0.0;
      if (length > 0.0 && alpha < 1.0) {
        s = length * std::log1p(-(0.5 - before) / t0) / std::log1p(-alpha);
        s = finite(s) ? std::clamp(s, 0.0, length) : 0.0;
      }
      depth = start + s;
    }
    transmittance = t0 * segmentTransmittance;
    if (transmittance <= 0.0 || transmittance < termination) done = true;
  }
};

struct ThreadState {
  explicit ThreadState(BrickReader r) : reader(std::move(r)) {}
  BrickReader reader;
  std::vector<MeshHit> hits;
  std::vector<std::uint8_t> layerEmpty;
  std::int64_t samples = 0;
  std::int64_t skipped = 0;
};

/// One render's fixed state (camera, grid maps, volume and mesh models) and the per-pixel rules.
class RayCaster {
public:
  RayCaster(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
            const std::vector<TriangleMesh>& meshes, const Camera& camera, const RenderSettings& settings)
      : bricks_(bricks), step_(step), meshes_(meshes), camera_(camera), settings_(settings),
        volume_(bricks.source(), step, layers, settings.skipEmptyBricks && !layers.empty()), meshScene_(meshes) {
    const GridGeometry& grid = bricks.source().info().grid;
    const glm::dmat4 worldFromIndex = grid.worldFromIndex();
    indexFromWorld_ = glm::inverse(worldFromIndex);
    // f_world(x) = f_index(M^-1 x) => grad_world = M^-T grad_index (M: the Jacobian).
    worldFromIndexGradient_ = glm::transpose(glm::dmat3(indexFromWorld_));
    dt_ = referenceStepLength(grid, settings.stepFraction);
    boxHigh_ = grid.indexBoxMax();
    boxLow_ = grid.indexBoxMin();
  }

  void renderRow(int y, ThreadState& state, Image& image) {
    for (int x = 0; x < settings_.width; ++x) {
      const std::size_t p = static_cast<std::size_t>(y) * static_cast<std::size_t>(settings_.width) + static_cast<std::size_t>(x);
      renderPixel(x, y, state, &image.rgba[4 * p], &image.depth[p]);
    }
  }

  ThreadState makeThreadState() { return ThreadState(BrickReader(bricks_, step_, volume_)); }

private:
  void renderPixel(int x, int y, ThreadState& state, float* rgba, float* depth) {
    const Ray ray = camera_.pixelRay(x + 0.5, y + 0.5, settings_.width, settings_.height);
    const double tFar = camera_.farDistance(ray);
    const glm::dvec3 o = glm::dvec3(indexFromWorld_ * glm::dvec4(ray.origin, 1.0));
    const glm::dvec3 d = glm::dmat3(indexFromWorld_) * ray.direction;

    double spanBegin = 0.0, spanEnd = -1.0; // empty unless there is a volume on the ray
    if (!volume_.layers().empty()) {
      double tIn = -kInfinity, tOut = kInfinity;
      for (int a = 0; a < 3; ++a) {
        if (d[a] == 0.0) {
          if (o[a] < boxLow_[a] || o[a] > boxHigh_[a]) tOut = -kInfinity;
          continue;
        }
        const double t1 = (boxLow_[a] - o[a]) / d[a], t2 = (boxHigh_[a] - o[a]) / d[a];
        tIn = std::max(tIn, std::min(t1, t2));
        tOut = std::min(tOut, std::max(t1, t2));
      }
      spanBegin = std::max(tIn, 0.0);
      spanEnd = std::min(tOut, tFar);
    }
    if (meshScene_.empty()) state.hits.clear();
    else meshScene_.intersectAll(ray, tFar, state.hits);

    Accumulator acc;
    double cursor = spanBegin;
    for (const MeshHit& hit : state.hits) {
      if (cursor < spanEnd && hit.t > cursor) {
        const double end = std::min(hit.t, spanEnd);
        integrate(cursor, end, o, d, ray.direction, state, acc);
        cursor = end;
      }
      if (acc.done) break;
      const TriangleMesh& mesh = meshes_[hit.mesh];
      const double alpha = mesh.opacity;
      if (alpha > 0.0)
        acc.add(alpha, 1.0 - alpha, shade(glm::dvec3(mesh.colour), hit.normal, true, ray.direction, settings_.shading),
                hit.t, 0.0, settings_.terminationTransmittance);
      if (acc.done) break;
    }
    if (!acc.done && cursor < spanEnd) integrate(cursor, spanEnd, o, d, ray.direction, state, acc);

    const glm::dvec4& bg = settings_.background;
    rgba[0] = static_cast<float>(acc.colour.r + acc.transmittance * bg.r);
    rgba[1] = static_cast<float>(acc.colour.g + acc.transmittance * bg.g);
    rgba[2] = static_cast<float>(acc.colour.b + acc.transmittance * bg.b);
    rgba[3] = static_cast<float>(acc.opacity + acc.transmittance * bg.a);
    *depth = static_cast<float>(acc.depth);
  }

  /// Rule 3: one interval [from, to] of the volume span, in ceil(L / dt) equal segments.
  void integrate(double from, double to, const glm::dvec3& o, const glm::dvec3& d, const glm::dvec3& direction,
                 ThreadState& state, Accumulator& acc) {
    const double length = to - from;
    const auto n = std::max<std::int64_t>(1, static_cast<std::int64_t>(std::ceil(length / dt_)));
    const double h = length / static_cast<double>(n);
    for (std::int64_t k = 0; k < n && !acc.done; ++k) {
      const double start = from + static_cast<double>(k) * h;
      const double mid = from + (static_cast<double>(k) + 0.5) * h;
      sample(o + mid * d, h, start, direction, state, acc);
    }
  }

  /// Rules 4, 5 and 9 for the segment of length h starting at `start` (world t).
  void sample(const glm::dvec3& p, double h, double start, const glm::dvec3& direction, ThreadState& state,
              Accumulator& acc) {
    const Stencil stencil = reference::stencilAt(p, volume_.dims());
    const auto& layers = volume_.layers();
    if (volume_.skipping()) {
      state.layerEmpty.resize(layers.size());
      bool all = true;
      for (std::size_t i = 0; i < layers.size(); ++i) {
        state.layerEmpty[i] = volume_.emptyAt(i, stencil);
        all = all && state.layerEmpty[i];
      }
      if (all) {
        ++state.skipped;
        return;
      }
    }
    ++state.samples;
    double logTransmittance = 0.0, sumSigma = 0.0, singleAlpha = 0.0;
    glm::dvec3 sumSigmaColour(0.0), sumColour(0.0), singleColour(0.0);
    int contributing = 0;
    for (std::size_t i = 0; i < layers.size(); ++i) {
      if (volume_.skipping() && state.layerEmpty[i]) continue; // alpha exactly 0 there (rule 9)
      const LayerModel& layer = layers[i];
      const FieldSample fs = reference::interpolate(state.reader, layer, stencil);
      if (!(fs.weight > 0.0)) continue;
      const TransferFunction& tf = *layer.tf;
      const double alphaTf = tf.alpha(fs.value);
      const double a = TransferFunction::correctOpacity(alphaTf, fs.weight * h / tf.dtRef());
      if (!(a > 0.0)) continue;
      const double sigma = TransferFunction::extinctionOf(alphaTf, tf.dtRef()) * fs.weight;
      glm::dvec3 c = tf.colour(fs.value);
      if (settings_.shading.enabled) {
        glm::dvec3 normal(0.0);
        const bool hasNormal = worldNormal(state.reader, layer, p, fs.value, normal);
        c = shade(c, normal, hasNormal, direction, settings_.shading);
      }
      logTransmittance += std::log1p(-a); // -inf for a = 1, which exp and expm1 handle
      sumSigma += sigma;
      sumSigmaColour += sigma * c;
      sumColour += c;
      singleAlpha = a;
      singleColour = c;
      ++contributing;
    }
    if (contributing == 0) return;
    if (contributing == 1) { // the same formulas, without their rounding
      acc.add(singleAlpha, 1.0 - singleAlpha, singleColour, start, h, settings_.terminationTransmittance);
      return;
    }
    const glm::dvec3 colour = sumSigma > 0.0 ? sumSigmaColour / sumSigma : sumColour / static_cast<double>(contributing);
    acc.add(-std::expm1(logTransmittance), std::exp(logTransmittance), colour, start, h, settings_.terminationTransmittance);
  }

  /// Rule 5: the world-space unit gradient of a layer's field at index point p; false where it
  /// is zero or not finite.
  bool worldNormal(BrickReader& reader, const LayerModel& layer, const glm::dvec3& p, double centre, glm::dvec3& normal) {
    glm::dvec3 g(0.0);
    for (int a = 0; a < 3; ++a) {
      glm::dvec3 plus = p, minus = p;
      plus[a] += 1.0;
      minus[a] -= 1.0;
      const FieldSample fp = reference::interpolate(reader, layer, reference::stencilAt(plus, volume_.dims()));
      const FieldSample fm = reference::interpolate(reader, layer, reference::stencilAt(minus, volume_.dims()));
      const bool vp = fp.weight > 0.0, vm = fm.weight > 0.0;
      g[a] = vp && vm ? 0.5 * (fp.value - fm.value) : vp ? fp.value - centre : vm ? centre - fm.value : 0.0;
    }
    const glm::dvec3 world = worldFromIndexGradient_ * g;
    const double length = glm::length(world);
    if (!(length > 0.0) || !finite(length)) return false;
    normal = world / length;
    return true;
  }

  BrickCache& bricks_;
  std::int64_t step_;
  const std::vector<TriangleMesh>& meshes_;
  const Camera& camera_;
  const RenderSettings& settings_;
  VolumeModel volume_;
  MeshScene meshScene_;
  glm::dmat4 indexFromWorld_{1.0};
  glm::dmat3 worldFromIndexGradient_{1.0};
  glm::dvec3 boxLow_{0.0}, boxHigh_{0.0};
  double dt_ = 1.0;
};

/// The one check the reference adds to validateFrameRequest's: its rays are mapped into index
/// space by the inverse of the grid's placement, which must exist.
void validateGrid(const DatasetInfo& info) {
  const glm::dmat4 m = info.grid.worldFromIndex();
  bool affine = m[0][3] == 0.0 && m[1][3] == 0.0 && m[2][3] == 0.0 && m[3][3] == 1.0;
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 4; ++r) affine = affine && finite(m[c][r]);
  const double volume = info.grid.cellVolume();
  if (!affine || !(volume > 0.0) || !finite(volume))
    throw DataError("dataset '" + info.name + "': the grid's placement is not an invertible affine map");
}

/// Renders a validated request: rows handed out through one counter; a pixel's value never
/// depends on which thread computed it, so the image is the same for any thread count.
Image castRays(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
               const std::vector<TriangleMesh>& meshes, const Camera& camera, const RenderSettings& settings,
               ReferenceStats& stats) {
  RayCaster caster(bricks, step, layers, meshes, camera, settings);
  Image image(settings.width, settings.height);
  std::atomic<int> nextRow{0};
  std::atomic<std::int64_t> samples{0}, skipped{0};
  runWorkers(workerCount(settings.threads, settings.height), [&](int, const std::atomic<bool>& failed) {
    ThreadState state = caster.makeThreadState();
    for (int y = nextRow++; y < settings.height && !failed; y = nextRow++) caster.renderRow(y, state, image);
    samples += state.samples;
    skipped += state.skipped;
  });
  stats.samples = samples;
  stats.skippedSamples = skipped;
  return image;
}

double secondsSince(std::chrono::steady_clock::time_point start) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
}

} // namespace

Image renderReference(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                      const std::vector<TriangleMesh>& meshes, const Camera& camera, const RenderSettings& settings,
                      ReferenceStats* stats) {
  const auto started = std::chrono::steady_clock::now();
  validateRenderSettings(settings);
  validateFrameScene(bricks.source().info(), step, layers);
  camera.validate();
  validateGrid(bricks.source().info());
  ReferenceStats counted;
  Image image = castRays(bricks, step, layers, meshes, camera, settings, counted);
  counted.seconds = secondsSince(started);
  if (stats) *stats = counted;
  return image;
}

Image ReferenceRenderer::render(const FrameRequest& request, FrameStats* stats) {
  const auto started = std::chrono::steady_clock::now();
  validateFrameRequest(request);
  const FrameScene& scene = request.scene;
  validateGrid(scene.bricks->source().info());
  ReferenceStats counted;
  Image image =
      castRays(*scene.bricks, scene.step, scene.layers, scene.meshes, request.camera, request.settings.base, counted);
  if (stats) {
    *stats = FrameStats{};
    stats->backend = Backend::Reference;
    stats->method = request.settings.method;
    stats->samples = counted.samples;
    stats->skippedSamples = counted.skippedSamples;
    stats->seconds = secondsSince(started);
  }
  return image;
}

} // namespace apbr::renderer
