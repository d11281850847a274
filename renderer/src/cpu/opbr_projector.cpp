#include "cpu/opbr_projector.hpp"

#include "apbr/renderer/errors.hpp"
#include "core/random.hpp"
#include "cpu/opbr_projector_simd.hpp"
#include "particles/generation_plan.hpp"

#include <tbb/parallel_for.h>

#include <glm/gtc/constants.hpp>

#include <algorithm>
#include <atomic>
#include <bit>
#include <chrono>
#include <cmath>
#include <cstring>
#include <limits>

namespace apbr::renderer::cpu {

namespace {

/// Largest reach of a footprint in pixels, as the GL pass (opbr_pass.cpp): bounds one
/// particle's work; only particles very close to the eye reach it.
constexpr float kMaxFootprintPixels = 32.0f;
/// Screen tiles of 64 x 64 pixels: a tile's 64-bit depth keys (32 KiB) stay in L1/L2 while its
/// bins are applied.
constexpr int kTileSide = 64;
/// Particles per binning task: fixed, so the bins (and so nothing at all) depend on threads.
constexpr std::size_t kChunk = std::size_t{1} << 16;

/// One covered pixel: the depth key's halves (the ray distance's float bits, then the particle
/// index, so the 64-bit minimum of (depthBits, index) is the GL pass's two-step "nearest, then
/// lowest index") and the pixel. 12 bytes, not a 64-bit key's padded 16: binning and the depth
/// test stream these, and move a quarter less memory.
struct Fragment {
  std::uint32_t depthBits, index, pixel;
  std::uint64_t key() const { return (static_cast<std::uint64_t>(depthBits) << 32) | index; }
};
static_assert(sizeof(Fragment) == 12);

/// The projection's buffers, charged to the account as GpuMemoryUse::Scratch before each is
/// allocated or grows, and released together once the frame's buffers are gone (declare it
/// before them). Thread-safe: the binning tasks grow their own chunk's buffers in parallel. A
/// charge that does not fit throws GpuBudgetExceeded before the buffer grows.
class ScratchCharges {
public:
  explicit ScratchCharges(GpuMemoryAccount& account) : account_(account) {}
  ~ScratchCharges() {
    if (held_ > 0) account_.release(GpuMemoryUse::Scratch, held_);
  }
  ScratchCharges(const ScratchCharges&) = delete;
  ScratchCharges& operator=(const ScratchCharges&) = delete;

