#pragma once
// The generation of one cell's particles, in float arithmetic, written to be read side by side
// with its GLSL twin (gl/shaders/opbr_sampling.glsl and opbr_generate.comp): the same stencil,
// the same interpolation, the same Poisson sampler and the same order of random draws, so that
// the CPU and GPU generators make the same particles up to float rounding (exp, log and fused
// multiply-adds differ in the last bits, which flips a rare comparison).
//
// Sampling follows the reference renderer's rule 4 and 5 (renderer/src/reference): trilinear in
// index space with the point clamped to [0, dims - 1]; missing voxels drop out, the valid corners
// are renormalised and their weight w scales the extinction; the gradient by central differences
// at +-1 voxel (one-sided where a side has no data), mapped to world by the inverse transpose of
// the Jacobian. The reference does this in double through its own (private) brick reader; the
// generators read padded float bricks instead, which are what the GPU can hold.
#include "particles/generation_plan.hpp"

#include <algorithm>
#include <array>
#include <cmath>
#include <limits>
#include <vector>

namespace apbr::renderer::particles {

/// A padded brick (loadPaddedBrick's layout) in host memory.
struct PaddedBrickView {
  const float* voxels = nullptr;
  Index3 origin{};  // global voxel of element 0: the brick's first voxel - kPadding
  std::int64_t edge = 0; // padded edge
  float at(std::int64_t x, std::int64_t y, std::int64_t z) const {
    return voxels[static_cast<std::size_t>(((z - origin[2]) * edge + (y - origin[1])) * edge + (x - origin[0]))];
  }
};

struct CellStencil {
  std::int64_t lo[3];
  std::int64_t hi[3];
  float fraction[3];
};

inline CellStencil cellStencil(const glm::vec3& p, const Index3& dims) {
  CellStencil s{};
  for (int a = 0; a < 3; ++a) {
    const std::int64_t last = dims[a] - 1;
    const float q = p[a] > 0.0f ? std::min(p[a], static_cast<float>(last)) : 0.0f; // NaN lands on 0
    const std::int64_t lo = std::min(static_cast<std::int64_t>(std::floor(q)), last);
    s.lo[a] = lo;
    s.hi[a] = std::min(lo + 1, last);
    s.fraction[a] = s.hi[a] == lo ? 0.0f : q - static_cast<float>(lo);
  }
  return s;
}

struct CellSample {
  float value = 0.0f;
  float weight = 0.0f; // trilinear weight of the valid corners; 0: no data here
};

inline CellSample interpolateAt(const PaddedBrickView& b, const glm::vec3& p, const Index3& dims) {
  const CellStencil s = cellStencil(p, dims);
  float v[8];
  bool allValid = true;
  float lo = std::numeric_limits<float>::infinity(), hi = -lo;
  for (int c = 0; c < 8; ++c) {
    v[c] = b.at((c & 1) ? s.hi[0] : s.lo[0], (c & 2) ? s.hi[1] : s.lo[1], (c & 4) ? s.hi[2] : s.lo[2]);
    if (std::isnan(v[c])) {
      allValid = false;
    } else {
      lo = std::min(lo, v[c]);
      hi = std::max(hi, v[c]);
    }
  }
  const float fx = s.fraction[0], fy = s.fraction[1], fz = s.fraction[2];
  float value = 0.0f, weight = 0.0f;
  if (allValid) {
    // a + f (b - a), as the reference: equal corners give exactly their value.
    auto lerp = [](float a, float b2, float f) { return a + f * (b2 - a); };
    const float c00 = lerp(v[0], v[1], fx), c10 = lerp(v[2], v[3], fx);
    const float c01 = lerp(v[4], v[5], fx), c11 = lerp(v[6], v[7], fx);
    value = lerp(lerp(c00, c10, fy), lerp(c01, c11, fy), fz);
    weight = 1.0f;
  } else {
    float sum = 0.0f;
    for (int c = 0; c < 8; ++c) {
      if (std::isnan(v[c])) continue;
      const float w = ((c & 1) ? fx : 1.0f - fx) * ((c & 2) ? fy : 1.0f - fy) * ((c & 4) ? fz : 1.0f - fz);
      sum += w * v[c];
      weight += w;
    }
    if (!(weight > 0.0f)) return {};
    value = sum / weight;
  }
  return {std::clamp(value, lo, hi), std::min(weight, 1.0f)};
}

/// The unit world-space gradient at p, or false where it is zero or not finite.
inline bool worldNormalAt(const PaddedBrickView& b, const glm::vec3& p, float centre, const Index3& dims,
                          const glm::mat3& gradientToWorld, glm::vec3& normal) {
  glm::vec3 g(0.0f);
  for (int a = 0; a < 3; ++a) {
    glm::vec3 plus = p, minus = p;
    plus[a] += 1.0f;
    minus[a] -= 1.0f;
    const CellSample fp = interpolateAt(b, plus, dims);
    const CellSample fm = interpolateAt(b, minus, dims);
    const bool vp = fp.weight > 0.0f, vm = fm.weight > 0.0f;
    g[a] = vp && vm ? 0.5f * (fp.value - fm.value) : vp ? fp.value - centre : vm ? centre - fm.value : 0.0f;
  }
  const glm::vec3 world = gradientToWorld * g;
  const float length = glm::length(world);
  if (!(length > 0.0f) || !std::isfinite(length)) return false;
  normal = world / length;
  return true;
}

/// The valid values that cell c's samples interpolate: voxels c-1 .. c+1, clamped into the grid.
/// False where none holds data.
inline bool cellValueRange(const PaddedBrickView& b, const Index3& c, const Index3& dims, float& lo, float& hi) {
  lo = std::numeric_limits<float>::infinity();
  hi = -lo;
  for (std::int64_t dz = -1; dz <= 1; ++dz)
    for (std::int64_t dy = -1; dy <= 1; ++dy)
      for (std::int64_t dx = -1; dx <= 1; ++dx) {
        const float v = b.at(std::clamp(c[0] + dx, std::int64_t{0}, dims[0] - 1),
                             std::clamp(c[1] + dy, std::int64_t{0}, dims[1] - 1),
                             std::clamp(c[2] + dz, std::int64_t{0}, dims[2] - 1));
        if (std::isnan(v)) continue;
        lo = std::min(lo, v);
        hi = std::max(hi, v);
      }
  return lo <= hi;
}

/// log(k!) for the PTRS acceptance test: a table below 10, Stirling's series above (error below
/// 1e-9 there, far under float precision).
inline float logFactorial(float k) {
  static constexpr float kTable[10] = {0.0f,        0.0f,        0.69314718f, 1.79175947f, 3.17805383f,
                                       4.78749174f, 6.57925121f, 8.52516136f, 10.6046029f, 12.8018275f};
  if (k < 10.0f) return kTable[static_cast<int>(k)];
  const float x = k + 1.0f;
  return (x - 0.5f) * std::log(x) - x + 0.91893853f + 1.0f / (12.0f * x) - 1.0f / (360.0f * x * x * x);
}

/// A count from a float, saturating at 2^32 - 1 (NaN and negatives give 0). A mean past 2^32
/// (an extreme TF dtRef or a radius far below the cell) would otherwise convert out of range,
/// which is undefined and gives 0 on x86: the densest cells came out empty. The caller examines
/// at most plan.maxCandidates of them anyway and counts the cell as capped.
inline std::uint32_t saturatingCount(float k) {
  if (!(k > 0.0f)) return 0;
  return k < 4294967040.0f ? static_cast<std::uint32_t>(k) : 0xFFFFFFFFu; // the largest float below 2^32
}

/// A Poisson(mean) count. Below kPtrsMinMean by inversion (sequential search of the CDF: one
/// uniform, expected mean + 1 steps); from there on by Hoermann's PTRS ("The transformed
/// rejection method for generating Poisson random variables", Insurance: Mathematics and
/// Economics 12, 1993), exact and about 1.1 tries of two uniforms whatever the mean. A mean of
/// zero draws nothing (the stream is not advanced), so empty cells cost no hashing.
///
/// The terms that depend on the mean alone (exp(-mean); PTRS's constants) are computed once
/// when the sampler is made: a cell draws one count per particle set from the same mean.
class PoissonSampler {
public:
  explicit PoissonSampler(float mean) : mean_(mean) {
    if (!(mean > 0.0f) || std::isinf(mean)) return;
    if (mean < kPtrsMinMean) {
      expNegMean_ = std::exp(-mean);
      // The search's cumulative sums, term by term with its operations (so its floats).
      float p = expNegMean_, cumulative = p;
      cumulative_[0] = cumulative;
      for (int k = 1; k < kTabledTerms; ++k) {
        p *= mean / static_cast<float>(k);
        cumulative += p;
        cumulative_[k] = cumulative;
      }
      lastTerm_ = p;
      return;
    }
    slam_ = std::sqrt(mean);
    loglam_ = std::log(mean);
    b_ = 0.931f + 2.53f * slam_;
    a_ = -0.059f + 0.02483f * b_;
    invAlpha_ = 1.1239f + 1.1328f / (b_ - 3.4f);
    vr_ = 0.9277f - 3.6224f / (b_ - 2.0f);
    logInvAlpha_ = std::log(invAlpha_);
  }

