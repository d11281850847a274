#pragma once
// A layer's transfer function in float for the ray caster's inner loop: the piecewise-linear
// opacity and colour of TransferFunction, evaluated exactly (same segments, same right-continuous
// steps), with a dense table from value to segment so that finding the segment is one multiply
// and a load instead of a binary search. A table of the function's values would be cheaper still
// but is not exact where a control point falls inside a cell, and the expected estimator must
// stay within 100 dB of the double-precision reference. The arrays are planar (one per
// coefficient) so the SIMD path (simd_samples.cpp) gathers from them directly.
#include "apbr/renderer/transfer_function.hpp"

#include <glm/vec3.hpp>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

namespace apbr::renderer::cpu {

/// One piecewise-linear function of up to three channels over sorted knots.
class DenseSegments {
public:
  /// Table cells over the knot range: 4096 cells make a second knot in one cell rare for TFs
  /// of a few dozen points, and the table fits in L1 (16 KiB).
  static constexpr int kCells = 4096;
  /// Knots that fit one 512-bit vector of floats.
  static constexpr std::size_t kRegisterKnots = 16;

  template <typename Point, typename Value> DenseSegments(const std::vector<Point>& points, Value valueOf) {
    std::vector<glm::dvec3> values;
    for (const Point& p : points) {
      knots_.push_back(static_cast<float>(p.value));
      values.push_back(valueOf(p));
    }
    const std::size_t n = knots_.size();
    for (int c = 0; c < 3; ++c) {
      front_[static_cast<std::size_t>(c)] = static_cast<float>(values.front()[c]);
      back_[static_cast<std::size_t>(c)] = static_cast<float>(values.back()[c]);
    }
    // Segment i (knots i, i + 1) for i < n - 1; one spare entry so a gather at n - 1 stays inside.
    inverseWidth_.assign(n, 0.0f);
    for (auto& a : start_) a.assign(n, 0.0f);
    for (auto& a : rise_) a.assign(n, 0.0f);
    for (std::size_t i = 0; i + 1 < n; ++i) {
      if (knots_[i + 1] > knots_[i]) inverseWidth_[i] = 1.0f / (knots_[i + 1] - knots_[i]);
      for (std::size_t c = 0; c < 3; ++c) {
        start_[c][i] = static_cast<float>(values[i][static_cast<int>(c)]);
        rise_[c][i] = static_cast<float>(values[i + 1][static_cast<int>(c)]) - start_[c][i];
      }
    }
    // The same tables padded to one 512-bit vector, for the SIMD path's register lookup.
    if (n <= kRegisterKnots) {
      auto pad = [](const std::vector<float>& v, std::array<float, kRegisterKnots>& out) {
        out.fill(0.0f);
        std::copy(v.begin(), v.end(), out.begin());
      };
      pad(knots_, registerKnots_);
      pad(inverseWidth_, registerInverseWidths_);
      for (std::size_t c = 0; c < 3; ++c) {
        pad(start_[c], registerStarts_[c]);
        pad(rise_[c], registerRises_[c]);
      }
    }
    low_ = knots_.front();
    const float span = knots_.back() - knots_.front();
    scale_ = span > 0.0f ? static_cast<float>(kCells) / span : 0.0f;
    cellSegment_.resize(kCells);
    for (int c = 0; c < kCells; ++c) {
      const float start = low_ + static_cast<float>(c) / (scale_ > 0.0f ? scale_ : 1.0f);
      cellSegment_[static_cast<std::size_t>(c)] = std::max(0, segmentFrom(start, 0));
    }
  }

  /// i with knots[i] <= v < knots[i + 1]; -1 below the first knot (or NaN), n - 1 at or above the
  /// last. The table gives a start; the two loops make the answer exact whatever the rounding of
  /// the cell boundaries.
  int segment(float v) const {
    if (!(v >= knots_.front())) return -1;
    const int last = static_cast<int>(knots_.size()) - 1;
    if (v >= knots_.back()) return last;
    return segmentFrom(v, cellSegment_[static_cast<std::size_t>(cellOf(v))]);
  }

  /// Channel c at v (TransferFunction's formula p0 + t (p1 - p0), clamped to [0, 1]).
  float value(int segment, float v, int c) const {
    const auto uc = static_cast<std::size_t>(c);
    if (segment < 0) return front_[uc];
    const auto i = static_cast<std::size_t>(segment);
    if (i + 1 >= knots_.size()) return back_[uc];
    const float t = (v - knots_[i]) * inverseWidth_[i];
    return std::clamp(start_[uc][i] + t * rise_[uc][i], 0.0f, 1.0f);
  }

