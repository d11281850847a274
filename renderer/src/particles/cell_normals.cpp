// cellParticles and cellSamples (cell_normals.hpp), compiled once per instruction set by
// Highway's foreach_target and chosen at run time (HWY_DYNAMIC_DISPATCH). Built without fused
// multiply-adds (CMake), so each lane computes what the scalar worldNormalAt, packing and
// interpolateAt compute.
#undef HWY_TARGET_INCLUDE
#define HWY_TARGET_INCLUDE "particles/cell_normals.cpp"
#ifndef HWY_DISABLED_TARGETS
#define HWY_DISABLED_TARGETS (HWY_SSSE3 | HWY_AVX3_DL)
#endif
#include "particles/cell_normals.hpp"

#include <algorithm>
#include <cmath>
#include <hwy/foreach_target.h> // must come before highway.h
#include <hwy/highway.h>
#include <limits>

HWY_BEFORE_NAMESPACE();
namespace apbr::renderer::particles::HWY_NAMESPACE {
namespace hn = hwy::HWY_NAMESPACE;

using DF = hn::ScalableTag<float>;
using DI = hn::RebindToSigned<DF>;
using VF = hn::Vec<DF>;
using VI = hn::Vec<DI>;

struct Axis {
  VI lo, hi; // voxel indices relative to the padded brick's origin
  VF fraction;
};

/// cellStencil along one axis: q clamped to [0, last] (NaN to 0), floor, the upper neighbour
/// clamped, the fraction 0 where both are the same voxel.
HWY_INLINE Axis stencil(VF p, float last, std::int64_t origin) {
  const DF df;
  const DI di;
  const VF lastV = hn::Set(df, last);
  const VF q = hn::IfThenElse(hn::Gt(p, hn::Zero(df)), hn::Min(p, lastV), hn::Zero(df));
  const VF lo = hn::Min(hn::Floor(q), lastV);
  const VF hi = hn::Min(hn::Add(lo, hn::Set(df, 1.0f)), lastV);
  Axis a;
  a.fraction = hn::IfThenZeroElse(hn::Eq(hi, lo), hn::Sub(q, lo));
  const VI o = hn::Set(di, static_cast<std::int32_t>(origin));
  a.lo = hn::Sub(hn::ConvertTo(di, lo), o);
  a.hi = hn::Sub(hn::ConvertTo(di, hi), o);
  return a;
}

HWY_INLINE VF lerp(VF a, VF b, VF f) { return hn::Add(a, hn::Mul(f, hn::Sub(b, a))); }

/// The corners (row + lo, row + hi) of every lane. On AVX2 and AVX-512 as one 64-bit gather of
/// the adjacent pair (row + lo, row + lo + 1) per half of the lanes: half the loads of two 32-bit
/// gathers, which were most of the six interpolations of a normal. Where hi is lo (the point
/// clamped to the grid's last voxel) the second corner is the first, as the scalar code reads it;
/// the pair's second float is then read but not used (NormalBatch: one float of room past the
/// brick).
HWY_INLINE void gatherCorners(const float* v, VI row, const Axis& ax, VF& first, VF& second) {
  const DF df;
#if HWY_TARGET == HWY_AVX3 || HWY_TARGET == HWY_AVX2
  const hn::Repartition<std::int64_t, DF> d64;
  const hn::Half<DI> dh;
  const VI bytes = hn::ShiftLeft<2>(hn::Add(row, ax.lo));
  const auto* base = reinterpret_cast<const std::int64_t*>(v);
  const VF lower = hn::BitCast(df, hn::GatherOffset(d64, base, hn::PromoteTo(d64, hn::LowerHalf(dh, bytes))));
  const VF upper = hn::BitCast(df, hn::GatherOffset(d64, base, hn::PromoteTo(d64, hn::UpperHalf(dh, bytes))));
  first = hn::ConcatEven(df, upper, lower);
  second = hn::IfThenElse(hn::RebindMask(df, hn::Eq(ax.hi, ax.lo)), first, hn::ConcatOdd(df, upper, lower));
#else
  first = hn::GatherIndex(df, v, hn::Add(row, ax.lo));
  second = hn::GatherIndex(df, v, hn::Add(row, ax.hi));
#endif
}

/// interpolateAt's all-valid branch: trilinear in the order of the scalar code, clamped to the
/// corners' range.
HWY_INLINE VF interpolate(const NormalBatch& b, VF x, VF y, VF z) {
  const DI di;
  const Axis ax = stencil(x, static_cast<float>(b.dims[0] - 1), b.origin[0]);
  const Axis ay = stencil(y, static_cast<float>(b.dims[1] - 1), b.origin[1]);
  const Axis az = stencil(z, static_cast<float>(b.dims[2] - 1), b.origin[2]);
  const VI edge = hn::Set(di, static_cast<std::int32_t>(b.edge));
  auto row = [&](VI yi, VI zi) { return hn::Mul(hn::Add(hn::Mul(zi, edge), yi), edge); };
  const VI r00 = row(ay.lo, az.lo), r10 = row(ay.hi, az.lo), r01 = row(ay.lo, az.hi), r11 = row(ay.hi, az.hi);
  VF v0, v1, v2, v3, v4, v5, v6, v7;
  gatherCorners(b.voxels, r00, ax, v0, v1);
  gatherCorners(b.voxels, r10, ax, v2, v3);
  gatherCorners(b.voxels, r01, ax, v4, v5);
  gatherCorners(b.voxels, r11, ax, v6, v7);
  const VF lo = hn::Min(hn::Min(hn::Min(v0, v1), hn::Min(v2, v3)), hn::Min(hn::Min(v4, v5), hn::Min(v6, v7)));
  const VF hi = hn::Max(hn::Max(hn::Max(v0, v1), hn::Max(v2, v3)), hn::Max(hn::Max(v4, v5), hn::Max(v6, v7)));
  const VF c00 = lerp(v0, v1, ax.fraction), c10 = lerp(v2, v3, ax.fraction);
  const VF c01 = lerp(v4, v5, ax.fraction), c11 = lerp(v6, v7, ax.fraction);
  const VF value = lerp(lerp(c00, c10, ay.fraction), lerp(c01, c11, ay.fraction), az.fraction);
  // std::clamp(value, lo, hi)
  return hn::IfThenElse(hn::Lt(value, lo), lo, hn::IfThenElse(hn::Lt(hi, value), hi, value));
}

/// Points i .. i + lanes of the interleaved (x, y, z) array of `count` into three vectors; past
/// the last point the lanes repeat it, so their gathers stay inside the brick.
void loadPoints(const DF df, const float* points, std::size_t i, std::size_t count, VF& x, VF& y, VF& z) {
  const std::size_t lanes = hn::Lanes(df);
  if (i + lanes <= count) {
    hn::LoadInterleaved3(df, points + 3 * i, x, y, z);
    return;
  }
  HWY_ALIGN float px[hn::MaxLanes(df)], py[hn::MaxLanes(df)], pz[hn::MaxLanes(df)];
  for (std::size_t k = 0; k < lanes; ++k) {
    const std::size_t at = 3 * (i + std::min(k, count - i - 1));
    px[k] = points[at];
    py[k] = points[at + 1];
    pz[k] = points[at + 2];
  }
  x = hn::Load(df, px);
  y = hn::Load(df, py);
  z = hn::Load(df, pz);
}

/// worldNormalAt at the lanes' points: the unit world gradient (nx, ny, nz), valid where `good`.
HWY_INLINE hn::Mask<DF> normalAt(const NormalBatch& b, VF x, VF y, VF z, VF& nx, VF& ny, VF& nz) {
  const DF df;
  const VF one = hn::Set(df, 1.0f), half = hn::Set(df, 0.5f);
  const float* m = b.gradientToWorld;
  const VF gx = hn::Mul(half, hn::Sub(interpolate(b, hn::Add(x, one), y, z), interpolate(b, hn::Sub(x, one), y, z)));
  const VF gy = hn::Mul(half, hn::Sub(interpolate(b, x, hn::Add(y, one), z), interpolate(b, x, hn::Sub(y, one), z)));
  const VF gz = hn::Mul(half, hn::Sub(interpolate(b, x, y, hn::Add(z, one)), interpolate(b, x, y, hn::Sub(z, one))));
  // glm's mat3 * vec3: (m0 gx + m1 gy) + m2 gz per row.
  auto row = [&](int r) {
    return hn::Add(hn::Add(hn::Mul(hn::Set(df, m[r]), gx), hn::Mul(hn::Set(df, m[3 + r]), gy)),
                   hn::Mul(hn::Set(df, m[6 + r]), gz));
  };
  const VF wx = row(0), wy = row(1), wz = row(2);
  const VF length = hn::Sqrt(hn::Add(hn::Add(hn::Mul(wx, wx), hn::Mul(wy, wy)), hn::Mul(wz, wz)));
  nx = hn::Div(wx, length);
  ny = hn::Div(wy, length);
  nz = hn::Div(wz, length);
  return hn::And(hn::Gt(length, hn::Zero(df)), hn::Lt(length, hn::Set(df, std::numeric_limits<float>::infinity())));
}

/// snorm8 of encodeOctahedral (particle_generator.cpp): floor(clamp(v, -1, 1) 127 + 0.5), as a byte.
HWY_INLINE VI snorm8(VF v) {
  const DF df;
  const DI di;
  const VF clamped = hn::Min(hn::Max(v, hn::Set(df, -1.0f)), hn::Set(df, 1.0f));
  return hn::And(hn::ConvertTo(di, hn::Floor(hn::Add(hn::Mul(clamped, hn::Set(df, 127.0f)), hn::Set(df, 0.5f)))),
                 hn::Set(di, 0xff));
}

void CellParticlesImpl(const NormalBatch& b, const ParticlePacking& pack, const float* points, const float* values,
                       std::size_t count, float* out) {
  const DF df;
  const DI di;
  const std::size_t lanes = hn::Lanes(df);
  const VF zero = hn::Zero(df), one = hn::Set(df, 1.0f), minusOne = hn::Set(df, -1.0f);
  const float* m = pack.worldFromIndex;
  HWY_ALIGN float value[hn::MaxLanes(df)], particles[4 * hn::MaxLanes(df)];
  for (std::size_t i = 0; i < count; i += lanes) {
    const std::size_t n = std::min(lanes, count - i);
    VF x, y, z, nx, ny, nz;
    loadPoints(df, points, i, count, x, y, z);
    const auto good = normalAt(b, x, y, z, nx, ny, nz);
    // encodeOctahedral, lane by lane the scalar's operations.
    const VF s = hn::Add(hn::Add(hn::Abs(nx), hn::Abs(ny)), hn::Abs(nz));
    VF px = hn::Div(nx, s), py = hn::Div(ny, s);
    const VF ox = hn::Mul(hn::Sub(one, hn::Abs(py)), hn::IfThenElse(hn::Ge(px, zero), one, minusOne));
    const VF oy = hn::Mul(hn::Sub(one, hn::Abs(px)), hn::IfThenElse(hn::Ge(py, zero), one, minusOne));
    const auto lower = hn::Lt(nz, zero);
    px = hn::IfThenElse(lower, ox, px);
    py = hn::IfThenElse(lower, oy, py);
    const VI normal = hn::IfThenElse(hn::RebindMask(di, good), hn::Or(snorm8(px), hn::ShiftLeft<8>(snorm8(py))),
                                     hn::Set(di, static_cast<std::int32_t>(kNoNormalCode)));
    // ScalarQuantisation::encode: floor((v - low) scale + 0.5), 0 below (and for NaN), 65535 above.
    VF v;
    if (n == lanes) {
      v = hn::LoadU(df, values + i);
    } else {
      for (std::size_t k = 0; k < lanes; ++k) value[k] = values[i + std::min(k, n - 1)];
      v = hn::Load(df, value);
    }
    const VF q =
        hn::Floor(hn::Add(hn::Mul(hn::Sub(v, hn::Set(df, pack.low)), hn::Set(df, pack.scale)), hn::Set(df, 0.5f)));
    const VI code = hn::IfThenElseZero(
        hn::RebindMask(di, hn::Gt(q, zero)),
        hn::IfThenElse(hn::RebindMask(di, hn::Lt(q, hn::Set(df, 65535.0f))), hn::ConvertTo(di, q), hn::Set(di, 65535)));
    const VI attributes = hn::Or(hn::And(code, hn::Set(di, 0xffff)), hn::ShiftLeft<16>(normal));
    // glm's mat4 * vec4(p, 1): (m0 x + m1 y) + (m2 z + m3) per row.
    auto row = [&](int r) {
      return hn::Add(hn::Add(hn::Mul(hn::Set(df, m[r]), x), hn::Mul(hn::Set(df, m[4 + r]), y)),
                     hn::Add(hn::Mul(hn::Set(df, m[8 + r]), z), hn::Set(df, m[12 + r])));
    };
    if (n == lanes) {
      hn::StoreInterleaved4(row(0), row(1), row(2), hn::BitCast(df, attributes), df, out + 4 * i);
    } else {
      hn::StoreInterleaved4(row(0), row(1), row(2), hn::BitCast(df, attributes), df, particles);
      std::copy(particles, particles + 4 * n, out + 4 * i);
    }
  }
}

void CellSamplesImpl(const NormalBatch& b, const float* points, std::size_t count, float* values) {
  const DF df;
  const std::size_t lanes = hn::Lanes(df);
  HWY_ALIGN float out[hn::MaxLanes(df)];
  std::size_t i = 0;
  for (; i + lanes <= count; i += lanes) {
    VF x, y, z;
    hn::LoadInterleaved3(df, points + 3 * i, x, y, z);
    hn::StoreU(interpolate(b, x, y, z), df, values + i);
  }
  if (i == count) return;
  VF x, y, z;
  loadPoints(df, points, i, count, x, y, z);
  hn::Store(interpolate(b, x, y, z), df, out);
  for (std::size_t k = 0; k < count - i; ++k) values[i + k] = out[k];
}

} // namespace apbr::renderer::particles::HWY_NAMESPACE
HWY_AFTER_NAMESPACE();

#if HWY_ONCE
namespace apbr::renderer::particles {
HWY_EXPORT(CellSamplesImpl);
HWY_EXPORT(CellParticlesImpl);

void cellParticles(const NormalBatch& batch, const ParticlePacking& pack, const float* points, const float* values,
                   std::size_t count, float* out) {
  HWY_DYNAMIC_DISPATCH(CellParticlesImpl)(batch, pack, points, values, count, out);
}

void cellSamples(const NormalBatch& batch, const float* points, std::size_t count, float* values) {
  HWY_DYNAMIC_DISPATCH(CellSamplesImpl)(batch, points, count, values);
}

} // namespace apbr::renderer::particles
#endif