  /// The uniform below which the first draw gives a count of zero (exp(-mean) for inversion;
  /// 2 for a zero mean, which draws nothing; -1 where the first uniform never decides alone).
  float zeroBelow() const {
    if (!(mean_ > 0.0f)) return 2.0f;
    return mean_ < kPtrsMinMean ? expNegMean_ : -1.0f;
  }

  /// Whether draw() takes the inversion count of its first uniform (a finite mean in (0, kPtrsMinMean)).
  bool inverts() const { return mean_ > 0.0f && mean_ < kPtrsMinMean; }

  /// Stream: RandomStream or anything that yields the same uniforms (CounterTabledStream).
  template <typename Stream>
  std::uint32_t draw(Stream& rng) const {
    const float mean = mean_;
    if (!(mean > 0.0f)) return 0;
    // An infinite mean (the extinction overflowed float) has no finite draw: saturate, drawing nothing.
    if (std::isinf(mean)) return 0xFFFFFFFFu;
    if (mean < kPtrsMinMean) return inversionCount(rng.uniform());
    for (int i = 0; i < kPtrsTries; ++i) {
      const float u = rng.uniform() - 0.5f;
      const float v = rng.uniform();
      const float us = 0.5f - std::abs(u);
      if (!(us > 0.0f)) continue; // u = -0.5 exactly: the transform is singular there
      const float k = std::floor((2.0f * a_ / us + b_) * u + mean + 0.43f);
      if (us >= 0.07f && v <= vr_) return saturatingCount(k);
      if (k < 0.0f || (us < 0.013f && v > us)) continue;
      if (std::log(v) + logInvAlpha_ - std::log(a_ / (us * us) + b_) <= -mean + k * loglam_ - logFactorial(k))
        return saturatingCount(k);
    }
    return saturatingCount(std::floor(mean + 0.5f));
  }