  /// Room for n elements in v, the growth charged first. A buffer that grows again takes half
  /// as much more as it holds: the bins follow each set's fragment count, and an exact fit
  /// was allocated (and its pages faulted in) anew for most sets.
  template <typename T> void reserve(std::vector<T>& v, std::size_t n) {
    if (n <= v.capacity()) return;
    const std::size_t capacity = std::max(n, v.capacity() + v.capacity() / 2);
    const auto bytes = static_cast<std::int64_t>((capacity - v.capacity()) * sizeof(T));
    account_.charge(GpuMemoryUse::Scratch, bytes); // throws GpuBudgetExceeded
    held_ += bytes;
    v.reserve(capacity);
  }
  template <typename T> void resize(std::vector<T>& v, std::size_t n) {
    reserve(v, n);
    v.resize(n);
  }
  template <typename T> void assign(std::vector<T>& v, std::size_t n, const T& value) {
    reserve(v, n);
    v.assign(n, value);
  }
  /// Whether `bytes` more fit the account now: a buffer that only saves time (the colour
  /// tables) is left out where it does not, rather than refusing the frame.
  bool fits(std::int64_t bytes) const { return account_.available() >= bytes; }

private:
  GpuMemoryAccount& account_;
  std::atomic<std::int64_t> held_{0};
};

std::uint64_t depthKey(float t, std::uint32_t index) {
  return (static_cast<std::uint64_t>(std::bit_cast<std::uint32_t>(t)) << 32) | index;
}

/// The per-pixel rays and camera terms the footprint test uses (float, as the GL pass).
struct ProjectionCamera {
  glm::mat4 clipFromWorld{1.0f};
  glm::vec3 eye{0.0f}, forward{0.0f};
  float nearPlane = 0.0f, focal = 0.0f;
  bool perspective = true;
  int width = 0, height = 0;
  // Per pixel, as columns padded by a SIMD step (PixelRayColumns) for splatLarge: 24 bytes a pixel.
  std::vector<float> originX, originY, originZ, directionX, directionY, directionZ;
  PixelRayColumns columns() const {
    return {originX.data(), originY.data(), originZ.data(), directionX.data(), directionY.data(), directionZ.data()};
  }
  glm::vec3 origin(std::size_t p) const { return {originX[p], originY[p], originZ[p]}; }
  glm::vec3 direction(std::size_t p) const { return {directionX[p], directionY[p], directionZ[p]}; }
};

ProjectionCamera makeProjection(const Camera& camera, int width, int height, ScratchCharges& charges) {
  ProjectionCamera pc;
  glm::dmat4 flipY(1.0); // image row 0 at the top, as Camera::pixelRay
  flipY[1][1] = -1.0;
  pc.clipFromWorld = glm::mat4(flipY * camera.projectionMatrix(double(width) / double(height)) * camera.viewMatrix());
  pc.eye = glm::vec3(camera.eye);
  pc.forward = glm::vec3(glm::normalize(camera.target - camera.eye));
  pc.nearPlane = static_cast<float>(camera.nearPlane);
  pc.perspective = camera.projection == Projection::Perspective;
  const double half = pc.perspective ? std::tan(glm::radians(camera.fovYDegrees) * 0.5) : 0.5 * camera.orthoHeight;
  pc.focal = static_cast<float>(height / (2.0 * half));
  pc.width = width;
  pc.height = height;
  const std::size_t pixels = static_cast<std::size_t>(width) * static_cast<std::size_t>(height);
  for (auto* column : {&pc.originX, &pc.originY, &pc.originZ, &pc.directionX, &pc.directionY, &pc.directionZ})
    charges.assign(*column, pixels + splatLanes(), 0.0f);
  tbb::parallel_for(0, height, [&](int y) {
    for (int x = 0; x < width; ++x) {
      const Ray ray = camera.pixelRay(x + 0.5, y + 0.5, width, height);
      const std::size_t p = static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x);
      const glm::vec3 origin(ray.origin), direction(ray.direction);
      pc.originX[p] = origin.x;
      pc.originY[p] = origin.y;
      pc.originZ[p] = origin.z;
      pc.directionX[p] = direction.x;
      pc.directionY[p] = direction.y;
      pc.directionZ[p] = direction.z;
    }
  });
  return pc;
}

/// The pixel loop of a footprint of a pixel or more: every pixel whose ray passes within its radius.
template <typename Emit>
void splatLargeScalar(const ProjectionCamera& pc, const LargeFootprint& f, Emit&& emit) {
  const glm::vec3 p(f.position[0], f.position[1], f.position[2]);
  const std::uint64_t key = (static_cast<std::uint64_t>(f.depthBits) << 32) | f.index;
  for (int y = f.y0; y <= f.y1; ++y)
    for (int x = f.x0; x <= f.x1; ++x) {
      const std::size_t at = static_cast<std::size_t>(y) * static_cast<std::size_t>(pc.width) + static_cast<std::size_t>(x);
      // |v x d| for a unit d: the distance to the ray without the cancellation of |v|^2 - (v.d)^2.
      if (glm::length(glm::cross(p - pc.origin(at), pc.direction(at))) <= f.radius) emit(x, y, key);
    }
}

/// opbr_splat.comp for one particle: a footprint under a pixel to `emit` (at most one pixel),
/// a larger one to `large` (its pixel rectangle, for splatLargeScalar or splatLarge).
template <typename Emit, typename Large>
void splat(const ProjectionCamera& pc, const Particle& particle, std::uint32_t index, std::uint32_t ensemble,
           std::uint32_t seed, float radius, Emit&& emit, Large&& large) {
  const glm::vec3 p = particle.position;
  if (std::isnan(p.x) || std::isnan(p.y) || std::isnan(p.z)) return;
  const glm::vec4 clip = pc.clipFromWorld * glm::vec4(p, 1.0f);
  if (!(clip.w > 0.0f) || clip.z < -clip.w || clip.z > clip.w) return;
  float t, area, reach;
  if (pc.perspective) {
    const glm::vec3 toParticle = p - pc.eye;
    const float s = glm::length(toParticle);
    const float cosTheta = glm::dot(toParticle / s, pc.forward);
    t = s - pc.nearPlane / cosTheta;
    const float scale = radius * pc.focal / (s * cosTheta);
    area = glm::pi<float>() * scale * scale / cosTheta;
    reach = scale / cosTheta;
  } else {
    t = glm::dot(p - pc.eye, pc.forward) - pc.nearPlane;
    reach = radius * pc.focal;
    area = glm::pi<float>() * reach * reach;
  }
  if (!(t >= 0.0f)) return;
  const std::uint64_t key = depthKey(t, index);
  const float cx = (clip.x / clip.w * 0.5f + 0.5f) * static_cast<float>(pc.width);
  const float cy = (clip.y / clip.w * 0.5f + 0.5f) * static_cast<float>(pc.height);
  if (area < 1.0f) {
    // Under a pixel: the pixel holding the centre, with probability equal to the area, which
    // keeps the expected coverage (the GL pass's key and draw).
    const std::uint32_t k = hashKey(index, ensemble, seed, 0x6f706272u);
    if (static_cast<float>(pcgHash(k ^ pcgHash(0u)) >> 8) * 0x1.0p-24f >= area) return;
    const int px = static_cast<int>(std::floor(cx)), py = static_cast<int>(std::floor(cy));
    if (px >= 0 && py >= 0 && px < pc.width && py < pc.height) emit(px, py, key);
    return;
  }
  const float r = radius * std::min(1.0f, kMaxFootprintPixels / reach);
  reach = std::min(reach, kMaxFootprintPixels) + 1.0f;
  const int x0 = std::max(static_cast<int>(std::floor(cx - reach)), 0);
  const int y0 = std::max(static_cast<int>(std::floor(cy - reach)), 0);
  const int x1 = std::min(static_cast<int>(std::ceil(cx + reach)), pc.width - 1);
  const int y1 = std::min(static_cast<int>(std::ceil(cy + reach)), pc.height - 1);
  if (x0 > x1 || y0 > y1) return;
  large(LargeFootprint{{p.x, p.y, p.z}, r, x0, x1, y0, y1, static_cast<std::uint32_t>(key >> 32), index});
}

/// The particle's unit normal (particleNormal), or zero where it has none.
glm::vec3 normalOf(std::uint32_t attributes) {
  const std::optional<glm::vec3> n = particleNormal(attributes);
  return n ? *n : glm::vec3(0.0f);
}

} // namespace

