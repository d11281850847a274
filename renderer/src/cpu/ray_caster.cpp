#include "cpu/ray_caster.hpp"

#include "core/random.hpp"
#include "cpu/expected_composite.hpp"
#include "cpu/layer_sample.hpp"
#include "cpu/simd_samples.hpp"

#include <algorithm>
#include <cmath>
#include <limits>

namespace apbr::renderer::cpu {

namespace {

constexpr double kInfinity = std::numeric_limits<double>::infinity();
/// How far (in segments h) a sample must lie before a run's exit to be taken as inside the run.
constexpr double kRunMargin = 1e-4;

/// Uniform in [0, 1) for counter `counter` of stream `key`: RandomStream's value, drawn at any
/// counter directly (random.glsl: RandomStream(key, counter) then uniform01).
float uniformAt(std::uint32_t key, std::uint32_t counter) {
  return static_cast<float>(pcgHash(key ^ pcgHash(counter)) >> 8) * 0x1.0p-24f;
}

class PixelRenderer {
public:
  PixelRenderer(const FrameSetup& setup, TileCounters& counters)
      : s_(setup), r_(setup.request->settings), counters_(counters) {
    layers_ = setup.tfs.size();
    ensembles_ = r_.method == Method::Ipbr ? r_.ensembles : 1;
    if (r_.estimator == IpbrEstimator::Stochastic || setup.meshes) state_.resize(static_cast<std::size_t>(ensembles_));
    brickStride_ = {1, setup.brickCounts[0], setup.brickCounts[0] * setup.brickCounts[1]};
    for (std::size_t a = 0; a < 3; ++a) lastCell_[a] = (setup.dims[a] - 1) / setup.cellSize;
    localStride_ = {1, setup.cellsPerBrick, setup.cellsPerBrick * setup.cellsPerBrick};
  }

  void render(int x, int y, float* rgba, float* depthOut);
  /// What render gives a pixel whose ray misses the volume's box: the background (and no mesh
  /// hits, which the caller makes sure of), through the same code.
  void renderBackground(int x, int y, float* rgba, float* depthOut);

private:
  struct EnsembleState {
    std::uint32_t key = 0;
    bool open = true;       // still marching
    int survivor = -1;      // index into hits_ of this ensemble's surviving surface, -1: none
    float depth = std::numeric_limits<float>::infinity();
  };

  /// Rule 4 at p: every layer's contribution, fused.
  void evaluate(const glm::dvec3& p, float h, std::uint32_t mask, std::int64_t brick, bool withColour,
                const glm::vec3& direction, Sample& out, LayerSample* perLayer = nullptr, int* which = nullptr) const {
    out = Sample{};
    const bool withSigma = layers_ > 1;
    float singleAlpha = 0.0f, sumSigma = 0.0f;
    glm::vec3 sumSigmaColour(0.0f), sumColour(0.0f), singleColour(0.0f);
    for (std::size_t i = 0; i < layers_; ++i) {
      if (!((mask >> i) & 1u)) continue;
      const VoxelBlock* block = s_.layerBlocks[static_cast<std::size_t>(brick) * layers_ + i];
      if (!block) continue;
      LayerSample ls;
      if (!LayerReader(s_, *block, i).sample(p, h, withSigma || perLayer, withColour, direction, ls)) continue;
      out.transmittance *= 1.0f - ls.a;
      singleAlpha = ls.a;
      if (perLayer) {
        perLayer[out.contributing] = ls;
        which[out.contributing] = static_cast<int>(i);
      }
      ++out.contributing;
      if (withColour) {
        sumSigma += ls.sigma;
        sumSigmaColour += ls.sigma * ls.colour;
        sumColour += ls.colour;
        singleColour = ls.colour;
      }
    }
    if (out.contributing == 0) return;
    out.alpha = out.contributing == 1 ? singleAlpha : 1.0f - out.transmittance;
    if (out.contributing == 1) out.transmittance = 1.0f - singleAlpha;
    if (withColour)
      out.colour = out.contributing == 1 ? singleColour
                   : sumSigma > 0.0f  ? sumSigmaColour / sumSigma
                                      : sumColour / static_cast<float>(out.contributing);
  }

