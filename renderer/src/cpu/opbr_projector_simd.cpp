// splatSubPixel (opbr_projector_simd.hpp), compiled once per instruction set by Highway's
// foreach_target and chosen at run time (HWY_DYNAMIC_DISPATCH), and splatLarge likewise. The
// float operations are the scalar splat's, in its order (no fused multiply-adds), so both give
// the same fragments.
#undef HWY_TARGET_INCLUDE
#define HWY_TARGET_INCLUDE "cpu/opbr_projector_simd.cpp"
#ifndef HWY_DISABLED_TARGETS
#define HWY_DISABLED_TARGETS (HWY_SSSE3 | HWY_AVX3_DL)
#endif
#include "cpu/opbr_projector_simd.hpp"

#include "core/random.hpp"

#include <cstring>
#include <hwy/foreach_target.h> // must come before highway.h
#include <hwy/highway.h>

HWY_BEFORE_NAMESPACE();
namespace apbr::renderer::cpu::HWY_NAMESPACE {
namespace hn = hwy::HWY_NAMESPACE;

using DF = hn::ScalableTag<float>;
using DU = hn::RebindToUnsigned<DF>;
using DI = hn::RebindToSigned<DF>;
using VF = hn::Vec<DF>;
using VU = hn::Vec<DU>;

/// pcgHash (core/random.hpp) per lane.
HWY_INLINE VU pcg(VU v) {
  const DU du;
  const VU state = hn::Add(hn::Mul(v, hn::Set(du, 747796405u)), hn::Set(du, 2891336453u));
  const VU shift = hn::Add(hn::ShiftRight<28>(state), hn::Set(du, 4u));
  const VU word = hn::Mul(hn::Xor(hn::Shr(state, shift), state), hn::Set(du, 277803737u));
  return hn::Xor(hn::ShiftRight<22>(word), word);
}

std::size_t SplatSubPixelImpl(const SplatCamera& c, const Particle* particles, std::uint32_t begin, std::uint32_t end,
                              const FragmentColumns& out, std::uint32_t* large, std::size_t& largeCount) {
  const DF df;
  const DU du;
  const DI di;
  const std::size_t lanes = hn::Lanes(df);
  const float* m = c.clipFromWorld;
  auto row = [&](int r, VF x, VF y, VF z) {
    // glm's mat4 * vec4 with w = 1: (m0 x + m1 y) + (m2 z + m3 * 1).
    const VF a = hn::Add(hn::Mul(hn::Set(df, m[r]), x), hn::Mul(hn::Set(df, m[4 + r]), y));
    const VF b = hn::Add(hn::Mul(hn::Set(df, m[8 + r]), z), hn::Set(df, m[12 + r]));
    return hn::Add(a, b);
  };
  const VF zero = hn::Zero(df), one = hn::Set(df, 1.0f), half = hn::Set(df, 0.5f);
  const VF pi = hn::Set(df, 3.14159265358979323846f);
  const VF width = hn::Set(df, static_cast<float>(c.width)), height = hn::Set(df, static_cast<float>(c.height));
  const VU widthU = hn::Set(du, static_cast<std::uint32_t>(c.width)),
           tilesX = hn::Set(du, static_cast<std::uint32_t>(c.tilesX));
  const VU hashZero = hn::Set(du, pcgHash(0u));
  const VU ensemble = hn::Set(du, c.ensemble), seed = hn::Set(du, c.seed), tag = hn::Set(du, 0x6f706272u);
  const VU laneIndex = hn::Iota(du, 0);
  std::size_t written = 0;
  largeCount = 0;
  for (std::uint32_t i = begin; i < end; i += static_cast<std::uint32_t>(lanes)) {
    VF x, y, z, attributes;
    hn::LoadInterleaved4(df, reinterpret_cast<const float*>(particles + i), x, y, z, attributes);
    (void)attributes;
    auto live = hn::And(hn::And(hn::Not(hn::IsNaN(x)), hn::Not(hn::IsNaN(y))), hn::Not(hn::IsNaN(z)));
    const VF cx = row(0, x, y, z), cy = row(1, x, y, z), cz = row(2, x, y, z), cw = row(3, x, y, z);
    live = hn::And(live, hn::Gt(cw, zero));
    live = hn::AndNot(hn::Lt(cz, hn::Neg(cw)), live);
    live = hn::AndNot(hn::Gt(cz, cw), live);
    VF t, area;
    if (c.perspective) {
      const VF tx = hn::Sub(x, hn::Set(df, c.eye[0])), ty = hn::Sub(y, hn::Set(df, c.eye[1])),
               tz = hn::Sub(z, hn::Set(df, c.eye[2]));
      const VF s = hn::Sqrt(hn::Add(hn::Add(hn::Mul(tx, tx), hn::Mul(ty, ty)), hn::Mul(tz, tz)));
      const VF cosTheta = hn::Add(hn::Add(hn::Mul(hn::Div(tx, s), hn::Set(df, c.forward[0])),
                                          hn::Mul(hn::Div(ty, s), hn::Set(df, c.forward[1]))),
                                  hn::Mul(hn::Div(tz, s), hn::Set(df, c.forward[2])));
      t = hn::Sub(s, hn::Div(hn::Set(df, c.nearPlane), cosTheta));
      const VF scale = hn::Div(hn::Set(df, c.radius * c.focal), hn::Mul(s, cosTheta));
      area = hn::Div(hn::Mul(hn::Mul(pi, scale), scale), cosTheta);
    } else {
      const VF dx = hn::Sub(x, hn::Set(df, c.eye[0])), dy = hn::Sub(y, hn::Set(df, c.eye[1])),
               dz = hn::Sub(z, hn::Set(df, c.eye[2]));
      t = hn::Sub(hn::Add(hn::Add(hn::Mul(dx, hn::Set(df, c.forward[0])), hn::Mul(dy, hn::Set(df, c.forward[1]))),
                          hn::Mul(dz, hn::Set(df, c.forward[2]))),
                  hn::Set(df, c.nearPlane));
      const float reach = c.radius * c.focal;
      area = hn::Set(df, 3.14159265358979323846f * reach * reach);
    }
    live = hn::And(live, hn::Ge(t, zero));
    const auto small = hn::Lt(area, one);
    const VU index = hn::Add(hn::Set(du, i), laneIndex);
    // Footprints of a pixel or more: the scalar splat draws them.
    largeCount += hn::CompressStore(index, hn::RebindMask(du, hn::AndNot(small, live)), du, large + largeCount);
    auto keep = hn::And(live, small);
    if (hn::AllFalse(df, keep)) continue;
    // Under a pixel: the pixel holding the centre, with probability equal to the area.
    const VU key = pcg(hn::Xor(tag, pcg(hn::Xor(seed, pcg(hn::Xor(ensemble, pcg(index)))))));
    const VF u = hn::Mul(hn::ConvertTo(df, hn::BitCast(di, hn::ShiftRight<8>(pcg(hn::Xor(key, hashZero))))),
                         hn::Set(df, 0x1.0p-24f));
    keep = hn::And(keep, hn::Lt(u, area));
    const VF sx = hn::Mul(hn::Add(hn::Mul(hn::Div(cx, cw), half), half), width);
    const VF sy = hn::Mul(hn::Add(hn::Mul(hn::Div(cy, cw), half), half), height);
    keep = hn::And(
        keep, hn::And(hn::And(hn::Ge(sx, zero), hn::Lt(sx, width)), hn::And(hn::Ge(sy, zero), hn::Lt(sy, height))));
    if (hn::AllFalse(df, keep)) continue;
    // In range: the conversion truncates, which is floor for x >= 0.
    const VU px = hn::BitCast(du, hn::ConvertTo(di, hn::IfThenElseZero(keep, sx)));
    const VU py = hn::BitCast(du, hn::ConvertTo(di, hn::IfThenElseZero(keep, sy)));
    const auto keepU = hn::RebindMask(du, keep);
    const VU tile = hn::Add(hn::Mul(hn::Shr(py, hn::Set(du, static_cast<std::uint32_t>(c.tileShift))), tilesX),
                            hn::Shr(px, hn::Set(du, static_cast<std::uint32_t>(c.tileShift))));
    hn::CompressStore(hn::BitCast(du, t), keepU, du, out.depthBits + written);
    hn::CompressStore(index, keepU, du, out.index + written);
    hn::CompressStore(hn::Add(hn::Mul(py, widthU), px), keepU, du, out.pixel + written);
    written += hn::CompressStore(tile, keepU, du, out.tile + written);
  }
  return written;
}

std::size_t SplatLargeImpl(const SplatCamera& c, const PixelRayColumns& rays, const LargeFootprint& f,
                           const FragmentColumns& out) {
  const DF df;
  const DU du;
  const std::size_t lanes = hn::Lanes(df);
  const VF px = hn::Set(df, f.position[0]), py = hn::Set(df, f.position[1]), pz = hn::Set(df, f.position[2]);
  const VF r = hn::Set(df, f.radius);
  const VU depthBits = hn::Set(du, f.depthBits), index = hn::Set(du, f.index);
  const VU laneIndex = hn::Iota(du, 0);
  const auto shift = static_cast<std::uint32_t>(c.tileShift);
  const VU tilesX = hn::Set(du, static_cast<std::uint32_t>(c.tilesX));
  std::size_t written = 0;
  [[maybe_unused]] const int w = f.x1 - f.x0 + 1;
  // v = p - origin; glm::cross(v, d); glm::length: sqrt((x x + y y) + z z); at most r.
  auto within = [&](VF ox, VF oy, VF oz, VF dx, VF dy, VF dz) {
    const VF vx = hn::Sub(px, ox), vy = hn::Sub(py, oy), vz = hn::Sub(pz, oz);
    const VF cx = hn::Sub(hn::Mul(vy, dz), hn::Mul(dy, vz));
    const VF cy = hn::Sub(hn::Mul(vz, dx), hn::Mul(dz, vx));
    const VF cz = hn::Sub(hn::Mul(vx, dy), hn::Mul(dx, vy));
    return hn::Le(hn::Sqrt(hn::Add(hn::Add(hn::Mul(cx, cx), hn::Mul(cy, cy)), hn::Mul(cz, cz))), r);
  };
#if HWY_TARGET != HWY_SCALAR && HWY_TARGET != HWY_EMU128 // no Combine there
  if (2 * static_cast<std::size_t>(w) <= lanes && lanes >= 8) {
    // Narrow rectangles (footprints of a few pixels, the common case just over a pixel): two
    // rows a step, each in a half of the lanes (row y in the lower half, y + 1 in the upper),
    // loaded as two contiguous halves; fragments still come row-major.
    const hn::Half<DF> dh;
    const std::size_t half = lanes / 2;
    const VU column = hn::Add(hn::Set(du, static_cast<std::uint32_t>(f.x0)),
                              hn::And(laneIndex, hn::Set(du, static_cast<std::uint32_t>(half - 1))));
    const DI di;
    const hn::Vec<DI> laneSigned = hn::BitCast(di, laneIndex);
    const auto inColumns = hn::RebindMask(
        du, hn::Lt(hn::And(laneSigned, hn::Set(di, static_cast<std::int32_t>(half - 1))), hn::Set(di, w)));
    const auto upper = hn::RebindMask(du, hn::Gt(laneSigned, hn::Set(di, static_cast<std::int32_t>(half - 1))));
    const VU tileColumn = hn::Shr(column, hn::Set(du, shift));
    for (int y = f.y0; y <= f.y1; y += 2) {
      const bool second = y + 1 <= f.y1;
      const std::size_t at0 = static_cast<std::size_t>(y) * static_cast<std::size_t>(c.width) + static_cast<std::size_t>(f.x0);
      // Without a second row the upper half reads the first again (masked off below).
      const std::size_t at1 = second ? at0 + static_cast<std::size_t>(c.width) : at0;
      auto load = [&](const float* column0) {
        return hn::Combine(df, hn::LoadU(dh, column0 + at1), hn::LoadU(dh, column0 + at0));
      };
      auto live = second ? inColumns : hn::AndNot(upper, inColumns);
      const auto hit = hn::And(live, hn::RebindMask(du, within(load(rays.originX), load(rays.originY), load(rays.originZ),
                                                              load(rays.directionX), load(rays.directionY),
                                                              load(rays.directionZ))));
      if (hn::AllFalse(du, hit)) continue;
      const VU rowIndex = hn::IfThenElse(upper, hn::Set(du, static_cast<std::uint32_t>(y + 1)), hn::Set(du, static_cast<std::uint32_t>(y)));
      hn::StoreU(depthBits, du, out.depthBits + written);
      hn::StoreU(index, du, out.index + written);
      hn::CompressStore(hn::Add(hn::Mul(rowIndex, hn::Set(du, static_cast<std::uint32_t>(c.width))), column), hit, du,
                        out.pixel + written);
      written += hn::CompressStore(hn::Add(hn::Mul(hn::Shr(rowIndex, hn::Set(du, shift)), tilesX), tileColumn), hit, du,
                                   out.tile + written);
    }
    return written;
  }
#endif
  for (int y = f.y0; y <= f.y1; ++y) {
    const std::size_t row = static_cast<std::size_t>(y) * static_cast<std::size_t>(c.width);
    const VU tileRow = hn::Mul(hn::Set(du, static_cast<std::uint32_t>(y) >> shift), tilesX);
    for (int x = f.x0; x <= f.x1; x += static_cast<int>(lanes)) {
      const std::size_t at = row + static_cast<std::size_t>(x);
      const auto inRow = hn::FirstN(df, static_cast<std::size_t>(f.x1 - x + 1));
      const auto hit = hn::RebindMask(
          du, hn::And(inRow, within(hn::LoadU(df, rays.originX + at), hn::LoadU(df, rays.originY + at),
                                    hn::LoadU(df, rays.originZ + at), hn::LoadU(df, rays.directionX + at),
                                    hn::LoadU(df, rays.directionY + at), hn::LoadU(df, rays.directionZ + at))));
      if (hn::AllFalse(du, hit)) continue;
      const VU xs = hn::Add(hn::Set(du, static_cast<std::uint32_t>(x)), laneIndex);
      // The key is the particle's in every lane: plain stores (the room past `written` is there).
      hn::StoreU(depthBits, du, out.depthBits + written);
      hn::StoreU(index, du, out.index + written);
      hn::CompressStore(hn::Add(hn::Set(du, static_cast<std::uint32_t>(row)), xs), hit, du, out.pixel + written);
      written += hn::CompressStore(hn::Add(tileRow, hn::Shr(xs, hn::Set(du, shift))), hit, du, out.tile + written);
    }
  }
  return written;
}

std::size_t SplatLanesImpl() { return hn::Lanes(DF()); }

} // namespace apbr::renderer::cpu::HWY_NAMESPACE
HWY_AFTER_NAMESPACE();

#if HWY_ONCE
namespace apbr::renderer::cpu {
HWY_EXPORT(SplatSubPixelImpl);
HWY_EXPORT(SplatLanesImpl);
HWY_EXPORT(SplatLargeImpl);

std::size_t splatLarge(const SplatCamera& camera, const PixelRayColumns& rays, const LargeFootprint& footprint,
                       const FragmentColumns& out) {
  return HWY_DYNAMIC_DISPATCH(SplatLargeImpl)(camera, rays, footprint, out);
}

std::size_t splatSubPixel(const SplatCamera& camera, const Particle* particles, std::uint32_t begin, std::uint32_t end,
                          const FragmentColumns& out, std::uint32_t* large, std::size_t& largeCount) {
  return HWY_DYNAMIC_DISPATCH(SplatSubPixelImpl)(camera, particles, begin, end, out, large, largeCount);
}
std::size_t splatLanes() { return HWY_DYNAMIC_DISPATCH(SplatLanesImpl)(); }
} // namespace apbr::renderer::cpu
#endif