/// What the sets depend on: the TF's colour is not part of it (particles keep their scalar and
/// the colour is applied at projection), so a colour edit reuses them.
struct ParticleSets::Key {
  struct Layer {
    std::size_t field = 0;
    std::vector<std::pair<double, double>> opacity;
    double dtRef = 0.0;
    bool operator==(const Layer&) const = default;
  };
  const BrickSource* source = nullptr; // a source's steps are immutable (as for BrickCache)
  std::int64_t step = 0;
  std::vector<Layer> layers;
  double radius = 0.0;
  std::uint32_t seed = 0;
  std::int64_t maxPerCell = 0, maxParticles = 0;
  bool operator==(const Key&) const = default;
};

struct ParticleSets::Entry {
  Key key;
  std::vector<ParticleSet> sets;
  std::int64_t bytes = 0;
};

ParticleSets::ParticleSets(GpuMemoryAccount& account, std::int64_t maxBytes) : account_(account), maxBytes_(maxBytes) {
  APBR_CHECK(maxBytes >= 0, "the particle set cache's byte limit must be >= 0");
}
ParticleSets::~ParticleSets() { release(); }

const std::vector<ParticleSet>& ParticleSets::sets() const {
  static const std::vector<ParticleSet> none;
  return entries_.empty() ? none : entries_.front().sets;
}

std::int64_t ParticleSets::bytes() const {
  std::int64_t total = 0;
  for (const Entry& e : entries_) total += e.bytes;
  return total;
}

void ParticleSets::dropLeastRecent() {
  if (entries_.back().bytes > 0) account_.release(GpuMemoryUse::Particles, entries_.back().bytes);
  entries_.pop_back();
}

bool ParticleSets::dropOtherKeys() {
  if (entries_.size() < 2) return false;
  while (entries_.size() > 1) dropLeastRecent();
  return true;
}

void ParticleSets::release() {
  while (!entries_.empty()) dropLeastRecent();
}