  /// The inversion count of uniform u (a mean below kPtrsMinMean): the first k whose cumulative
  /// probability passes u, at most kInversionLimit. The first kTabledTerms sums come from the
  /// table, counted without a branch (they never decrease, so the count of those at or below u is
  /// the search's k); past them the search goes on from the last term, so the count is
  /// inversionCountBySearch's to the bit. The search alone waited on a division per step.
  std::uint32_t inversionCount(float u) const {
    if (u < cumulative_[kTabledTerms - 1]) {
      std::uint32_t k = 0;
      for (int j = 0; j < kTabledTerms - 1; ++j) k += cumulative_[j] <= u ? 1u : 0u;
      return k;
    }
    float p = lastTerm_, cumulative = cumulative_[kTabledTerms - 1];
    int k = kTabledTerms - 1;
    while (u >= cumulative && k < kInversionLimit) {
      ++k;
      p *= mean_ / static_cast<float>(k);
      cumulative += p;
    }
    return static_cast<std::uint32_t>(k);
  }

  /// The sequential search of the CDF, term by term (what inversionCount must equal; the GLSL twin's loop).
  std::uint32_t inversionCountBySearch(float u) const {
    float p = expNegMean_;
    float cumulative = p;
    int k = 0;
    while (u >= cumulative && k < kInversionLimit) {
      ++k;
      p *= mean_ / static_cast<float>(k);
      cumulative += p;
    }
    return static_cast<std::uint32_t>(k);
  }

private:
  /// Cumulative sums kept per sampler: 8 cover all but about 1e-4 of the draws at mean 1, and
  /// cost 8 divisions per distinct majorant of a brick.
  static constexpr int kTabledTerms = 8;
  static_assert(kTabledTerms <= kInversionLimit);

