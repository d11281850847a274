// The SIMD sample batch (simd_samples.hpp), compiled once per instruction set by Highway's
// foreach_target and chosen at run time (HWY_DYNAMIC_DISPATCH).
#undef HWY_TARGET_INCLUDE
#define HWY_TARGET_INCLUDE "cpu/simd_samples.cpp"
// Fewer targets build faster on small machines: AVX-512, AVX2 and SSE4 cover x86 CPUs of the
// last decade; the emulated 128-bit target stays as the fallback.
#ifndef HWY_DISABLED_TARGETS
#define HWY_DISABLED_TARGETS (HWY_SSSE3 | HWY_AVX3_DL)
#endif
#include <hwy/foreach_target.h> // must come before highway.h

#include <hwy/highway.h>
// Per-target include guards: after highway.h, re-included for every target.
#include <hwy/contrib/math/math-inl.h>

#include "cpu/simd_samples.hpp"

#include <bit>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>

// Vectors start as hn::Undefined (no instructions) where zeroing them cost 10% of a frame in
// profiles; every one read is written first, which GCC cannot always prove across the
// colour / shading branches.
#pragma GCC diagnostic push
#pragma GCC diagnostic ignored "-Wmaybe-uninitialized"
HWY_BEFORE_NAMESPACE();
namespace apbr::renderer::cpu::HWY_NAMESPACE {
namespace hn = hwy::HWY_NAMESPACE;

using DF = hn::ScalableTag<float>;
using DI = hn::RebindToSigned<DF>;
using DU = hn::RebindToUnsigned<DF>;
using VF = hn::Vec<DF>;
using VI = hn::Vec<DI>;
using MF = hn::Mask<DF>;

/// Voxels x and x + 1 (pair) or x - 1 .. x + 2 (quad) of the rows at `index` (voxel index in
/// the block), per lane. Byte-sized and 16-bit voxels come four or two to a 32-bit gather.
template <typename T> struct Rows;

template <> struct Rows<std::uint8_t> {
  static HWY_INLINE void quad(const void* base, VI index, VF& m, VF& v0, VF& v1, VF& v2) {
    const DI di;
    const DF df;
    const DU du;
    const auto w = hn::BitCast(du, hn::GatherOffset(di, static_cast<const std::int32_t*>(base), hn::Sub(index, hn::Set(di, 1))));
    const auto mask = hn::Set(du, 0xFFu);
    m = hn::ConvertTo(df, hn::BitCast(di, hn::And(w, mask)));
    v0 = hn::ConvertTo(df, hn::BitCast(di, hn::And(hn::ShiftRight<8>(w), mask)));
    v1 = hn::ConvertTo(df, hn::BitCast(di, hn::And(hn::ShiftRight<16>(w), mask)));
    v2 = hn::ConvertTo(df, hn::BitCast(di, hn::ShiftRight<24>(w)));
  }
  static HWY_INLINE void pair(const void* base, VI index, VF& v0, VF& v1) {
    VF m, v2;
    quad(base, index, m, v0, v1, v2); // the same one gather: x - 1 .. x + 2 stay inside the block
  }
};

template <bool kSigned> struct Rows16 {
  /// The two 16-bit voxels at `index`, index + 1.
  static HWY_INLINE void two(const void* base, VI index, VF& a, VF& b) {
    const DI di;
    const DF df;
    const auto w = hn::GatherOffset(di, static_cast<const std::int32_t*>(base), hn::Add(index, index));
    if constexpr (kSigned) {
      a = hn::ConvertTo(df, hn::ShiftRight<16>(hn::ShiftLeft<16>(w)));
      b = hn::ConvertTo(df, hn::ShiftRight<16>(w));
    } else {
      const DU du;
      const auto u = hn::BitCast(du, w);
      a = hn::ConvertTo(df, hn::BitCast(di, hn::And(u, hn::Set(du, 0xFFFFu))));
      b = hn::ConvertTo(df, hn::BitCast(di, hn::ShiftRight<16>(u)));
    }
  }
  static HWY_INLINE void quad(const void* base, VI index, VF& m, VF& v0, VF& v1, VF& v2) {
    const DI di;
    two(base, hn::Sub(index, hn::Set(di, 1)), m, v0);
    two(base, hn::Add(index, hn::Set(di, 1)), v1, v2);
  }
  static HWY_INLINE void pair(const void* base, VI index, VF& v0, VF& v1) { two(base, index, v0, v1); }
};
template <> struct Rows<std::uint16_t> : Rows16<false> {};
template <> struct Rows<std::int16_t> : Rows16<true> {};

template <> struct Rows<float> {
  static HWY_INLINE void quad(const void* base, VI index, VF& m, VF& v0, VF& v1, VF& v2) {
    const DI di;
    const DF df;
    const float* p = static_cast<const float*>(base);
    m = hn::GatherIndex(df, p, hn::Sub(index, hn::Set(di, 1)));
    v0 = hn::GatherIndex(df, p, index);
    v1 = hn::GatherIndex(df, p, hn::Add(index, hn::Set(di, 1)));
    v2 = hn::GatherIndex(df, p, hn::Add(index, hn::Set(di, 2)));
  }
  static HWY_INLINE void pair(const void* base, VI index, VF& v0, VF& v1) {
    const DI di;
    const DF df;
    const float* p = static_cast<const float*>(base);
    v0 = hn::GatherIndex(df, p, index);
    v1 = hn::GatherIndex(df, p, hn::Add(index, hn::Set(di, 1)));
  }
};

HWY_INLINE VF lerp(VF a, VF b, VF t) { return hn::MulAdd(t, hn::Sub(b, a), a); }
// Named functions, not lambdas: GCC does not give a lambda its enclosing function's target.
HWY_INLINE VF lerp2(VF a00, VF a10, VF a01, VF a11, VF s, VF t) { return lerp(lerp(a00, a10, s), lerp(a01, a11, s), t); }

/// A piecewise-linear function's segment per lane (DenseSegments::segment), and which lanes lie
/// below the first or at or above the last knot.
struct Segments {
  VI index;
  MF below, above;
};

/// Most knots held in registers: a TF with at most one vector of knots (16 with AVX-512, 8 with
/// AVX2) finds its segments by comparisons and its coefficients by lane permutes instead of the
/// dense table's gathers. Both give the same segment (the one holding v, steps right-continuous).
constexpr int kMaxRegisterKnots = static_cast<int>(DenseSegments::kRegisterKnots);

/// One function's tables for one batch.
struct Lookup {
  const DenseSegments* s = nullptr;
  int n = 0;
  bool inRegisters = false;
  VF knots, inverseWidths, starts[3], rises[3];
};

HWY_INLINE void makeLookup(const DenseSegments& s, int channels, Lookup& l) {
  const DF df;
  l.s = &s;
  l.n = static_cast<int>(s.knots().size());
  l.inRegisters = l.n <= static_cast<int>(hn::Lanes(df)) && l.n <= kMaxRegisterKnots;
  // Undefined: no instructions (zeroing these 1.5 KiB per batch showed in profiles); only the
  // register path reads them.
  l.knots = l.inverseWidths = hn::Undefined(df);
  for (int c = 0; c < 3; ++c) l.starts[c] = l.rises[c] = hn::Undefined(df);
  if (!l.inRegisters) return;
  // The padded tables are 64-byte aligned and at least one vector long.
  l.knots = hn::Load(df, s.registerKnots());
  l.inverseWidths = hn::Load(df, s.registerInverseWidths());
  for (int c = 0; c < channels; ++c) {
    l.starts[c] = hn::Load(df, s.registerStarts(c));
    l.rises[c] = hn::Load(df, s.registerRises(c));
  }
}

HWY_INLINE Segments findSegments(const Lookup& l, VF v) {
  const DF df;
  const DI di;
  const DenseSegments& s = *l.s;
  const std::vector<float>& knots = s.knots();
  const int n = l.n;
  Segments out;
  out.below = hn::Not(hn::Ge(v, hn::Set(df, knots.front())));
  out.above = hn::Ge(v, hn::Set(df, knots.back()));
  if (n == 1) {
    out.index = hn::Zero(di);
    return out;
  }
  const auto insideI = hn::RebindMask(di, hn::Not(hn::Or(out.below, out.above)));
  if (l.inRegisters) {
    // Inside [knot 0, knot n - 1): the segment is the number of inner knots <= v.
    VI seg = hn::Zero(di);
    for (int i = 1; i + 1 < n; ++i)
      seg = hn::Sub(seg, hn::VecFromMask(di, hn::RebindMask(di, hn::Ge(v, hn::Set(df, knots[static_cast<std::size_t>(i)])))));
    out.index = hn::IfThenElseZero(insideI, seg);
    return out;
  }
  const auto cellF = hn::Mul(hn::Sub(v, hn::Set(df, s.low())), hn::Set(df, s.scale()));
  // Clamp in float first: out-of-range floats do not convert to a defined integer.
  const auto clamped = hn::Min(hn::Max(cellF, hn::Zero(df)), hn::Set(df, float(DenseSegments::kCells - 1)));
  VI seg = hn::GatherIndex(di, s.cellSegments().data(), hn::ConvertTo(di, clamped));
  const VI lastSegment = hn::Set(di, n - 2);
  seg = hn::Min(seg, lastSegment);
  // Exact whatever the table's rounding, as segmentFrom: forward while the next knot is <= v,
  // back while this one is > v. Each loop runs at most n - 1 times.
  for (int i = 0; i < n; ++i) {
    const VI next = hn::Add(seg, hn::Set(di, 1));
    const auto step = hn::And(hn::And(insideI, hn::Lt(seg, lastSegment)),
                              hn::RebindMask(di, hn::Ge(v, hn::GatherIndex(df, knots.data(), next))));
    if (hn::AllFalse(di, step)) break;
    seg = hn::IfThenElse(step, next, seg);
  }
  for (int i = 0; i < n; ++i) {
    const auto step = hn::And(hn::And(insideI, hn::Gt(seg, hn::Zero(di))),
                              hn::RebindMask(di, hn::Lt(v, hn::GatherIndex(df, knots.data(), seg))));
    if (hn::AllFalse(di, step)) break;
    seg = hn::Sub(seg, hn::IfThenElseZero(step, hn::Set(di, 1)));
  }
  out.index = hn::IfThenElseZero(insideI, seg);
  return out;
}

/// Channel c at v: TransferFunction's p0 + t (p1 - p0), clamped to [0, 1], constant outside.
HWY_INLINE VF segmentValue(const Lookup& l, const Segments& seg, VF v, int c) {
  const DF df;
  const DenseSegments& s = *l.s;
  VF x0, inverseWidth, start, rise;
  if (l.inRegisters) {
    const auto idx = hn::IndicesFromVec(df, seg.index);
    x0 = hn::TableLookupLanes(l.knots, idx);
    inverseWidth = hn::TableLookupLanes(l.inverseWidths, idx);
    start = hn::TableLookupLanes(l.starts[c], idx);
    rise = hn::TableLookupLanes(l.rises[c], idx);
  } else {
    x0 = hn::GatherIndex(df, s.knots().data(), seg.index);
    inverseWidth = hn::GatherIndex(df, s.inverseWidths().data(), seg.index);
    start = hn::GatherIndex(df, s.starts(c).data(), seg.index);
    rise = hn::GatherIndex(df, s.rises(c).data(), seg.index);
  }
  const VF t = hn::Mul(hn::Sub(v, x0), inverseWidth);
  VF y = hn::Min(hn::Max(hn::MulAdd(t, rise, start), hn::Zero(df)), hn::Set(df, 1.0f));
  y = hn::IfThenElse(seg.above, hn::Set(df, s.back(c)), y);
  return hn::IfThenElse(seg.below, hn::Set(df, s.front(c)), y);
}

/// Rule 5's lighting of the colours c from the index-space gradient (ray_caster.cpp's shade).
HWY_INLINE void shadeLanes(const SampleBatch& b, VF gx, VF gy, VF gz, VF c[3]) {
  const DF df;
  const VF zero = hn::Zero(df), one = hn::Set(df, 1.0f);
  const glm::mat3& m = b.gradientToWorld;
  VF w[3];
  for (int r = 0; r < 3; ++r)
    w[r] = hn::MulAdd(hn::Set(df, m[2][r]), gz, hn::MulAdd(hn::Set(df, m[1][r]), gy, hn::Mul(hn::Set(df, m[0][r]), gx)));
  const VF length = hn::Sqrt(hn::MulAdd(w[0], w[0], hn::MulAdd(w[1], w[1], hn::Mul(w[2], w[2]))));
  const MF hasNormal = hn::And(hn::Gt(length, zero), hn::Lt(length, hn::Set(df, std::numeric_limits<float>::infinity())));
  const VF dot = hn::MulAdd(w[0], hn::Set(df, b.direction.x),
                            hn::MulAdd(w[1], hn::Set(df, b.direction.y), hn::Mul(w[2], hn::Set(df, b.direction.z))));
  const VF nl = hn::IfThenElseZero(hasNormal, hn::Min(hn::Div(hn::Abs(dot), length), one));
  const VF specular = hn::IfThenElseZero(
      hn::Gt(nl, zero), hn::Mul(hn::Set(df, b.specular), hn::Exp(df, hn::Mul(hn::Set(df, b.shininess), hn::Log(df, nl)))));
  const VF lit = hn::MulAdd(hn::Set(df, b.diffuse), nl, hn::Set(df, b.ambient));
  const VF unlit = hn::Set(df, b.ambient + b.diffuse);
  for (int i = 0; i < 3; ++i) c[i] = hn::IfThenElse(hasNormal, hn::MulAdd(c[i], lit, specular), hn::Mul(c[i], unlit));
}

/// Sample k's block-local coordinate on one axis, first + k stride, clamped to [lowest,
/// highest]. The walk puts every sample's lower corner in the brick, block-local 1 .. edge - 3
/// (the scalar path decides that in double). A sample on a brick face may round across it in
/// float: the clamp to [1, edge - 2) keeps its corner in the block, where it interpolates with a
/// fraction a rounding away from the scalar path's instead of reading outside.
HWY_INLINE VF clampedPosition(VF k, float stride, float first, VF lowest, VF highest) {
  const DF df;
  return hn::Min(hn::Max(hn::MulAdd(k, hn::Set(df, stride), hn::Set(df, first)), lowest), highest);
}

/// The largest float below edge - 2 (std::nextafter towards 0, which is a library call per
/// batch): edge - 2 >= 1 is a positive normal float, its predecessor one bit pattern lower.
HWY_INLINE float belowEdge(std::int32_t edge) {
  return std::bit_cast<float>(std::bit_cast<std::uint32_t>(static_cast<float>(edge - 2)) - 1u);
}

/// Rule 4's opacity correction 1 - (1 - a)^ratio through Log1p and Expm1 (DenseTransferFunction::
/// corrected), lane by lane.
HWY_INLINE VF correctedAlpha(VF alphaTf, VF ratio) {
  const DF df;
  const VF one = hn::Set(df, 1.0f), zero = hn::Zero(df);
  VF a = hn::Neg(hn::Expm1(df, hn::Mul(hn::Log1p(df, hn::Neg(alphaTf)), ratio)));
  a = hn::Min(hn::Max(a, zero), one);
  a = hn::IfThenElse(hn::Ge(alphaTf, one), one, a);
  return hn::IfThenZeroElse(hn::Le(alphaTf, zero), a);
}

/// The voxel index in the block of the lower corners (bx, by, bz) (whole floats in the block):
/// computed in float, where whole numbers below 2^24 are exact, so one conversion instead of
/// three and two dependent integer multiplies.
HWY_INLINE VI cornerIndex(VF bx, VF by, VF bz, VF edge, VF edgeSquared) {
  const DI di;
  return hn::ConvertTo(di, hn::MulAdd(bz, edgeSquared, hn::MulAdd(by, edge, bx)));
}

/// What every vector of an unshaded batch in a plain block shares.
struct PlainBatch {
  const void* base;
  VI vE, vE2;
  VF edgeF, edgeSquaredF;
  VF lowest, highest, ratio, iota;
  glm::vec3 first, stride;
};

/// The interpolated value of the vector of samples from `start`, the nested lerps of its eight
/// corners (as sampleTyped's).
template <typename T> HWY_INLINE VF plainValue(const PlainBatch& p, int start) {
  const DF df;
  const VF k = hn::Add(p.iota, hn::Set(df, float(start)));
  const VF px = clampedPosition(k, p.stride.x, p.first.x, p.lowest, p.highest);
  const VF py = clampedPosition(k, p.stride.y, p.first.y, p.lowest, p.highest);
  const VF pz = clampedPosition(k, p.stride.z, p.first.z, p.lowest, p.highest);
  const VF bx = hn::Floor(px), by = hn::Floor(py), bz = hn::Floor(pz);
  const VF fx = hn::Sub(px, bx), fy = hn::Sub(py, by), fz = hn::Sub(pz, bz);
  const VI at = cornerIndex(bx, by, bz, p.edgeF, p.edgeSquaredF);
  VF v[8];
  const VI rows[4] = {at, hn::Add(at, p.vE), hn::Add(at, p.vE2), hn::Add(hn::Add(at, p.vE), p.vE2)};
  for (int r = 0; r < 4; ++r) Rows<T>::pair(p.base, rows[r], v[2 * r], v[2 * r + 1]);
  return lerp(lerp(lerp(v[0], v[1], fx), lerp(v[2], v[3], fx), fy), lerp(lerp(v[4], v[5], fx), lerp(v[6], v[7], fx), fy), fz);
}

/// Two vectors of an unshaded batch at once (samples start .. start + 2 lanes): the same
/// operations per lane as sampleTyped's one vector, so the same bits, but two independent chains
/// of gathers, lerps, Log1p and Expm1 in flight where one leaves the core waiting on latency.
template <typename T>
HWY_INLINE void sampleTwoPlain(const PlainBatch& p, const Lookup& opacity, const Lookup& colour, SampleBatch& b, int start) {
  const DF df;
  const int lanes = static_cast<int>(hn::Lanes(df));
  const VF zero = hn::Zero(df);
  VF value[2], alphaTf[2];
  for (int i = 0; i < 2; ++i) value[i] = plainValue<T>(p, start + i * lanes);
  for (int i = 0; i < 2; ++i) alphaTf[i] = segmentValue(opacity, findSegments(opacity, value[i]), value[i], 0);
  // Both vectors wholly where the TF is zero: exactly the alphas the code below would give.
  if (hn::AllTrue(df, hn::Le(hn::Max(alphaTf[0], alphaTf[1]), zero))) {
    hn::Store(zero, df, b.alpha + start);
    hn::Store(zero, df, b.alpha + start + lanes);
    return;
  }
  for (int i = 0; i < 2; ++i) hn::Store(correctedAlpha(alphaTf[i], p.ratio), df, b.alpha + start + i * lanes);
  if (!b.colour) return;
  for (int i = 0; i < 2; ++i) {
    const Segments cs = findSegments(colour, value[i]);
    hn::Store(segmentValue(colour, cs, value[i], 0), df, b.red + start + i * lanes);
    hn::Store(segmentValue(colour, cs, value[i], 1), df, b.green + start + i * lanes);
    hn::Store(segmentValue(colour, cs, value[i], 2), df, b.blue + start + i * lanes);
  }
}

template <typename T> HWY_INLINE void sampleTyped(SampleBatch& b) {
  const DF df;
  const DI di;
  const int lanes = static_cast<int>(hn::Lanes(df));
  const VoxelBlock& block = *b.block;
  const void* base = block.data();
  const auto edge = static_cast<std::int32_t>(block.edge);
  const VI vE = hn::Set(di, edge), vE2 = hn::Set(di, edge * edge);
  const VF edgeF = hn::Set(df, float(edge)), edgeSquaredF = hn::Set(df, float(edge * edge));
  const VF lowestF = hn::Set(df, 1.0f);
  const VF highestF = hn::Set(df, belowEdge(edge));
  const DenseTransferFunction& tf = *b.tf;
  Lookup opacity, colour;
  makeLookup(tf.opacity(), 1, opacity);
  makeLookup(tf.colours(), 3, colour);
  const VF ratio = hn::Set(df, b.length * tf.inverseDtRef());
  const VF zero = hn::Zero(df), half = hn::Set(df, 0.5f);
  const glm::vec3 first(b.first), stride(b.stride);
  const VF iota = hn::Iota(df, 0.0f);

  int start = 0;
  if (!(b.colour && b.shading)) {
    const PlainBatch plain{base, vE, vE2, edgeF, edgeSquaredF, lowestF, highestF, ratio, iota, first, stride};
    for (; start + lanes < b.count; start += 2 * lanes) sampleTwoPlain<T>(plain, opacity, colour, b, start);
  }
  for (; start < b.count; start += lanes) {
    const VF k = hn::Add(iota, hn::Set(df, float(start)));
    const VF px = clampedPosition(k, stride.x, first.x, lowestF, highestF);
    const VF py = clampedPosition(k, stride.y, first.y, lowestF, highestF);
    const VF pz = clampedPosition(k, stride.z, first.z, lowestF, highestF);
    const VF bx = hn::Floor(px), by = hn::Floor(py), bz = hn::Floor(pz);
    const VF fx = hn::Sub(px, bx), fy = hn::Sub(py, by), fz = hn::Sub(pz, bz);
    const VI at = cornerIndex(bx, by, bz, edgeF, edgeSquaredF);
    // Corner c = dx + 2 dy + 4 dz, and for the gradient the x - 1 / x + 2 voxels of each row.
    VF v[8], ex[8], ey[8], ez[8];
    for (int i = 0; i < 8; ++i) v[i] = ex[i] = ey[i] = ez[i] = hn::Undefined(df); // every read one is set below
    const VI rows[4] = {at, hn::Add(at, vE), hn::Add(at, vE2), hn::Add(hn::Add(at, vE), vE2)};
    const bool gradient = b.colour && b.shading;
    for (int r = 0; r < 4; ++r) {
      if (gradient) Rows<T>::quad(base, rows[r], ex[2 * r], v[2 * r], v[2 * r + 1], ex[2 * r + 1]);
      else Rows<T>::pair(base, rows[r], v[2 * r], v[2 * r + 1]);
    }
    const VF value = lerp(lerp(lerp(v[0], v[1], fx), lerp(v[2], v[3], fx), fy),
                          lerp(lerp(v[4], v[5], fx), lerp(v[6], v[7], fx), fy), fz);
    const Segments os = findSegments(opacity, value);
    const VF alphaTf = segmentValue(opacity, os, value, 0);
    // A third of the vectors in occupied cells of ch2 lie wholly where the TF is zero (air and
    // tissue below the ramp inside a cell that also holds skin): their alphas are exactly 0, as
    // the code below would give, without the logarithm, the exponential and the colours.
    if (hn::AllTrue(df, hn::Le(alphaTf, zero))) {
      hn::Store(zero, df, b.alpha + start);
      continue;
    }
    hn::Store(correctedAlpha(alphaTf, ratio), df, b.alpha + start);
    if (b.colour) {
      const Segments cs = findSegments(colour, value);
      VF c[3] = {segmentValue(colour, cs, value, 0), segmentValue(colour, cs, value, 1), segmentValue(colour, cs, value, 2)};
      if (b.shading) {
        // The rows y - 1, y + 2 (x, x + 1 at z, z + 1) and z - 1, z + 2 (x, x + 1 at y, y + 1);
        // ey / ez entries as in ray_caster.cpp's sharedGradient (bit 1: side in y; bit 2: in z).
        const VI yMinus = hn::Sub(at, vE), yPlus = hn::Add(at, hn::Add(vE, vE));
        const VI zMinus = hn::Sub(at, vE2), zPlus = hn::Add(at, hn::Add(vE2, vE2));
        Rows<T>::pair(base, yMinus, ey[0], ey[1]);
        Rows<T>::pair(base, hn::Add(yMinus, vE2), ey[4], ey[5]);
        Rows<T>::pair(base, yPlus, ey[2], ey[3]);
        Rows<T>::pair(base, hn::Add(yPlus, vE2), ey[6], ey[7]);
        Rows<T>::pair(base, zMinus, ez[0], ez[1]);
        Rows<T>::pair(base, hn::Add(zMinus, vE), ez[2], ez[3]);
        Rows<T>::pair(base, zPlus, ez[4], ez[5]);
        Rows<T>::pair(base, hn::Add(zPlus, vE), ez[6], ez[7]);
        // ex[2r] is x - 1 and ex[2r + 1] is x + 2 of row r = (y, z) bits.
        const VF xm = lerp2(ex[0], ex[2], ex[4], ex[6], fy, fz), x0 = lerp2(v[0], v[2], v[4], v[6], fy, fz);
        const VF x1 = lerp2(v[1], v[3], v[5], v[7], fy, fz), x2 = lerp2(ex[1], ex[3], ex[5], ex[7], fy, fz);
        const VF gx = hn::Mul(half, hn::Sub(lerp(x1, x2, fx), lerp(xm, x0, fx)));
        const VF ym = lerp2(ey[0], ey[1], ey[4], ey[5], fx, fz), y0 = lerp2(v[0], v[1], v[4], v[5], fx, fz);
        const VF y1 = lerp2(v[2], v[3], v[6], v[7], fx, fz), y2 = lerp2(ey[2], ey[3], ey[6], ey[7], fx, fz);
        const VF gy = hn::Mul(half, hn::Sub(lerp(y1, y2, fy), lerp(ym, y0, fy)));
        const VF zm = lerp2(ez[0], ez[1], ez[2], ez[3], fx, fy), z0 = lerp2(v[0], v[1], v[2], v[3], fx, fy);
        const VF z1 = lerp2(v[4], v[5], v[6], v[7], fx, fy), z2 = lerp2(ez[4], ez[5], ez[6], ez[7], fx, fy);
        const VF gz = hn::Mul(half, hn::Sub(lerp(z1, z2, fz), lerp(zm, z0, fz)));
        shadeLanes(b, gx, gy, gz, c);
      }
      hn::Store(c[0], df, b.red + start);
      hn::Store(c[1], df, b.green + start);
      hn::Store(c[2], df, b.blue + start);
    }
  }
}

/// What a block with special voxels holds around one sample, for checkedValue.
struct SpecialVoxels {
  const void* base;
  VI vE, vE2;
  VF edgeF, edgeSquaredF;
  VF infHigh, infLow, missing;
  bool hasMissing;
};

/// A block with special voxels at p (ray_caster.cpp's interpolateChecked, lane by lane): a
/// corner is missing where it is NaN or equals the field's missing value; infinities count as
/// the TF's end values. Where all eight corners are valid the value is the nested lerps, as in a
/// plain block; elsewhere the valid corners' weighted mean and the valid weight (at most 1).
/// Either is clamped to the valid corners' range. `has`: the lanes with a valid corner of
/// weight > 0 (elsewhere value and weight are 0). p's lower corner must lie in the block.
template <typename T> HWY_INLINE void checkedValue(const SpecialVoxels& k, VF px, VF py, VF pz, VF& value, VF& weight, MF& has) {
  const DF df;
  const VF one = hn::Set(df, 1.0f), zero = hn::Zero(df);
  const VF infinity = hn::Set(df, std::numeric_limits<float>::infinity());
  const VF bx = hn::Floor(px), by = hn::Floor(py), bz = hn::Floor(pz);
  const VF fx = hn::Sub(px, bx), fy = hn::Sub(py, by), fz = hn::Sub(pz, bz);
  const VI at = cornerIndex(bx, by, bz, k.edgeF, k.edgeSquaredF);
  VF v[8];
  const VI rows[4] = {at, hn::Add(at, k.vE), hn::Add(at, k.vE2), hn::Add(hn::Add(at, k.vE), k.vE2)};
  for (int r = 0; r < 4; ++r) Rows<T>::pair(k.base, rows[r], v[2 * r], v[2 * r + 1]);
  // Validity, infinities, the valid range; missing corners set to 0 so that no NaN reaches the
  // sums (their weight is left out below).
  MF valid[8];
  MF allValid = hn::Eq(zero, zero);
  VF low = infinity, high = hn::Neg(infinity);
  for (int c = 0; c < 8; ++c) {
    MF ok = hn::Not(hn::IsNaN(v[c]));
    if (k.hasMissing) ok = hn::And(ok, hn::Ne(v[c], k.missing));
    if constexpr (std::is_floating_point_v<T>) {
      v[c] = hn::IfThenElse(hn::Eq(v[c], infinity), k.infHigh, v[c]);
      v[c] = hn::IfThenElse(hn::Eq(v[c], hn::Neg(infinity)), k.infLow, v[c]);
    }
    v[c] = hn::IfThenElseZero(ok, v[c]);
    low = hn::IfThenElse(ok, hn::Min(low, v[c]), low);
    high = hn::IfThenElse(ok, hn::Max(high, v[c]), high);
    allValid = hn::And(allValid, ok);
    valid[c] = ok;
  }
  const VF nested = lerp(lerp(lerp(v[0], v[1], fx), lerp(v[2], v[3], fx), fy),
                         lerp(lerp(v[4], v[5], fx), lerp(v[6], v[7], fx), fy), fz);
  // The scalar path's weights, in its order: (x y) z per corner, summed from corner 0 to 7.
  const VF gx[2] = {hn::Sub(one, fx), fx}, gy[2] = {hn::Sub(one, fy), fy}, gz[2] = {hn::Sub(one, fz), fz};
  VF sum = zero, total = zero;
  for (int c = 0; c < 8; ++c) {
    const VF w = hn::IfThenElseZero(valid[c], hn::Mul(hn::Mul(gx[c & 1], gy[(c >> 1) & 1]), gz[c >> 2]));
    sum = hn::Add(sum, hn::Mul(w, v[c]));
    total = hn::Add(total, w);
  }
  has = hn::Or(allValid, hn::Gt(total, zero));
  value = hn::IfThenElse(allValid, nested, hn::Div(sum, hn::IfThenElse(has, total, one)));
  weight = hn::IfThenElseZero(has, hn::IfThenElse(allValid, one, hn::Min(total, one)));
  value = hn::IfThenElseZero(has, hn::Min(hn::Max(value, low), high));
}

/// A block with special voxels: checkedValue at each sample, the segment length for the opacity
/// correction W h with W the valid weight; a lane without a valid corner adds nothing (alpha 0).
/// Shaded colours take central differences of checkedValue at p +- 1 per axis, one-sided where
/// one side has no valid corner (the reference's worldNormal, ray_caster.cpp's checkedGradient).
template <typename T> HWY_INLINE void sampleSpecialTyped(SampleBatch& b) {
  const DF df;
  const int lanes = static_cast<int>(hn::Lanes(df));
  const VoxelBlock& block = *b.block;
  const auto edge = static_cast<std::int32_t>(block.edge);
  const DenseTransferFunction& tf = *b.tf;
  const DI di;
  const SpecialVoxels voxels{block.data(),
                             hn::Set(di, edge),
                             hn::Set(di, edge * edge),
                             hn::Set(df, float(edge)),
                             hn::Set(df, float(edge * edge)),
                             hn::Set(df, tf.infHigh()),
                             hn::Set(df, tf.infLow()), hn::Set(df, b.missing), b.hasMissing};
  const VF lowestF = hn::Set(df, 1.0f);
  const VF highestF = hn::Set(df, belowEdge(edge));
  Lookup opacity, colour;
  makeLookup(tf.opacity(), 1, opacity);
  makeLookup(tf.colours(), 3, colour);
  const VF length = hn::Set(df, b.length), inverseDtRef = hn::Set(df, tf.inverseDtRef());
  const VF one = hn::Set(df, 1.0f), zero = hn::Zero(df), half = hn::Set(df, 0.5f);
  const glm::vec3 first(b.first), stride(b.stride);
  const VF iota = hn::Iota(df, 0.0f);

  for (int start = 0; start < b.count; start += lanes) {
    const VF k = hn::Add(iota, hn::Set(df, float(start)));
    const VF px = clampedPosition(k, stride.x, first.x, lowestF, highestF);
    const VF py = clampedPosition(k, stride.y, first.y, lowestF, highestF);
    const VF pz = clampedPosition(k, stride.z, first.z, lowestF, highestF);
    VF value, weight;
    MF has;
    checkedValue<T>(voxels, px, py, pz, value, weight, has);
    const Segments os = findSegments(opacity, value);
    const VF alphaTf = hn::IfThenElseZero(has, segmentValue(opacity, os, value, 0));
    if (hn::AllTrue(df, hn::Le(alphaTf, zero))) {
      hn::Store(zero, df, b.alpha + start);
      continue;
    }
    const VF ratio = hn::Mul(hn::Mul(weight, length), inverseDtRef);
    VF a = hn::Neg(hn::Expm1(df, hn::Mul(hn::Log1p(df, hn::Neg(alphaTf)), ratio)));
    a = hn::Min(hn::Max(a, zero), one);
    a = hn::IfThenElse(hn::Ge(alphaTf, one), one, a);
    a = hn::IfThenZeroElse(hn::Le(alphaTf, zero), a);
    hn::Store(a, df, b.alpha + start);
    if (!b.colour) continue;
    const Segments cs = findSegments(colour, value);
    VF c[3] = {segmentValue(colour, cs, value, 0), segmentValue(colour, cs, value, 1), segmentValue(colour, cs, value, 2)};
    if (b.shading) {
      // p +- 1 keep their lower corners in the block: p is in [1, edge - 2) and the margin is 2.
      VF g[3];
      for (int axis = 0; axis < 3; ++axis) {
        VF plus[3] = {px, py, pz}, minus[3] = {px, py, pz};
        plus[axis] = hn::Add(plus[axis], one);
        minus[axis] = hn::Sub(minus[axis], one);
        VF vp, wp, vm, wm;
        MF hp, hm;
        checkedValue<T>(voxels, plus[0], plus[1], plus[2], vp, wp, hp);
        checkedValue<T>(voxels, minus[0], minus[1], minus[2], vm, wm, hm);
        const VF both = hn::Mul(half, hn::Sub(vp, vm));
        VF gradient = hn::IfThenElseZero(hm, hn::Sub(value, vm));
        gradient = hn::IfThenElse(hp, hn::Sub(vp, value), gradient);
        g[axis] = hn::IfThenElse(hn::And(hp, hm), both, gradient);
      }
      shadeLanes(b, g[0], g[1], g[2], c);
    }
    hn::Store(c[0], df, b.red + start);
    hn::Store(c[1], df, b.green + start);
    hn::Store(c[2], df, b.blue + start);
  }
}

template <typename T> HWY_INLINE void sampleAny(SampleBatch& b) {
  if (b.block->special) sampleSpecialTyped<T>(b);
  else sampleTyped<T>(b);
}

void SampleBatchImpl(SampleBatch& batch) {
  switch (batch.block->type) {
  case ScalarType::UInt8: sampleAny<std::uint8_t>(batch); break;
  case ScalarType::UInt16: sampleAny<std::uint16_t>(batch); break;
  case ScalarType::Int16: sampleAny<std::int16_t>(batch); break;
  case ScalarType::Float32: sampleAny<float>(batch); break;
  }
}

const char* TargetNameImpl() { return hwy::TargetName(HWY_TARGET); }
int LanesImpl() { return static_cast<int>(hn::Lanes(DF())); }

} // namespace apbr::renderer::cpu::HWY_NAMESPACE
HWY_AFTER_NAMESPACE();
#pragma GCC diagnostic pop

#if HWY_ONCE
namespace apbr::renderer::cpu {

HWY_EXPORT(SampleBatchImpl);
HWY_EXPORT(TargetNameImpl);
HWY_EXPORT(LanesImpl);

void sampleBatch(SampleBatch& batch) { HWY_DYNAMIC_DISPATCH(SampleBatchImpl)(batch); }
const char* simdTargetName() { return HWY_DYNAMIC_DISPATCH(TargetNameImpl)(); }
int sampleBatchLanes() { return HWY_DYNAMIC_DISPATCH(LanesImpl)(); }

} // namespace apbr::renderer::cpu
#endif