  /// The walk over the grid's skip cells along one interval: a 3-D DDA that keeps its state from
  /// the first sample to the last, so that a ray pays one set-up per interval, not one per brick
  /// and run. `cell` is the global skip cell (voxel / cellSize per axis; the first and the last
  /// cell of each axis open towards the grid's faces, as the box reaches half a voxel past them),
  /// `local` the cell within its brick; `next` where the ray leaves the cell along each axis.
  struct CellWalk {
    std::array<std::int64_t, 3> cell{}, local{};
    std::array<std::int64_t, 3> left{}; // cells ahead along each axis before the grid's open face
    std::array<double, 3> next{};
    std::int64_t brick = 0, localIndex = 0; // the brick's linear index, the cell's within it
    std::uint32_t brickMask = 0;            // the brick's layers
    const std::uint8_t* cells = nullptr;    // its skip cells' occupancy; null: every cell occupied
  };

  /// Where the ray leaves the walk's cell along axis a (infinity towards an open grid face), as
  /// (face - ob) / d: the exits only bound runs, with a margin of kRunMargin h.
  double cellExit(const CellWalk& w, std::size_t a) const {
    const int ia = static_cast<int>(a);
    return w.left[a] > 0 ? (static_cast<double>(w.cell[a] * s_.cellSize + faceOffset_[a]) - intervalStart_[ia]) * inverseDirection_[ia]
                         : kInfinity;
  }

  /// The cell of the clamped voxel holding p's lower corner.
  std::array<std::int64_t, 3> voxelOf(const glm::dvec3& p) const {
    std::array<std::int64_t, 3> voxel{};
    for (int a = 0; a < 3; ++a) {
      const auto ua = static_cast<std::size_t>(a);
      voxel[ua] = static_cast<std::int64_t>(std::clamp(std::floor(p[a]), 0.0, static_cast<double>(s_.dims[ua] - 1)));
    }
    return voxel;
  }

  /// The walk's brick's mask and cell table, read where it enters the brick.
  void enterBrick(CellWalk& w) const {
    const auto b = static_cast<std::size_t>(w.brick);
    w.brickMask = s_.brickMask[b];
    w.cells = s_.cellOccupied[b].empty() ? nullptr : s_.cellOccupied[b].data();
  }

  /// Puts the walk in the cell of `voxel` (the interval's direction set by march).
  void placeWalk(const std::array<std::int64_t, 3>& voxel, CellWalk& w) const {
    std::array<std::int64_t, 3> b{};
    for (std::size_t a = 0; a < 3; ++a) {
      w.cell[a] = voxel[a] / s_.cellSize;
      b[a] = voxel[a] / s_.brickSize;
      w.local[a] = w.cell[a] - b[a] * s_.cellsPerBrick;
      w.left[a] = walkSign_[a] > 0 ? lastCell_[a] - w.cell[a] : walkSign_[a] < 0 ? w.cell[a] : 0;
      w.next[a] = cellExit(w, a);
    }
    w.brick = (b[2] * s_.brickCounts[1] + b[1]) * s_.brickCounts[0] + b[0];
    w.localIndex = (w.local[2] * s_.cellsPerBrick + w.local[1]) * s_.cellsPerBrick + w.local[0];
    enterBrick(w);
  }

  /// The layers that can be non-zero in the walk's cell: the brick's mask, or 0 where the brick
  /// or its skip cell is empty.
  static std::uint32_t maskAt(const CellWalk& w) {
    return w.brickMask != 0 && (!w.cells || w.cells[static_cast<std::size_t>(w.localIndex)] != 0) ? w.brickMask : 0;
  }

  /// Steps the walk on through the cells of its stretch (all empty, or all occupied in one
  /// brick: a run of one block) while the ray enters them before `until`. Returns true where the
  /// stretch ends, the walk then in the first cell of the next one; `exit` is where the stretch
  /// ends, or the current cell's exit where it goes on past `until` (at least that far).
  bool extendStretch(CellWalk& w, bool occupied, double until, double& exit) const {
    const std::int64_t perBrick = s_.cellsPerBrick;
    for (;;) {
      // The nearest exit, x before y before z on ties, without branches (the axis a ray steps
      // along next is a coin toss to the branch predictor).
      const bool y = w.next[1] < w.next[0];
      const double nearXy = y ? w.next[1] : w.next[0];
      const bool z = w.next[2] < nearXy;
      const std::size_t a = z ? 2 : y ? 1 : 0;
      exit = z ? w.next[2] : nearXy;
      if (exit == kInfinity) return true; // on to the grid's far side
      if (exit >= until) return false;
      const std::int64_t sign = walkSign_[a];
      w.cell[a] += sign;
      w.local[a] += sign;
      w.localIndex += sign * localStride_[a];
      --w.left[a];
      w.next[a] = w.left[a] > 0 ? w.next[a] + cellCrossing_[a] : kInfinity;
      if (w.local[a] < 0 || w.local[a] >= perBrick) {
        w.local[a] -= sign * perBrick;
        w.localIndex -= sign * perBrick * localStride_[a];
        w.brick += sign * brickStride_[a];
        enterBrick(w);
        if (occupied) return true;
      }
      if ((maskAt(w) != 0) != occupied) return true;
    }
  }