void ParticleSets::prepare(const FrameRequest& request, const BrickOccupancy& occupancy, double radius, int count,
                           int threads, FrameStats& stats) {
  Key key;
  key.source = &request.scene.bricks->source();
  key.step = request.scene.step;
  for (const FieldLayer& layer : request.scene.layers) {
    Key::Layer l;
    l.field = layer.field;
    for (const OpacityPoint& p : layer.tf.opacityPoints()) l.opacity.emplace_back(p.value, p.alpha);
    l.dtRef = layer.tf.dtRef();
    key.layers.push_back(std::move(l));
  }
  key.radius = radius;
  key.seed = request.settings.seed;
  key.maxPerCell = request.settings.particles.maxPerCell;
  key.maxParticles = request.settings.particles.maxParticles;
  const auto found = std::find_if(entries_.begin(), entries_.end(), [&](const Entry& e) { return e.key == key; });
  if (found != entries_.end()) {
    entries_.splice(entries_.begin(), entries_, found); // most recently used
  } else {
    entries_.push_front(Entry{std::move(key), {}, 0});
    while (entries_.size() > kMaxKeys) dropLeastRecent();
  }
  Entry& entry = entries_.front();

  const auto started = std::chrono::steady_clock::now();
  const int have = static_cast<int>(entry.sets.size());
  if (have < count) {
    try {
      const particles::GenerationPlan plan =
          particles::makeGenerationPlan(*entry.key.source, request.scene.step, request.scene.layers, occupancy, radius,
                                        entry.key.maxPerCell, entry.key.maxParticles);
      std::vector<ParticleSet> made =
          particles::generateSets(*request.scene.bricks, request.scene.step, plan, have, count - have, entry.key.seed, threads);
      for (ParticleSet& set : made) {
        const auto setBytes = static_cast<std::int64_t>(set.particles.size() * sizeof(Particle));
        while (entries_.size() > 1 && bytes() + setBytes > maxBytes_) dropLeastRecent();
        for (;;) {
          try {
            account_.charge(GpuMemoryUse::Particles, setBytes); // throws GpuBudgetExceeded
            break;
          } catch (const GpuBudgetExceeded&) {
            if (entries_.size() == 1) throw;
            dropLeastRecent(); // another key's sets make room
          }
        }
        entry.bytes += setBytes;
        entry.sets.push_back(std::move(set));
      }
    } catch (...) {
      release(); // nothing stays charged
      throw;
    }
  }
  stats.generationSeconds =
      have < count ? std::chrono::duration<double>(std::chrono::steady_clock::now() - started).count() : 0.0;
  stats.particles = 0;
  for (int e = 0; e < count; ++e) {
    const ParticleSet& s = entry.sets[static_cast<std::size_t>(e)];
    stats.particles += static_cast<std::int64_t>(s.particles.size());
    stats.cappedCells += s.cappedCells;
    stats.particleCapReached = stats.particleCapReached || s.capReached;
  }
  stats.particleBytes = bytes();
}

namespace {

/// Per pixel and set, the surface that survives the meshes' stochastic transparency (I-PBR's and
/// mesh.frag's keys): its distance (+inf: none) and shaded colour, indexed e * pixels + p.
struct MeshSurfaces {
  std::vector<float> distance;
  std::vector<glm::vec3> colour;
};

MeshSurfaces surviveMeshes(const FrameSetup& setup, int width, int height, int ensembles, ScratchCharges& charges) {
  const FrameRequest& request = *setup.request;
  const FrameSettings& settings = request.settings;
  const std::size_t pixels = static_cast<std::size_t>(width) * static_cast<std::size_t>(height);
  MeshSurfaces surfaces;
  charges.assign(surfaces.distance, pixels * static_cast<std::size_t>(ensembles), std::numeric_limits<float>::infinity());
  charges.assign(surfaces.colour, surfaces.distance.size(), glm::vec3(0.0f));
  tbb::parallel_for(0, height, [&](int y) {
    std::vector<reference::MeshHit> hits;
    for (int x = 0; x < width; ++x) {
      const Ray ray = request.camera.pixelRay(x + 0.5, y + 0.5, width, height);
      setup.meshes->intersectAll(ray, request.camera.farDistance(ray), hits);
      const std::size_t p = static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x);
      for (int e = 0; e < ensembles; ++e) {
        const std::uint32_t ensembleKey =
            pcgHash(settings.seed) ^ static_cast<std::uint32_t>(setup.firstEnsemble + e) ^ (settings.frame << 16);
        for (const reference::MeshHit& hit : hits) {
          const TriangleMesh& mesh = request.scene.meshes[hit.mesh];
          const std::uint32_t key = hashKey(static_cast<std::uint32_t>(x), static_cast<std::uint32_t>(y),
                                            hit.primitive ^ (hit.mesh << 24), ensembleKey);
          if (!(static_cast<float>(pcgHash(key ^ pcgHash(0u)) >> 8) * 0x1.0p-24f < mesh.opacity)) continue;
          glm::vec3 c = mesh.colour;
          if (setup.shading) {
            const float nl = std::min(std::abs(static_cast<float>(glm::dot(hit.normal, ray.direction))), 1.0f);
            c = c * (setup.ambient + setup.diffuse * nl) + glm::vec3(setup.specular * std::pow(nl, setup.shininess));
          }
          const std::size_t at = static_cast<std::size_t>(e) * pixels + p;
          surfaces.distance[at] = static_cast<float>(hit.t);
          surfaces.colour[at] = c;
          break;
        }
      }
    }
  });
  return surfaces;
}