  float mean_;
  float expNegMean_ = 0.0f;
  float cumulative_[kTabledTerms] = {};
  float lastTerm_ = 0.0f;
  float slam_ = 0.0f, loglam_ = 0.0f, b_ = 0.0f, a_ = 0.0f, invAlpha_ = 0.0f, vr_ = 0.0f, logInvAlpha_ = 0.0f;
};

inline std::uint32_t poissonCount(float mean, RandomStream& rng) { return PoissonSampler(mean).draw(rng); }

/// RandomStream's uniforms for one key with the counter's half of the hash, pcgHash(counter),
/// from a table: a cell's draws use counters 0 .. about 4 maxCandidates, the same for every
/// cell, so half of each uniform's hashing is done once.
class CounterTabledStream {
public:
  /// Counters with a tabled hash: a PTRS count (at most 2 kPtrsTries uniforms) and the 4 uniforms
  /// of each of the 1024 candidates of a default plan (GenerationPlan::maxCandidates).
  static constexpr std::uint32_t kTabled = 2 * kPtrsTries + 4 * 1024;

  explicit CounterTabledStream(std::uint32_t key) : key_(key) {}
  std::uint32_t nextBits() {
    const std::uint32_t c = counter_++;
    return pcgHash(key_ ^ (c < kTabled ? table()[c] : pcgHash(c)));
  }
  float uniform() { return static_cast<float>(nextBits() >> 8) * 0x1.0p-24f; }
  /// The counter of the next draw.
  std::uint32_t counter() const { return counter_; }

private:
  static const std::uint32_t* table() {
    static const auto hashes = [] {
      std::array<std::uint32_t, kTabled> t{};
      for (std::uint32_t c = 0; c < kTabled; ++c) t[c] = pcgHash(c);
      return t;
    }();
    return hashes.data();
  }
  std::uint32_t key_;
  std::uint32_t counter_ = 0;
};

struct CellCounts {
  std::uint32_t kept = 0;
  std::uint32_t candidates = 0; // examined
  bool capped = false;
};

/// What a cell's draws depend on besides the RNG key: its majorant and candidate mean. Made once
/// per cell and used for every particle set (cellMajorant, or from ranges found another way).
struct CellMajorant {
  double sigmaMaxExact = 0.0;
  float sigmaMax = 0.0f;
  bool overflow = false; // the float majorant is inf: the thinning test runs in double
  PoissonSampler count{0.0f};
};

/// The majorant of a cell whose voxels c-1 .. c+1 take valid values in [lo, hi]; false where
/// the TF is zero there (the cell draws nothing).
inline bool majorantOf(float lo, float hi, const GenerationPlan& plan, const LayerPlan& layer, CellMajorant& m) {
  const TransferFunction& tf = *layer.tf;
  const double majorantAlpha = tf.maxAlpha(lo, hi);
  if (!(majorantAlpha > 0.0)) return false;
  m.sigmaMaxExact = TransferFunction::extinctionOf(majorantAlpha, tf.dtRef());
  m.sigmaMax = static_cast<float>(m.sigmaMaxExact);
  // Past float's range (dtRef below about 1e-37) the float thinning test inf < inf keeps nothing;
  // there the test runs in double, where the extinction is always finite (TransferFunction).
  m.overflow = std::isinf(m.sigmaMax);
  m.count = PoissonSampler(m.sigmaMax * plan.meanScale);
  return true;
}

/// The linear index of a cell, the first part of its RNG key.
inline std::uint64_t cellLinear(const Index3& cell, const Index3& dims) {
  return (static_cast<std::uint64_t>(cell[2]) * static_cast<std::uint64_t>(dims[1]) + static_cast<std::uint64_t>(cell[1])) *
             static_cast<std::uint64_t>(dims[0]) +
         static_cast<std::uint64_t>(cell[0]);
}

/// The thinning test of a candidate with sample s and uniform uKeep: kept with probability
/// sigma(s) w / sigmaMax, the TF's extinction in double as the reference.
inline bool keepCandidate(float uKeep, const CellSample& s, const CellMajorant& m, const TransferFunction& tf) {
  const double sigmaExact = TransferFunction::extinctionOf(tf.alpha(s.value), tf.dtRef());
  if (m.overflow) return double(uKeep) * m.sigmaMaxExact < sigmaExact * double(s.weight);
  const float sigma = static_cast<float>(sigmaExact) * s.weight;
  return uKeep * m.sigmaMax < sigma;
}

/// keepCandidate's answer, found without the TF and its logarithm for all but a few candidates:
/// per bin of values, bounds on float(sigma) that hold for every value in the bin. Where the
/// threshold uKeep sigmaMax lies below the lower bound the candidate is kept, at or over the
/// upper bound it is not, and only in between is sigma computed; so the decision, and the
/// particle set, are keepCandidate's to the bit.
class ExtinctionBounds {
public:
  /// Bins over [lo, hi], the values a brick's candidates can take (its cells' value ranges).
  ExtinctionBounds(const TransferFunction& tf, double lo, double hi, int bins) : tf_(&tf), lo_(lo), hi_(hi) {
    bins = hi > lo ? std::max(bins, 1) : 1;
    const double width = (hi - lo) / bins;
    invWidth_ = width > 0.0 ? 1.0 / width : 0.0;
    low_.resize(static_cast<std::size_t>(bins));
    high_.resize(low_.size());
    const std::vector<OpacityPoint>& points = tf.opacityPoints();
    for (int i = 0; i < bins; ++i) {
      // Bin i is widened by a bin on each side, which covers the rounding of the bin index.
      const double a = std::max(lo, lo + (i - 1) * width), b = std::min(hi, lo + (i + 2) * width);
      double alphaLo = std::min(tf.alpha(a), tf.alpha(b)), alphaHi = std::max(tf.alpha(a), tf.alpha(b));
      // Alpha is linear between its points, so its extremes are at the ends or at the points,
      // each with its own alpha: at a step (two points of one value) tf.alpha gives only the
      // right-hand side, while values just below it take the left-hand one.
      for (const OpacityPoint& p : points)
        if (p.value >= a && p.value <= b) {
          alphaLo = std::min(alphaLo, p.alpha);
          alphaHi = std::max(alphaHi, p.alpha);
        }
      // The margin covers the last bits of alpha's and log1p's rounding (below 1e-10 relative,
      // kMaxAlpha's 1 - 1e-6 included).
      low_[static_cast<std::size_t>(i)] = static_cast<float>(TransferFunction::extinctionOf(alphaLo, tf.dtRef()) * (1.0 - 1e-7));
      high_[static_cast<std::size_t>(i)] = static_cast<float>(TransferFunction::extinctionOf(alphaHi, tf.dtRef()) * (1.0 + 1e-7));
    }
  }