  int cellOf(float v) const { return std::clamp(static_cast<int>((v - low_) * scale_), 0, kCells - 1); }

  // The tables, for the SIMD path.
  const std::vector<float>& knots() const { return knots_; }
  const std::vector<std::int32_t>& cellSegments() const { return cellSegment_; }
  const std::vector<float>& inverseWidths() const { return inverseWidth_; }
  const std::vector<float>& starts(int c) const { return start_[static_cast<std::size_t>(c)]; }
  const std::vector<float>& rises(int c) const { return rise_[static_cast<std::size_t>(c)]; }
  float front(int c) const { return front_[static_cast<std::size_t>(c)]; }
  float back(int c) const { return back_[static_cast<std::size_t>(c)]; }
  const float* registerKnots() const { return registerKnots_.data(); }
  const float* registerInverseWidths() const { return registerInverseWidths_.data(); }
  const float* registerStarts(int c) const { return registerStarts_[static_cast<std::size_t>(c)].data(); }
  const float* registerRises(int c) const { return registerRises_[static_cast<std::size_t>(c)].data(); }
  float low() const { return low_; }
  float scale() const { return scale_; }

private:
  int segmentFrom(float v, int start) const {
    const int last = static_cast<int>(knots_.size()) - 1;
    int i = std::min(start, std::max(last - 1, 0));
    while (i > 0 && v < knots_[static_cast<std::size_t>(i)]) --i;
    while (i < last && v >= knots_[static_cast<std::size_t>(i) + 1]) ++i;
    if (i == 0 && !(v >= knots_[0])) return -1;
    return i;
  }

  std::vector<float> knots_;
  std::vector<float> inverseWidth_;
  std::array<std::vector<float>, 3> start_, rise_;
  std::array<float, 3> front_{}, back_{};
  std::vector<std::int32_t> cellSegment_;
  alignas(64) std::array<float, kRegisterKnots> registerKnots_{}, registerInverseWidths_{};
  alignas(64) std::array<std::array<float, kRegisterKnots>, 3> registerStarts_{}, registerRises_{};
  float low_ = 0.0f, scale_ = 0.0f;
};

/// A layer's TF as the ray caster uses it.
class DenseTransferFunction {
public:
  explicit DenseTransferFunction(const TransferFunction& tf)
      : opacity_(tf.opacityPoints(), [](const OpacityPoint& p) { return glm::dvec3(p.alpha, 0.0, 0.0); }),
        colour_(tf.colourPoints(), [](const ColourPoint& p) { return p.colour; }),
        inverseDtRef_(static_cast<float>(1.0 / tf.dtRef())),
        infLow_(static_cast<float>(tf.valueLow())), infHigh_(static_cast<float>(tf.valueHigh())) {}

  /// a_tf(v) in [0, 1]; 0 for NaN.
  float alpha(float v) const {
    if (std::isnan(v)) return 0.0f;
    return opacity_.value(opacity_.segment(v), v, 0);
  }
  glm::vec3 colour(float v) const {
    const int s = colour_.segment(v);
    return {colour_.value(s, v, 0), colour_.value(s, v, 1), colour_.value(s, v, 2)};
  }
  /// 1 - (1 - a)^(length / dtRef), through log1p and expm1 as TransferFunction::correctOpacity.
  float corrected(float alphaTf, float length) const {
    if (alphaTf <= 0.0f || length == 0.0f) return 0.0f;
    if (alphaTf >= 1.0f) return 1.0f;
    return std::clamp(-std::expm1(std::log1p(-alphaTf) * (length * inverseDtRef_)), 0.0f, 1.0f);
  }
  /// sigma = -ln(1 - min(a, kMaxAlpha)) / dtRef (TransferFunction::extinctionOf).
  float extinction(float alphaTf) const {
    if (!(alphaTf > 0.0f)) return 0.0f;
    return -std::log1p(-std::min(alphaTf, static_cast<float>(TransferFunction::kMaxAlpha))) * inverseDtRef_;
  }
  float infLow() const { return infLow_; }
  float infHigh() const { return infHigh_; }
  float inverseDtRef() const { return inverseDtRef_; }
  const DenseSegments& opacity() const { return opacity_; }
  const DenseSegments& colours() const { return colour_; }

private:
  DenseSegments opacity_;
  DenseSegments colour_;
  float inverseDtRef_;
  float infLow_, infHigh_;
};

} // namespace apbr::renderer::cpu
