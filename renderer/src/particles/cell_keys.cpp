// cellsWithCandidates (cell_keys.hpp), compiled once per instruction set by Highway's
// foreach_target and chosen at run time (HWY_DYNAMIC_DISPATCH). Integer hashing and one exact
// conversion: every lane computes what RandomStream computes.
#undef HWY_TARGET_INCLUDE
#define HWY_TARGET_INCLUDE "particles/cell_keys.cpp"
#ifndef HWY_DISABLED_TARGETS
#define HWY_DISABLED_TARGETS (HWY_SSSE3 | HWY_AVX3_DL)
#endif
#include "particles/cell_keys.hpp"

#include "core/random.hpp"

#include <algorithm>
#include <hwy/foreach_target.h> // must come before highway.h
#include <hwy/highway.h>

HWY_BEFORE_NAMESPACE();
namespace apbr::renderer::particles::HWY_NAMESPACE {
namespace hn = hwy::HWY_NAMESPACE;

using DF = hn::ScalableTag<float>;
using DU = hn::RebindToUnsigned<DF>;
using DI = hn::RebindToSigned<DF>;
using VU = hn::Vec<DU>;

/// pcgHash (core/random.hpp) per lane.
HWY_INLINE VU pcg(VU v) {
  const DU du;
  const VU state = hn::Add(hn::Mul(v, hn::Set(du, 747796405u)), hn::Set(du, 2891336453u));
  const VU shift = hn::Add(hn::ShiftRight<28>(state), hn::Set(du, 4u));
  const VU word = hn::Mul(hn::Xor(hn::Shr(state, shift), state), hn::Set(du, 277803737u));
  return hn::Xor(hn::ShiftRight<22>(word), word);
}

std::size_t CellsWithCandidatesImpl(const std::uint32_t* prefix, const float* zeroBelow, std::size_t count,
                                    std::uint32_t ensemble, std::uint32_t seed, std::uint32_t* busy,
                                    std::uint32_t* keys, float* firstUniforms) {
  const DF df;
  const DU du;
  const DI di;
  const std::size_t lanes = hn::Lanes(du);
  const VU ensembleV = hn::Set(du, ensemble), seedV = hn::Set(du, seed), hashZero = hn::Set(du, pcgHash(0u));
  const VU laneIndex = hn::Iota(du, 0);
  std::size_t written = 0, i = 0;
  for (; i + lanes <= count; i += lanes) {
    const VU key = pcg(hn::Xor(seedV, pcg(hn::Xor(ensembleV, hn::LoadU(du, prefix + i)))));
    // RandomStream::uniform of value 0: 24 bits, converted exactly.
    const auto u = hn::Mul(hn::ConvertTo(df, hn::BitCast(di, hn::ShiftRight<8>(pcg(hn::Xor(key, hashZero))))),
                           hn::Set(df, 0x1.0p-24f));
    const auto needed = hn::RebindMask(du, hn::Not(hn::Lt(u, hn::LoadU(df, zeroBelow + i))));
    if (hn::AllFalse(du, needed)) continue;
    hn::CompressStore(key, needed, du, keys + written);
    hn::CompressStore(u, hn::RebindMask(df, needed), df, firstUniforms + written);
    written += hn::CompressStore(hn::Add(hn::Set(du, static_cast<std::uint32_t>(i)), laneIndex), needed, du, busy + written);
  }
  for (; i < count; ++i) {
    const std::uint32_t key = pcgHash(seed ^ pcgHash(ensemble ^ prefix[i]));
    RandomStream rng(key);
    const float u = rng.uniform();
    if (u < zeroBelow[i]) continue;
    firstUniforms[written] = u;
    keys[written] = key;
    busy[written++] = static_cast<std::uint32_t>(i);
  }
  return written;
}

void CandidateUniformsImpl(const std::uint32_t* keys, const std::uint32_t* counters, const float* corners,
                           std::size_t count, float* points, float* keep) {
  const DF df;
  const DU du;
  const DI di;
  const std::size_t lanes = hn::Lanes(du);
  const auto scale = hn::Set(df, 0x1.0p-24f);
  // RandomStream::uniform: the top 24 bits of pcg(key ^ pcg(counter)), converted exactly.
  auto uniform = [&](VU key, VU counter) {
    return hn::Mul(hn::ConvertTo(df, hn::BitCast(di, hn::ShiftRight<8>(pcg(hn::Xor(key, pcg(counter)))))), scale);
  };
  std::size_t i = 0;
  for (; i + lanes <= count; i += lanes) {
    const VU key = hn::LoadU(du, keys + i), counter = hn::LoadU(du, counters + i);
    const auto ux = uniform(key, counter), uy = uniform(key, hn::Add(counter, hn::Set(du, 1u)));
    const auto uz = uniform(key, hn::Add(counter, hn::Set(du, 2u))),
               uKeep = uniform(key, hn::Add(counter, hn::Set(du, 3u)));
    hn::Vec<DF> cx, cy, cz;
    hn::LoadInterleaved3(df, corners + 3 * i, cx, cy, cz);
    hn::StoreInterleaved3(hn::Add(cx, ux), hn::Add(cy, uy), hn::Add(cz, uz), df, points + 3 * i);
    hn::StoreU(uKeep, df, keep + i);
  }
  for (; i < count; ++i) {
    auto u = [&](std::uint32_t c) { return static_cast<float>(pcgHash(keys[i] ^ pcgHash(c)) >> 8) * 0x1.0p-24f; };
    for (int a = 0; a < 3; ++a)
      points[3 * i + static_cast<std::size_t>(a)] =
          corners[3 * i + static_cast<std::size_t>(a)] + u(counters[i] + static_cast<std::uint32_t>(a));
    keep[i] = u(counters[i] + 3u);
  }
}

std::size_t CellKeyLanesImpl() { return hn::Lanes(DU()); }

void ThinningAnswersImpl(const ThinningBins& bins, const float* points, const float* keep, const float* values,
                         const float* sigmaMax, std::size_t count, std::uint8_t* answers) {
  const DF df;
  const DI di;
  const hn::Rebind<std::uint8_t, DI> d8;
  const std::size_t lanes = hn::Lanes(df);
  const auto lo = hn::Set(df, bins.lo), hi = hn::Set(df, bins.hi), invWidth = hn::Set(df, bins.invWidth);
  const auto lastBin = hn::Set(df, static_cast<float>(bins.count - 1));
  const auto bx = hn::Set(df, bins.boxHigh[0]), by = hn::Set(df, bins.boxHigh[1]), bz = hn::Set(df, bins.boxHigh[2]);
  const auto one = hn::Set(di, 1), two = hn::Set(di, 2);
  std::size_t i = 0;
  for (; i + lanes <= count; i += lanes) {
    hn::Vec<DF> x, y, z;
    hn::LoadInterleaved3(df, points + 3 * i, x, y, z);
    const auto inside = hn::Not(hn::Or(hn::Or(hn::Gt(x, bx), hn::Gt(y, by)), hn::Gt(z, bz)));
    const auto value = hn::LoadU(df, values + i);
    const auto binned = hn::And(hn::Ge(value, lo), hn::Le(value, hi));
    // Lanes outside the bins take bin 0 (their answer is 2 whatever it holds).
    const auto at = hn::IfThenElseZero(binned, hn::Mul(hn::Sub(value, lo), invWidth));
    const auto bin = hn::ConvertTo(di, hn::Min(hn::Max(at, hn::Zero(df)), lastBin));
    const auto threshold = hn::Mul(hn::LoadU(df, keep + i), hn::LoadU(df, sigmaMax + i));
    const auto below = hn::RebindMask(di, hn::Lt(threshold, hn::GatherIndex(df, bins.low, bin)));
    const auto atOrAbove = hn::RebindMask(di, hn::Ge(threshold, hn::GatherIndex(df, bins.high, bin)));
    const auto decided = hn::IfThenElse(below, one, hn::IfThenElse(atOrAbove, hn::Zero(di), two));
    const auto answer =
        hn::IfThenElseZero(hn::RebindMask(di, inside), hn::IfThenElse(hn::RebindMask(di, binned), decided, two));
    hn::StoreU(hn::DemoteTo(d8, answer), d8, answers + i);
  }
  for (; i < count; ++i) {
    const float* p = points + 3 * i;
    if (p[0] > bins.boxHigh[0] || p[1] > bins.boxHigh[1] || p[2] > bins.boxHigh[2]) {
      answers[i] = 0;
      continue;
    }
    const float value = values[i];
    if (!(value >= bins.lo && value <= bins.hi)) {
      answers[i] = 2;
      continue;
    }
    const float at = std::min(std::max((value - bins.lo) * bins.invWidth, 0.0f), static_cast<float>(bins.count - 1));
    const auto bin = static_cast<std::size_t>(at);
    const float threshold = keep[i] * sigmaMax[i];
    answers[i] = threshold < bins.low[bin] ? 1 : threshold >= bins.high[bin] ? 0 : 2;
  }
}

std::size_t CompactKeptImpl(const std::uint8_t* answers, const float* points, const float* values, std::size_t count,
                            float* outPoints, float* outValues) {
  const DF df;
  const DU du;
  const hn::Rebind<std::uint8_t, DU> d8;
  const std::size_t lanes = hn::Lanes(df);
  HWY_ALIGN float x[hn::MaxLanes(df)], y[hn::MaxLanes(df)], z[hn::MaxLanes(df)];
  std::size_t written = 0, i = 0;
  for (; i + lanes <= count; i += lanes) {
    const auto kept = hn::RebindMask(df, hn::Eq(hn::PromoteTo(du, hn::LoadU(d8, answers + i)), hn::Set(du, 1u)));
    if (hn::AllFalse(df, kept)) continue;
    const std::size_t n = hn::CompressBlendedStore(hn::LoadU(df, values + i), kept, df, outValues + written);
    hn::Vec<DF> px, py, pz;
    hn::LoadInterleaved3(df, points + 3 * i, px, py, pz);
    hn::CompressStore(px, kept, df, x);
    hn::CompressStore(py, kept, df, y);
    hn::CompressStore(pz, kept, df, z);
    float* out = outPoints + 3 * written;
    for (std::size_t k = 0; k < n; ++k) {
      out[3 * k] = x[k];
      out[3 * k + 1] = y[k];
      out[3 * k + 2] = z[k];
    }
    written += n;
  }
  for (; i < count; ++i) {
    if (answers[i] != 1) continue;
    outValues[written] = values[i];
    for (int a = 0; a < 3; ++a)
      outPoints[3 * written + static_cast<std::size_t>(a)] = points[3 * i + static_cast<std::size_t>(a)];
    ++written;
  }
  return written;
}

} // namespace apbr::renderer::particles::HWY_NAMESPACE
HWY_AFTER_NAMESPACE();

