// cellRanges (cell_ranges.hpp), compiled once per instruction set by Highway's foreach_target and
// chosen at run time (HWY_DYNAMIC_DISPATCH), as the CPU back end's sample kernel.
#undef HWY_TARGET_INCLUDE
#define HWY_TARGET_INCLUDE "particles/cell_ranges.cpp"
#ifndef HWY_DISABLED_TARGETS
#define HWY_DISABLED_TARGETS (HWY_SSSE3 | HWY_AVX3_DL)
#endif
#include "particles/cell_ranges.hpp"

#include "particles/generation_plan.hpp"

#include <algorithm>
#include <cmath>
#include <hwy/foreach_target.h> // must come before highway.h
#include <hwy/highway.h>
#include <limits>

HWY_BEFORE_NAMESPACE();
namespace apbr::renderer::particles::HWY_NAMESPACE {
namespace hn = hwy::HWY_NAMESPACE;

/// out[i] = op(a[i], b[i], c[i]) for i < n, vectors first, the tail one element at a time.
template <bool kMin>
HWY_INLINE void combine3(const float* a, const float* b, const float* c, float* out,
                         std::size_t n) { // out may be a (pass y runs in place)
  const hn::ScalableTag<float> d;
  const std::size_t lanes = hn::Lanes(d);
  std::size_t i = 0;
  for (; i + lanes <= n; i += lanes) {
    const auto va = hn::LoadU(d, a + i), vb = hn::LoadU(d, b + i), vc = hn::LoadU(d, c + i);
    hn::StoreU(kMin ? hn::Min(hn::Min(va, vb), vc) : hn::Max(hn::Max(va, vb), vc), d, out + i);
  }
  for (; i < n; ++i) out[i] = kMin ? std::min(std::min(a[i], b[i]), c[i]) : std::max(std::max(a[i], b[i]), c[i]);
}

/// A padded row with NaN as +inf (for minima) and -inf (for maxima).
HWY_INLINE void splitNaN(const float* HWY_RESTRICT row, float* HWY_RESTRICT forMin, float* HWY_RESTRICT forMax,
                         std::size_t n) {
  const hn::ScalableTag<float> d;
  const std::size_t lanes = hn::Lanes(d);
  const auto inf = hn::Set(d, std::numeric_limits<float>::infinity());
  const auto negInf = hn::Neg(inf);
  std::size_t i = 0;
  for (; i + lanes <= n; i += lanes) {
    const auto v = hn::LoadU(d, row + i);
    const auto nan = hn::IsNaN(v);
    hn::StoreU(hn::IfThenElse(nan, inf, v), d, forMin + i);
    hn::StoreU(hn::IfThenElse(nan, negInf, v), d, forMax + i);
  }
  for (; i < n; ++i) {
    const bool nan = std::isnan(row[i]);
    forMin[i] = nan ? std::numeric_limits<float>::infinity() : row[i];
    forMax[i] = nan ? -std::numeric_limits<float>::infinity() : row[i];
  }
}

void CellRangesImpl(const float* padded, int edge, const int size[3], CellRangeScratch& s, float* lo, float* hi) {
  const auto sx = static_cast<std::size_t>(size[0]), sy = static_cast<std::size_t>(size[1]),
             sz = static_cast<std::size_t>(size[2]);
  const auto e = static_cast<std::size_t>(edge);
  const std::size_t ey = sy + 2, ez = sz + 2; // the rows and planes the cells' y and z windows read
  // Pass x: per padded row (y, z in the windows) the 3-voxel range of each cell's x.
  s.lo.resize(ez * ey * sx);
  s.hi.resize(s.lo.size());
  s.rowLo.resize(e);
  s.rowHi.resize(e);
  constexpr std::size_t first = kPadding - 1; // the window of cell 0 starts at padded element 1
  for (std::size_t z = 0; z < ez; ++z)
    for (std::size_t y = 0; y < ey; ++y) {
      const float* row = padded + ((z + first) * e + (y + first)) * e;
      splitNaN(row, s.rowLo.data(), s.rowHi.data(), e);
      const std::size_t at = (z * ey + y) * sx;
      combine3<true>(s.rowLo.data() + first, s.rowLo.data() + first + 1, s.rowLo.data() + first + 2, s.lo.data() + at,
                     sx);
      combine3<false>(s.rowHi.data() + first, s.rowHi.data() + first + 1, s.rowHi.data() + first + 2, s.hi.data() + at,
                      sx);
    }
  // Pass y in place (row y takes rows y .. y + 2 of its plane: it reads only rows at or after itself).
  for (std::size_t z = 0; z < ez; ++z)
    for (std::size_t y = 0; y < sy; ++y) {
      float* l = s.lo.data() + (z * ey + y) * sx;
      float* h = s.hi.data() + (z * ey + y) * sx;
      combine3<true>(l, l + sx, l + 2 * sx, l, sx);
      combine3<false>(h, h + sx, h + 2 * sx, h, sx);
    }
  // Pass z into the output.
  for (std::size_t z = 0; z < sz; ++z)
    for (std::size_t y = 0; y < sy; ++y) {
      const float* l = s.lo.data() + (z * ey + y) * sx;
      const float* h = s.hi.data() + (z * ey + y) * sx;
      const std::size_t plane = ey * sx, at = (z * sy + y) * sx;
      combine3<true>(l, l + plane, l + 2 * plane, lo + at, sx);
      combine3<false>(h, h + plane, h + 2 * plane, hi + at, sx);
    }
}

const char* TargetNameImpl() { return hwy::TargetName(HWY_TARGET); }

} // namespace apbr::renderer::particles::HWY_NAMESPACE
HWY_AFTER_NAMESPACE();

#if HWY_ONCE
namespace apbr::renderer::particles {
HWY_EXPORT(CellRangesImpl);
HWY_EXPORT(TargetNameImpl);

void cellRanges(const float* padded, int edge, const int size[3], CellRangeScratch& scratch, float* lo, float* hi) {
  HWY_DYNAMIC_DISPATCH(CellRangesImpl)(padded, edge, size, scratch, lo, hi);
}
const char* cellRangesTarget() { return HWY_DYNAMIC_DISPATCH(TargetNameImpl)(); }
} // namespace apbr::renderer::particles
#endif