  /// Rule 3 over [from, to] (world t): n equal segments, a sample at each midpoint. `visit(k,
  /// kInterval, t0, h, sample, brick, mask)` gets every sample with alpha > 0 (k counts over the
  /// pixel's intervals, kInterval within this one) and returns false to stop.
  ///
  /// The samples of an empty stretch of cells are skipped (whole segments, so the positions and
  /// the RNG counters of the samples after the gap are those of a full march); an occupied
  /// stretch in one brick is a run, evaluated in SIMD batches of kSampleBatch from its first
  /// sample. A sample belongs to a stretch where it lies at least kRunMargin h inside it, far
  /// beyond the rounding of positions and exits (about 1e-13 in index units); the rare one
  /// closer to a stretch's end is placed by its own clamped lower corner, as a run of its own
  /// where that is not the next stretch's first cell. The occupied stretch is walked only as far
  /// as the next batch needs, so a ray that ends a few voxels into the skin walks no further.
  template <typename Visit>
  bool march(double from, double to, const glm::dvec3& o, const glm::dvec3& d, bool withColour,
             const glm::vec3& direction, Visit&& visit) {
    const double length = to - from;
    const auto n = std::max<std::int64_t>(1, static_cast<std::int64_t>(std::ceil(length / s_.dt)));
    const double h = length / static_cast<double>(n);
    const auto hf = static_cast<float>(h);
    // Positions from the interval's start, so that t stays small where it is rounded.
    const glm::dvec3 ob = o + from * d;
    intervalStart_ = ob;
    intervalDirection_ = d;
    inverseDirection_ = 1.0 / d; // +-inf on an axis the ray does not move along: never used there
    for (std::size_t a = 0; a < 3; ++a) {
      const double da = d[static_cast<int>(a)];
      walkSign_[a] = da > 0.0 ? 1 : da < 0.0 ? -1 : 0;
      faceOffset_[a] = da > 0.0 ? s_.cellSize : 0; // the face ahead: the cell's upper or lower one
      cellCrossing_[a] = static_cast<double>(s_.cellSize) * std::abs(inverseDirection_[static_cast<int>(a)]);
    }
    const bool simd = s_.simd && layers_ == 1;
    if (simd) {
      batch_.tf = &s_.tfs[0];
      batch_.stride = h * d;
      batch_.length = hf;
      batch_.colour = withColour;
      batch_.shading = s_.shading;
      batch_.ambient = s_.ambient;
      batch_.diffuse = s_.diffuse;
      batch_.specular = s_.specular;
      batch_.shininess = s_.shininess;
      batch_.gradientToWorld = s_.gradientToWorld;
      batch_.direction = direction;
      batch_.hasMissing = s_.missingValues[0].has_value();
      batch_.missing = s_.missingValues[0].value_or(0.0f);
    }

    // Samples [k, k + count) of brick `brick`, under the layers `mask` (not 0); false: stop.
    auto run = [&](std::int64_t k, std::int64_t count, std::int64_t brick, std::uint32_t mask) {
      const VoxelBlock* block = simd ? s_.layerBlocks[static_cast<std::size_t>(brick)] : nullptr;
      if (block) {
        batch_.block = block;
        batch_.count = static_cast<int>(count);
        batch_.first = ob + ((static_cast<double>(k) + 0.5) * h) * d -
                       glm::dvec3(block->origin[0], block->origin[1], block->origin[2]);
        sampleBatch(batch_);
        counters_.samples += count;
        if constexpr (requires { visit.batch(batch_, from, k, h); }) return visit.batch(batch_, from, k, h);
        for (int j = 0; j < batch_.count; ++j) {
          if (!(batch_.alpha[j] > 0.0f)) continue;
          Sample sample;
          sample.alpha = batch_.alpha[j];
          sample.transmittance = 1.0f - sample.alpha;
          sample.contributing = 1;
          sample.colour = {batch_.red[j], batch_.green[j], batch_.blue[j]};
          const std::int64_t kj = k + j;
          if (!visit(kBase_ + kj, kj, from + static_cast<double>(kj) * h, h, sample, brick, mask)) return false;
        }
        return true;
      }
      for (std::int64_t kj = k; kj < k + count; ++kj) {
        ++counters_.samples;
        Sample sample;
        evaluate(ob + ((static_cast<double>(kj) + 0.5) * h) * d, hf, mask, brick, withColour, direction, sample);
        if (sample.contributing > 0 && !visit(kBase_ + kj, kj, from + static_cast<double>(kj) * h, h, sample, brick, mask))
          return false;
      }
      return true;
    };
    // The first sample not surely before `exit` (exits in segments by a product: the margin
    // dwarfs its rounding).
    const double perSegment = 1.0 / h;
    auto firstAtOrAfter = [&](double exit) {
      if (exit == kInfinity) return n;
      const double next = std::ceil(exit * perSegment - 0.5 - kRunMargin);
      return next >= static_cast<double>(n) ? n : std::max<std::int64_t>(0, static_cast<std::int64_t>(next));
    };

    CellWalk walk;
    placeWalk(voxelOf(ob + (0.5 * h) * d), walk);
    const double beyond = (static_cast<double>(n) + 1.0) * h; // past the last sample
    std::int64_t k = 0;
    while (k < n) {
      const std::uint32_t mask = maskAt(walk);
      const std::int64_t brick = walk.brick;
      double exit = kInfinity;
      bool ended = false;
      if (mask == 0) {
        ended = extendStretch(walk, false, beyond, exit);
        const std::int64_t end = std::max(k, firstAtOrAfter(exit));
        counters_.skipped += end - k;
        k = end;
      } else {
        for (;;) {
          if (!ended)
            ended = extendStretch(walk, true, (static_cast<double>(k + kSampleBatch) + 0.5 + kRunMargin) * h, exit);
          // Where the stretch goes on, it holds at least the next whole batch.
          const std::int64_t end = firstAtOrAfter(exit);
          if (end <= k) break;
          const std::int64_t count = std::min<std::int64_t>(kSampleBatch, end - k);
          if (!run(k, count, brick, mask)) {
            kBase_ += n;
            return false;
          }
          k += count;
          if (k >= n || (ended && k >= end)) break;
        }
      }
      if (k >= n || !ended) break;
      // A sample within kRunMargin h of the stretch's end: placed by its own lower corner.
      if (static_cast<double>(k) + 0.5 < exit * perSegment + kRunMargin) {
        const std::array<std::int64_t, 3> voxel = voxelOf(ob + ((static_cast<double>(k) + 0.5) * h) * d);
        CellWalk own;
        placeWalk(voxel, own);
        if (own.cell != walk.cell) {
          const std::uint32_t ownMask = maskAt(own);
          if (ownMask == 0) ++counters_.skipped;
          else if (!run(k, 1, own.brick, ownMask)) {
            kBase_ += n;
            return false;
          }
          ++k;
        }
      }
    }
    kBase_ += n;
    return true;
  }