#if HWY_ONCE
namespace apbr::renderer::particles {
HWY_EXPORT(CellsWithCandidatesImpl);
HWY_EXPORT(CellKeyLanesImpl);
HWY_EXPORT(CandidateUniformsImpl);
HWY_EXPORT(ThinningAnswersImpl);
HWY_EXPORT(CompactKeptImpl);

void thinningAnswers(const ThinningBins& bins, const float* points, const float* keep, const float* values,
                     const float* sigmaMax, std::size_t count, std::uint8_t* answers) {
  HWY_DYNAMIC_DISPATCH(ThinningAnswersImpl)(bins, points, keep, values, sigmaMax, count, answers);
}
std::size_t compactKept(const std::uint8_t* answers, const float* points, const float* values, std::size_t count,
                        float* outPoints, float* outValues) {
  return HWY_DYNAMIC_DISPATCH(CompactKeptImpl)(answers, points, values, count, outPoints, outValues);
}

std::size_t cellsWithCandidates(const std::uint32_t* prefix, const float* zeroBelow, std::size_t count,
                                std::uint32_t ensemble, std::uint32_t seed, std::uint32_t* busy, std::uint32_t* keys,
                                float* firstUniforms) {
  return HWY_DYNAMIC_DISPATCH(CellsWithCandidatesImpl)(prefix, zeroBelow, count, ensemble, seed, busy, keys,
                                                       firstUniforms);
}
std::size_t cellKeyLanes() { return HWY_DYNAMIC_DISPATCH(CellKeyLanesImpl)(); }
void candidateUniforms(const std::uint32_t* keys, const std::uint32_t* counters, const float* corners, std::size_t count,
                       float* points, float* keep) {
  HWY_DYNAMIC_DISPATCH(CandidateUniformsImpl)(keys, counters, corners, count, points, keep);
}
} // namespace apbr::renderer::particles
#endif