  bool keep(float uKeep, const CellSample& s, const CellMajorant& m) const {
    // With weight 1 keepCandidate's sigma is float(sigma) itself; a value outside [lo, hi] has
    // no bin (it cannot happen for a brick's candidates, but the exact test is always right).
    if (!m.overflow && s.weight == 1.0f && s.value >= lo_ && s.value <= hi_) {
      const float threshold = uKeep * m.sigmaMax;
      const double at = (double(s.value) - lo_) * invWidth_;
      const auto bin = static_cast<std::size_t>(std::clamp(at, 0.0, static_cast<double>(low_.size() - 1)));
      if (threshold < low_[bin]) return true;
      if (threshold >= high_[bin]) return false;
    }
    return keepCandidate(uKeep, s, m, *tf_);
  }

  /// The bins for the SIMD thinning (cell_keys.hpp's ThinningBins).
  const float* lowBounds() const { return low_.data(); }
  const float* highBounds() const { return high_.data(); }
  int bins() const { return static_cast<int>(low_.size()); }
  double lo() const { return lo_; }
  double hi() const { return hi_; }
  double invWidth() const { return invWidth_; }

private:
  const TransferFunction* tf_;
  double lo_, hi_, invWidth_ = 0.0;
  std::vector<float> low_, high_;
};

/// Whether an index-space candidate lies past the box's far corner (GenerationPlan::boxHigh).
inline bool outsideBox(const glm::vec3& p, const GenerationPlan& plan) {
  return p.x > plan.boxHigh.x || p.y > plan.boxHigh.y || p.z > plan.boxHigh.z;
}

/// The candidates of one cell of one set, from its stream (positioned at its count draw):
/// `keep(uKeep, sample)` thins them and `emit(indexPoint, value)` is called for each kept one,
/// in draw order. Draw order per candidate: x, y, z of the position, then the thinning uniform.
template <typename Stream, typename Keep, typename Emit>
CellCounts drawCandidates(const PaddedBrickView& b, const glm::vec3& corner, Stream& rng, const CellMajorant& m,
                          const GenerationPlan& plan, Keep&& keep, Emit&& emit) {
  CellCounts counts;
  const std::uint32_t n = m.count.draw(rng);
  const std::uint32_t examined = std::min(n, plan.maxCandidates);
  counts.capped = n > plan.maxCandidates;
  for (std::uint32_t j = 0; j < examined; ++j) {
    const float ux = rng.uniform();
    const float uy = rng.uniform();
    const float uz = rng.uniform();
    const float uKeep = rng.uniform();
    counts.candidates = j + 1;
    const glm::vec3 p = corner + glm::vec3(ux, uy, uz);
    if (outsideBox(p, plan)) continue;
    const CellSample s = interpolateAt(b, p, plan.dims);
    if (!(s.weight > 0.0f)) continue;
    if (!keep(uKeep, s)) continue;
    if (counts.kept == plan.maxPerCell) {
      counts.capped = true;
      break;
    }
    ++counts.kept;
    emit(p, s.value);
  }
  return counts;
}

/// The index-space corner of a cell's candidates (the cell's voxel centre - 0.5).
inline glm::vec3 cellCorner(const Index3& cell) {
  return glm::vec3(static_cast<float>(cell[0]), static_cast<float>(cell[1]), static_cast<float>(cell[2])) - 0.5f;
}

/// One cell's particles of one layer and one set, given its majorant: `emit(indexPoint, value)`
/// is called for each kept one, in draw order (the plain form of the generator's cell loop).
template <typename Emit>
CellCounts drawCell(const PaddedBrickView& b, const Index3& cell, std::uint64_t linear, const CellMajorant& m,
                    const GenerationPlan& plan, const LayerPlan& layer, std::uint32_t layerIndex, std::uint32_t ensemble,
                    std::uint32_t seed, Emit&& emit) {
  const TransferFunction& tf = *layer.tf;
  RandomStream rng(cellKey(linear, layerIndex, ensemble, seed));
  return drawCandidates(
      b, cellCorner(cell), rng, m, plan, [&](float uKeep, const CellSample& s) { return keepCandidate(uKeep, s, m, tf); },
      emit);
}

/// One cell's particles of one layer: `emit(indexPoint, value)` is called for each kept one, in
/// draw order (the majorant from the cell's own voxels, then drawCell).
template <typename Emit>
CellCounts generateCell(const PaddedBrickView& b, const Index3& cell, const GenerationPlan& plan, const LayerPlan& layer,
                        std::uint32_t layerIndex, std::uint32_t ensemble, std::uint32_t seed, Emit&& emit) {
  float lo = 0.0f, hi = 0.0f;
  if (!cellValueRange(b, cell, plan.dims, lo, hi)) return {};
  CellMajorant m;
  if (!majorantOf(lo, hi, plan, layer, m)) return {};
  return drawCell(b, cell, cellLinear(cell, plan.dims), m, plan, layer, layerIndex, ensemble, seed, emit);
}

} // namespace apbr::renderer::particles