  glm::vec3 meshColour(const reference::MeshHit& hit, const glm::dvec3& direction) const;
  void survivors(int x, int y);
  void renderExpected(int x, int y, const glm::dvec3& o, const glm::dvec3& d, const glm::dvec3& direction, double spanBegin,
                      double spanEnd, float* rgba, float* depth);
  void renderStochastic(int x, int y, const glm::dvec3& o, const glm::dvec3& d, const glm::dvec3& direction, double spanBegin,
                        double spanEnd, float* rgba, float* depth);

  const FrameSetup& s_;
  const FrameSettings& r_;
  TileCounters& counters_;
  std::size_t layers_ = 0;
  int ensembles_ = 1;
  std::int64_t kBase_ = 0;
  std::vector<EnsembleState> state_;
  /// Index point of sample k of the current interval of length-h segments (as march computes it).
  glm::dvec3 pointAt(std::int64_t k, double h) const {
    return intervalStart_ + ((static_cast<double>(k) + 0.5) * h) * intervalDirection_;
  }

  std::vector<reference::MeshHit> hits_;
  SampleBatch batch_;
  glm::dvec3 intervalStart_{0.0}, intervalDirection_{0.0}, inverseDirection_{0.0};
  std::array<std::int64_t, 3> brickStride_{}; // linear brick index per brick step along each axis
  std::array<std::int64_t, 3> lastCell_{};    // the global skip cell holding the grid's last voxel
  std::array<std::int64_t, 3> localStride_{}; // linear cell index within a brick per cell step
  std::array<std::int64_t, 3> walkSign_{};    // per axis: +1, -1 or 0, the interval's direction
  std::array<std::int64_t, 3> faceOffset_{};  // the cell's face ahead, from its lower one (voxels)
  std::array<double, 3> cellCrossing_{};      // t to cross one skip cell along each axis
};

glm::vec3 PixelRenderer::meshColour(const reference::MeshHit& hit, const glm::dvec3& direction) const {
  const TriangleMesh& mesh = s_.request->scene.meshes[hit.mesh];
  const glm::vec3 c = mesh.colour;
  if (!s_.shading) return c;
  const float nl = std::min(std::abs(static_cast<float>(glm::dot(hit.normal, direction))), 1.0f);
  return c * (s_.ambient + s_.diffuse * nl) + glm::vec3(s_.specular * std::pow(nl, s_.shininess));
}

/// Stochastic transparency (mesh.frag): each hit survives with its mesh's opacity, keyed as the
/// GL mesh pass keys its fragments; the nearest survivor is the ensemble's surface.
void PixelRenderer::survivors(int x, int y) {
  for (int e = 0; e < ensembles_; ++e) {
    EnsembleState& st = state_[static_cast<std::size_t>(e)];
    st.survivor = -1;
    const std::uint32_t ensembleKey =
        pcgHash(r_.seed) ^ static_cast<std::uint32_t>(e + s_.firstEnsemble) ^ (r_.frame << 16);
    for (std::size_t j = 0; j < hits_.size(); ++j) {
      const reference::MeshHit& hit = hits_[j];
      const float opacity = s_.request->scene.meshes[hit.mesh].opacity;
      const std::uint32_t key = hashKey(static_cast<std::uint32_t>(x), static_cast<std::uint32_t>(y),
                                        hit.primitive ^ (hit.mesh << 24), ensembleKey);
      if (uniformAt(key, 0) < opacity) {
        st.survivor = static_cast<int>(j);
        break;
      }
    }
  }
}

void PixelRenderer::renderBackground(int x, int y, float* rgba, float* depth) {
  hits_.clear();
  kBase_ = 0;
  const glm::dvec3 none(0.0);
  if (r_.estimator == IpbrEstimator::Expected) renderExpected(x, y, none, none, none, 0.0, -1.0, rgba, depth);
  else renderStochastic(x, y, none, none, none, 0.0, -1.0, rgba, depth);
}

void PixelRenderer::render(int x, int y, float* rgba, float* depth) {
  const Ray ray = s_.rays->ray(x, y);
  const double tFar = s_.rays->farDistance(ray);
  const glm::dvec3 o = glm::dvec3(s_.indexFromWorld * glm::dvec4(ray.origin, 1.0));
  const glm::dvec3 d = glm::dmat3(s_.indexFromWorld) * ray.direction;
  double spanBegin = 0.0, spanEnd = -1.0;
  if (layers_ > 0) {
    double tIn = -kInfinity, tOut = kInfinity;
    for (int a = 0; a < 3; ++a) {
      if (d[a] == 0.0) {
        if (o[a] < s_.boxLow[a] || o[a] > s_.boxHigh[a]) tOut = -kInfinity;
        continue;
      }
      const double t1 = (s_.boxLow[a] - o[a]) / d[a], t2 = (s_.boxHigh[a] - o[a]) / d[a];
      tIn = std::max(tIn, std::min(t1, t2));
      tOut = std::min(tOut, std::max(t1, t2));
    }
    spanBegin = std::max(tIn, 0.0);
    spanEnd = std::min(tOut, tFar);
  }
  hits_.clear();
  if (s_.meshes) {
    s_.meshes->intersectAll(ray, tFar, hits_);
    survivors(x, y);
  }
  kBase_ = 0;
  if (r_.estimator == IpbrEstimator::Expected)
    renderExpected(x, y, o, d, ray.direction, spanBegin, spanEnd, rgba, depth);
  else
    renderStochastic(x, y, o, d, ray.direction, spanBegin, spanEnd, rgba, depth);
}

/// The expected estimator: the samples composited front to back (rules 7 and 8). With meshes,
/// each ensemble's surviving surface is opaque and the volume is composited exactly up to it:
/// one march serves every ensemble, each taking the accumulation as it stands at its surface.
void PixelRenderer::renderExpected(int, int, const glm::dvec3& o, const glm::dvec3& d, const glm::dvec3& direction,
                                   double spanBegin, double spanEnd, float* rgba, float* depthOut) {
  ExpectedComposite visit(s_.termination);
  glm::vec3& colour = visit.colour;
  float& opacity = visit.opacity;
  float& transmittance = visit.transmittance;
  double& depth = visit.depth;
  const bool& terminated = visit.terminated;
  const glm::vec3 dir(direction);

  const glm::vec4 bg(r_.base.background);
  glm::vec4 sum(0.0f);
  int closed = 0; // ensembles whose result is in `sum`
  double cursor = spanBegin;
  for (std::size_t j = 0; j < hits_.size() && !terminated; ++j) {
    const reference::MeshHit& hit = hits_[j];
    if (cursor < spanEnd && hit.t > cursor) {
      const double end = std::min(hit.t, spanEnd);
      march(cursor, end, o, d, true, dir, visit);
      cursor = end;
    }
    if (terminated) break;
    // The ensembles whose surface this is end here, the surface opaque behind the volume.
    int here = 0;
    for (const EnsembleState& st : state_) here += st.survivor == static_cast<int>(j) ? 1 : 0;
    if (here > 0) {
      const glm::vec3 surface = meshColour(hit, direction);
      sum += static_cast<float>(here) * glm::vec4(colour + transmittance * surface, opacity + transmittance);
      closed += here;
      if (static_cast<std::size_t>(ensembles_ - 1) < state_.size() && state_.back().survivor == static_cast<int>(j) &&
          depth == kInfinity)
        depth = hit.t;
    }
    if (closed == ensembles_) break;
  }
  if (!terminated && closed < ensembles_ && cursor < spanEnd) march(cursor, spanEnd, o, d, true, dir, visit);
  // The rest (no surviving surface, or terminated first) see the volume and the background.
  sum += static_cast<float>(ensembles_ - closed) * (glm::vec4(colour, opacity) + transmittance * bg);
  const glm::vec4 result = sum / static_cast<float>(ensembles_);
  rgba[0] = result.r;
  rgba[1] = result.g;
  rgba[2] = result.b;
  rgba[3] = result.a;
  *depthOut = static_cast<float>(depth);
}

/// The stochastic estimator (ipbr.comp without IPBR_EXPECTED): at each sample a particle is born
/// with probability alpha, drawn from counter 2k of the ensemble's pixel key; the first birth
/// gives the pixel. All ensembles share one march (their samples and alphas are the same; only
/// the draws differ), which runs until every ensemble is born, met its surface or terminated.
void PixelRenderer::renderStochastic(int x, int y, const glm::dvec3& o, const glm::dvec3& d, const glm::dvec3& direction,
                                     double spanBegin, double spanEnd, float* rgba, float* depthOut) {
  const glm::vec3 dir(direction);
  glm::vec4 sum(0.0f);
  int open = ensembles_;
  for (int e = 0; e < ensembles_; ++e) {
    EnsembleState& st = state_[static_cast<std::size_t>(e)];
    st.key = hashKey(static_cast<std::uint32_t>(x), static_cast<std::uint32_t>(y),
                     static_cast<std::uint32_t>(e + s_.firstEnsemble) ^ (r_.frame << 16), r_.seed);
    st.open = true;
    st.depth = std::numeric_limits<float>::infinity();
  }
  float transmittance = 1.0f;
  bool terminated = false;
  LayerSample perLayer[kMaxFieldLayers];
  int which[kMaxFieldLayers];
  auto visit = [&](std::int64_t k, std::int64_t kInterval, double start, double h, const Sample& sm, std::int64_t brick,
                   std::uint32_t mask) {
    const auto counter = static_cast<std::uint32_t>(2 * k);
    bool coloured = false;
    Sample full;
    for (EnsembleState& st : state_) {
      if (!st.open || !(uniformAt(st.key, counter) < sm.alpha)) continue;
      if (!coloured) { // once per sample, for every ensemble born here
        evaluate(pointAt(kInterval, h), static_cast<float>(h), mask, brick, true, dir, full, perLayer, which);
        coloured = true;
      }
      glm::vec3 c = perLayer[0].colour;
      if (full.contributing > 1) {
        // The birth belongs to layer i with probability sigma_i / sum sigma (equal shares when
        // every sigma rounds to 0), drawn from counter 2k + 1: in expectation the reference's mix.
        float sumSigma = 0.0f;
        for (int i = 0; i < full.contributing; ++i) sumSigma += perLayer[i].sigma;
        const float u = uniformAt(st.key, counter + 1u);
        const float pick = u * (sumSigma > 0.0f ? sumSigma : static_cast<float>(full.contributing));
        float cumulative = 0.0f;
        for (int i = 0; i < full.contributing; ++i) {
          cumulative += sumSigma > 0.0f ? perLayer[i].sigma : 1.0f;
          c = perLayer[i].colour;
          if (pick < cumulative) break;
        }
      }
      sum += glm::vec4(c, 1.0f);
      st.open = false;
      st.depth = static_cast<float>(start + 0.5 * h);
      --open;
    }
    (void)which;
    if (open == 0) return false;
    transmittance *= sm.transmittance;
    if (transmittance <= 0.0f || transmittance < s_.termination) {
      terminated = true;
      return false;
    }
    return true;
  };

  double cursor = spanBegin;
  for (std::size_t j = 0; j < hits_.size() && open > 0 && !terminated; ++j) {
    const reference::MeshHit& hit = hits_[j];
    if (cursor < spanEnd && hit.t > cursor) {
      const double end = std::min(hit.t, spanEnd);
      march(cursor, end, o, d, false, dir, visit);
      cursor = end;
    }
    if (open == 0 || terminated) break;
    bool coloured = false;
    glm::vec3 surface(0.0f);
    for (EnsembleState& st : state_) {
      if (!st.open || st.survivor != static_cast<int>(j)) continue;
      if (!coloured) surface = meshColour(hit, direction);
      coloured = true;
      sum += glm::vec4(surface, 1.0f);
      st.open = false;
      st.depth = static_cast<float>(hit.t);
      --open;
    }
  }
  if (open > 0 && !terminated && cursor < spanEnd) march(cursor, spanEnd, o, d, false, dir, visit);
  const glm::vec4 bg(r_.base.background);
  sum += static_cast<float>(open) * bg;
  const glm::vec4 result = sum / static_cast<float>(ensembles_);
  rgba[0] = result.r;
  rgba[1] = result.g;
  rgba[2] = result.b;
  rgba[3] = result.a;
  *depthOut = state_.back().depth; // as the GL pass: the last ensemble's depth
}

} // namespace

void renderTile(const FrameSetup& setup, int x0, int x1, int y0, int y1, Image& image, TileCounters& counters) {
  PixelRenderer pixel(setup, counters);
  const auto width = static_cast<std::size_t>(image.width);
  // Without meshes, a pixel whose ray misses the volume's box is the background: the box's
  // bound on screen (where it lies wholly in front of the eye) spares those rays their set-up.
  std::optional<ScreenBox> box;
  if (!setup.meshes && !setup.tfs.empty())
    box = setup.rays->boxOnScreen(glm::inverse(setup.indexFromWorld), setup.boxLow, setup.boxHigh);
  for (int y = y0; y < y1; ++y) {
    // The pixel centre's screen coordinates, as PixelRays::ray computes them.
    const double sy = 1.0 - 2.0 * (y + 0.5) / setup.rays->height;
    const bool rowOut = box && (sy < box->yLow || sy > box->yHigh);
    for (int x = x0; x < x1; ++x) {
      const std::size_t p = static_cast<std::size_t>(y) * width + static_cast<std::size_t>(x);
      const double sx = 2.0 * (x + 0.5) / setup.rays->width - 1.0;
      if (rowOut || (box && (sx < box->xLow || sx > box->xHigh))) pixel.renderBackground(x, y, &image.rgba[4 * p], &image.depth[p]);
      else pixel.render(x, y, &image.rgba[4 * p], &image.depth[p]);
    }
  }
}

} // namespace apbr::renderer::cpu