/// One chunk's fragments as columns (opbr_projector_simd.hpp), with room for a SIMD step more.
struct ChunkFragments {
  std::vector<std::uint32_t> depthBits, index, pixel, tile, large;
  std::vector<std::uint32_t> fill; // the counting sort's next slot per tile
  std::size_t count = 0;
  /// Room for n fragments (the columns grow, never shrink).
  void reserve(std::size_t n, ScratchCharges& charges) {
    if (depthBits.size() >= n) return;
    for (auto* v : {&depthBits, &index, &pixel, &tile}) charges.resize(*v, n);
  }
  FragmentColumns columns(std::size_t at) {
    return {depthBits.data() + at, index.data() + at, pixel.data() + at, tile.data() + at};
  }
};

/// One set's fragments binned by screen tile: chunk c's fragments of tile t are
/// sorted[c][offsets[c][t] .. offsets[c][t + 1]) (a counting sort per chunk). The buffers are
/// kept across sets: after the first set nothing is allocated.
struct TileBins {
  std::vector<ChunkFragments> unsorted;
  std::vector<std::vector<Fragment>> sorted;
  std::vector<std::vector<std::uint32_t>> offsets;
  std::size_t chunks = 0;
};

/// Splats set `e` and bins its fragments; returns how many there are. The particles with a
/// footprint under a pixel go through the SIMD kernel, the others (and a chunk's tail shorter
/// than a SIMD step) through the scalar splat; both give the same fragments.
std::int64_t binSet(const ProjectionCamera& pc, const ParticleSet& set, int e, std::uint32_t seed, float radius,
                    int width, int tilesX, std::size_t tileCount, bool simd, TileBins& bins, ScratchCharges& charges) {
  const std::size_t count = set.particles.size();
  bins.chunks = (count + kChunk - 1) / kChunk;
  if (bins.unsorted.size() < bins.chunks) {
    charges.resize(bins.unsorted, bins.chunks);
    charges.resize(bins.sorted, bins.chunks);
    charges.resize(bins.offsets, bins.chunks);
  }
  SplatCamera camera;
  std::memcpy(camera.clipFromWorld, &pc.clipFromWorld[0][0], sizeof camera.clipFromWorld);
  for (int a = 0; a < 3; ++a) {
    camera.eye[a] = pc.eye[a];
    camera.forward[a] = pc.forward[a];
  }
  camera.nearPlane = pc.nearPlane;
  camera.focal = pc.focal;
  camera.radius = radius;
  camera.perspective = pc.perspective;
  camera.width = pc.width;
  camera.height = pc.height;
  camera.tilesX = tilesX;
  camera.tileShift = std::countr_zero(static_cast<unsigned>(kTileSide));
  camera.ensemble = static_cast<std::uint32_t>(e);
  camera.seed = seed;
  const std::size_t lanes = splatLanes();
  tbb::parallel_for(std::size_t{0}, bins.chunks, [&](std::size_t c) {
    ChunkFragments& out = bins.unsorted[c];
    const std::size_t begin = c * kChunk, end = std::min(count, (c + 1) * kChunk);
    const std::size_t vectorEnd = simd ? begin + (end - begin) / lanes * lanes : begin;
    out.reserve(end - begin + lanes, charges);
    charges.resize(out.large, end - begin + lanes);
    std::size_t large = 0;
    out.count = vectorEnd == begin ? 0 : splatSubPixel(camera, set.particles.data(), static_cast<std::uint32_t>(begin),
                              static_cast<std::uint32_t>(vectorEnd), out.columns(0), out.large.data(), large);
    auto emit = [&](int x, int y, std::uint64_t key) {
      if (out.count == out.depthBits.size()) out.reserve(2 * out.count, charges);
      out.depthBits[out.count] = static_cast<std::uint32_t>(key >> 32);
      out.index[out.count] = static_cast<std::uint32_t>(key);
      out.pixel[out.count] = static_cast<std::uint32_t>(y) * static_cast<std::uint32_t>(width) + static_cast<std::uint32_t>(x);
      out.tile[out.count] = static_cast<std::uint32_t>(y / kTileSide) * static_cast<std::uint32_t>(tilesX) +
                            static_cast<std::uint32_t>(x / kTileSide);
      ++out.count;
    };
    const PixelRayColumns rays = pc.columns();
    auto splatLargeFootprint = [&](const LargeFootprint& f) {
      if (!simd) {
        splatLargeScalar(pc, f, emit);
        return;
      }
      const std::size_t most = static_cast<std::size_t>(f.x1 - f.x0 + 1) * static_cast<std::size_t>(f.y1 - f.y0 + 1) + lanes;
      if (out.count + most > out.depthBits.size()) out.reserve(std::max(2 * out.depthBits.size(), out.count + most), charges);
      out.count += splatLarge(camera, rays, f, out.columns(out.count));
    };
    for (std::size_t k = 0; k < large; ++k) {
      const std::uint32_t i = out.large[k];
      splat(pc, set.particles[i], i, static_cast<std::uint32_t>(e), seed, radius, emit, splatLargeFootprint);
    }
    for (std::size_t i = vectorEnd; i < end; ++i)
      splat(pc, set.particles[i], static_cast<std::uint32_t>(i), static_cast<std::uint32_t>(e), seed, radius, emit,
            splatLargeFootprint);

    std::vector<std::uint32_t>& start = bins.offsets[c];
    charges.assign(start, tileCount + 1, 0u);
    for (std::size_t f = 0; f < out.count; ++f) ++start[out.tile[f] + 1];
    for (std::size_t t = 0; t < tileCount; ++t) start[t + 1] += start[t];
    std::vector<Fragment>& sorted = bins.sorted[c];
    charges.resize(sorted, out.count);
    std::vector<std::uint32_t>& fill = out.fill;
    charges.reserve(fill, tileCount);
    fill.assign(start.begin(), start.end() - 1);
    for (std::size_t f = 0; f < out.count; ++f) sorted[fill[out.tile[f]]++] = {out.depthBits[f], out.index[f], out.pixel[f]};
  });
  std::int64_t fragments = 0;
  for (std::size_t c = 0; c < bins.chunks; ++c) fragments += static_cast<std::int64_t>(bins.sorted[c].size());
  return fragments;
}

