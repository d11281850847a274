#pragma once
// The first step of every cell's draws of one particle set, for many cells at once in SIMD lanes
// (Highway, dynamic dispatch): most occupied cells of a set draw no candidate at all, and finding
// that costs their key and one uniform, which is the same work for every cell.
#include <cstddef>
#include <cstdint>

namespace apbr::renderer::particles {

/// For cells i in [0, count): key = pcgHash(seed ^ pcgHash(ensemble ^ prefix[i])), which is
/// cellKey (generation_plan.hpp) with its set-independent half prefix[i] = pcgHash(b ^ pcgHash(a))
/// found once per brick, and the stream's first uniform u (RandomStream's value 0). A cell needs
/// its scalar draws unless u < zeroBelow[i] (the inversion sampler's exp(-mean): a count of zero;
/// a cell with zeroBelow <= 0 always needs them). Writes those cells' positions to `busy`, their
/// keys to `keys` and their u to `firstUniforms` (each with room for count + cellKeyLanes()
/// entries); returns how many.
std::size_t cellsWithCandidates(const std::uint32_t* prefix, const float* zeroBelow, std::size_t count,
                                std::uint32_t ensemble, std::uint32_t seed, std::uint32_t* busy, std::uint32_t* keys,
                                float* firstUniforms);

/// Cells per SIMD step of cellsWithCandidates.
std::size_t cellKeyLanes();
/// The draws of candidates i in [0, count), each from its cell's stream (key keys[i]) at
/// counters counters[i] .. + 3: points[3 i ..] = corners[3 i ..] + (u0, u1, u2) and keep[i] = u3,
/// RandomStream's uniforms and drawCandidates' sums to the bit.
void candidateUniforms(const std::uint32_t* keys, const std::uint32_t* counters, const float* corners, std::size_t count,
                       float* points, float* keep);

/// ExtinctionBounds' bins (cell_sampler.hpp) and the box's far corner, as thinningAnswers reads them.
struct ThinningBins {
  const float* low = nullptr;  // per bin: a lower bound on float(sigma)
  const float* high = nullptr; // and an upper one
  int count = 1;
  float lo = 0.0f, hi = 0.0f; // the values the bins cover
  float invWidth = 0.0f;      // bins per unit of value
  float boxHigh[3] = {0.0f, 0.0f, 0.0f};
};

/// For candidates i in [0, count): answers[i] = 0 where points[3 i ..] lies past boxHigh on an
/// axis (outsideBox), else ExtinctionBounds::keep's answer from the bounds alone for uniform
/// keep[i], value values[i] and majorant sigmaMax[i]: 1 kept, 0 not, 2 undecided (a value outside
/// the bins, the threshold between its bin's bounds, or a NaN sigmaMax, which marks a majorant
/// that overflowed float), where keepCandidate must decide. The bin of a value is found in float:
/// the bins' bounds hold a bin to either side, so any bin within one of the exact one gives the
/// same answer.
void thinningAnswers(const ThinningBins& bins, const float* points, const float* keep, const float* values,
                     const float* sigmaMax, std::size_t count, std::uint8_t* answers);

/// The candidates i in [0, count) whose answers[i] is 1, in order: their points (3 floats each)
/// to outPoints and values to outValues. Returns how many.
std::size_t compactKept(const std::uint8_t* answers, const float* points, const float* values, std::size_t count,
                        float* outPoints, float* outValues);

} // namespace apbr::renderer::particles