/// The colour of particle `index` of `set`: its layer's TF at its scalar, shaded with its normal.
/// The TF colour of every 16-bit scalar code of each layer, for one quantisation per layer
/// (the sets of one key share it): a lookup per pixel and set instead of a TF evaluation.
struct ColourTables {
  std::vector<ScalarQuantisation> quantisation;
  std::vector<std::vector<glm::vec3>> colour; // [layer][code]
};

/// Each layer's colour per 16-bit scalar code, where the tables fit the budget beside what the
/// frame holds; none otherwise (a small session budget: particleColour then evaluates the TF
/// per particle, the same colours more slowly).
ColourTables makeColourTables(const FrameSetup& setup, const ParticleSet& set, ScratchCharges& charges) {
  ColourTables t;
  const auto layers = static_cast<std::int64_t>(set.quantisation.size());
  const std::int64_t bytes =
      layers * (static_cast<std::int64_t>(sizeof(set.quantisation.front()) + sizeof(std::vector<glm::vec3>)) +
                (std::int64_t{1} << 16) * static_cast<std::int64_t>(sizeof(glm::vec3)));
  if (!charges.fits(bytes)) return t;
  charges.reserve(t.quantisation, set.quantisation.size());
  t.quantisation = set.quantisation;
  charges.resize(t.colour, set.quantisation.size());
  for (std::vector<glm::vec3>& colours : t.colour) charges.resize(colours, std::size_t{1} << 16);
  tbb::parallel_for(std::size_t{0}, set.quantisation.size(), [&](std::size_t l) {
    for (std::uint32_t code = 0; code < (1u << 16); ++code)
      t.colour[l][code] = setup.tfs[l].colour(set.quantisation[l].decode(code));
  });
  return t;
}

/// The unit normal of every 16-bit normal code (particleNormal), zero for "no normal".
const std::vector<glm::vec3>& normalTable() {
  static const std::vector<glm::vec3> table = [] {
    std::vector<glm::vec3> t(std::size_t{1} << 16);
    for (std::uint32_t code = 0; code < (1u << 16); ++code) t[code] = normalOf(code << 16);
    return t;
  }();
  return table;
}

glm::vec3 particleColour(const FrameSetup& setup, const ColourTables& tables, const std::vector<std::uint8_t>& tablesApply,
                         const ParticleSet& set, std::uint32_t index,
                         const glm::vec3& direction) {
  std::size_t layer = 0;
  for (std::size_t l = 1; l + 1 < set.layerBegin.size(); ++l)
    if (static_cast<std::int64_t>(index) >= set.layerBegin[l]) layer = l;
  const std::uint32_t attributes = set.particles[index].attributes;
  const std::uint32_t code = particleScalarCode(attributes);
  // The table holds this set's colours where its quantisation is the tables' (tablesApply, once a set).
  glm::vec3 c = tablesApply[layer] ? tables.colour[layer][code] : setup.tfs[layer].colour(set.quantisation[layer].decode(code));
  if (!setup.shading) return c;
  const glm::vec3 n = normalTable()[attributes >> 16];
  const float length = glm::length(n);
  if (!(length > 0.0f)) return c * (setup.ambient + setup.diffuse);
  const float nl = std::min(std::abs(glm::dot(n / length, direction)), 1.0f);
  return c * (setup.ambient + setup.diffuse * nl) + glm::vec3(setup.specular * std::pow(nl, setup.shininess));
}

/// What the resolve of one set writes into: the running sum and the last set's depth per pixel.
struct Resolve {
  std::vector<glm::vec4> sum;
  std::vector<float> depth;
  std::vector<std::uint64_t> winners;
};

/// Depth test and resolve of set `e` in one tile (a tile's pixels are one task's alone).
void resolveTile(const FrameSetup& setup, const ColourTables& tables, const std::vector<std::uint8_t>& tablesApply,
                 const ProjectionCamera& pc, const ParticleSet& set,
                 int e, const MeshSurfaces& surfaces, const TileBins& bins, std::size_t tile, int width, int height,
                 int tilesX, Resolve& out) {
  const std::size_t pixels = static_cast<std::size_t>(width) * static_cast<std::size_t>(height);
  const glm::vec4 background(setup.request->settings.base.background);
  const int tx = static_cast<int>(tile) % tilesX, ty = static_cast<int>(tile) / tilesX;
  const int x0 = tx * kTileSide, y0 = ty * kTileSide;
  const int x1 = std::min(width, x0 + kTileSide), y1 = std::min(height, y0 + kTileSide);
  auto pixelOf = [&](int x, int y) { return static_cast<std::size_t>(y) * static_cast<std::size_t>(width) + static_cast<std::size_t>(x); };
  for (int y = y0; y < y1; ++y)
    for (int x = x0; x < x1; ++x) {
      const std::size_t p = pixelOf(x, y);
      // The surviving surface occludes the particles behind it (opbr_clear.comp).
      const float t = setup.meshes ? surfaces.distance[static_cast<std::size_t>(e) * pixels + p]
                                   : std::numeric_limits<float>::infinity();
      out.winners[p] = depthKey(t, 0xffffffffu);
    }
  for (std::size_t c = 0; c < bins.chunks; ++c)
    for (std::uint32_t i = bins.offsets[c][tile], end = bins.offsets[c][tile + 1]; i < end; ++i) {
      const Fragment& f = bins.sorted[c][i];
      out.winners[f.pixel] = std::min(out.winners[f.pixel], f.key());
    }
  // The winners lie anywhere in the set (20 MB a set at Lr 16 on ch2): their attributes are
  // asked for the whole tile ahead of the colour loop, so the cache misses overlap instead of
  // coming one by one.
  for (int y = y0; y < y1; ++y)
    for (int x = x0; x < x1; ++x) {
      const auto index = static_cast<std::uint32_t>(out.winners[pixelOf(x, y)] & 0xffffffffu);
      if (index != 0xffffffffu) __builtin_prefetch(&set.particles[index]);
    }
  for (int y = y0; y < y1; ++y)
    for (int x = x0; x < x1; ++x) {
      const std::size_t p = pixelOf(x, y);
      const auto index = static_cast<std::uint32_t>(out.winners[p] & 0xffffffffu);
      const float t = std::bit_cast<float>(static_cast<std::uint32_t>(out.winners[p] >> 32));
      glm::vec4 rgba;
      if (index != 0xffffffffu)
        rgba = glm::vec4(particleColour(setup, tables, tablesApply, set, index, pc.direction(p)), 1.0f);
      else if (t < std::numeric_limits<float>::infinity())
        rgba = glm::vec4(surfaces.colour[static_cast<std::size_t>(e) * pixels + p], 1.0f);
      else
        rgba = background;
      out.sum[p] += rgba;
      out.depth[p] = t; // as the GL pass: the last set's depth
    }
}

} // namespace

Image projectParticles(const FrameSetup& setup, const std::vector<ParticleSet>& sets, double radiusWorld,
                       GpuMemoryAccount& account, std::int64_t* projected) {
  const FrameSettings& settings = setup.request->settings;
  const int width = settings.base.width, height = settings.base.height;
  ScratchCharges charges(account); // before every buffer below: released after they are freed
  const ProjectionCamera pc = makeProjection(setup.request->camera, width, height, charges);
  const int tilesX = (width + kTileSide - 1) / kTileSide, tilesY = (height + kTileSide - 1) / kTileSide;
  const auto tileCount = static_cast<std::size_t>(tilesX * tilesY);
  const int ensembles = settings.ensembles;
  const std::size_t pixels = static_cast<std::size_t>(width) * static_cast<std::size_t>(height);

  const MeshSurfaces surfaces = setup.meshes ? surviveMeshes(setup, width, height, ensembles, charges) : MeshSurfaces{};
  Resolve out;
  charges.assign(out.sum, pixels, glm::vec4(0.0f));
  charges.assign(out.depth, pixels, std::numeric_limits<float>::infinity());
  charges.assign(out.winners, pixels, std::uint64_t{0});
  TileBins bins;
  const ColourTables tables =
      sets.empty() || ensembles < 1 ? ColourTables{} : makeColourTables(setup, sets.front(), charges);
  std::vector<std::uint8_t> tablesApply;
  std::int64_t fragments = 0;
  for (int e = 0; e < ensembles; ++e) {
    const ParticleSet& set = sets[static_cast<std::size_t>(setup.firstEnsemble + e)];
    fragments += binSet(pc, set, setup.firstEnsemble + e, settings.seed, static_cast<float>(radiusWorld), width, tilesX,
                        tileCount, setup.simd, bins, charges);
    charges.resize(tablesApply, set.quantisation.size());
    for (std::size_t l = 0; l < tablesApply.size(); ++l)
      tablesApply[l] = l < tables.quantisation.size() && set.quantisation[l] == tables.quantisation[l] ? 1 : 0;
    tbb::parallel_for(std::size_t{0}, tileCount, [&](std::size_t tile) {
      resolveTile(setup, tables, tablesApply, pc, set, e, surfaces, bins, tile, width, height, tilesX, out);
    });
  }
  if (projected) *projected = fragments;
  Image image(width, height);
  const float inverse = 1.0f / static_cast<float>(ensembles);
  for (std::size_t p = 0; p < pixels; ++p) {
    for (int c = 0; c < 4; ++c) image.rgba[4 * p + static_cast<std::size_t>(c)] = out.sum[p][c] * inverse;
    image.depth[p] = out.depth[p];
  }
  return image;
}

} // namespace apbr::renderer::cpu
