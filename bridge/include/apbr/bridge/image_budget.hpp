#pragma once
// The largest frame a session's GPU budget admits (protocol README 6.1, 6.3): the session tells
// its client the figure in `welcome` and `opened`, and the render worker refuses a larger frame
// with budget_exceeded before rendering it. The figure follows the bytes per pixel each back end
// charges to the session's account for a frame (its accumulation and per-pass images), which
// tests/server/units/image_budget_test.cpp checks against the back ends' own charges.
#include <cstdint>
#include <optional>

namespace apbr::bridge {

/// The render back end a figure is for (the render worker's, once it has resolved it).
enum class BackEnd { Cpu, Gl };

/// Bytes the back end charges per pixel of a frame, for the method that needs the most,
/// whatever the scene: CPU: the RGBA32F sum and the 32-bit depth of the accumulation (20) and
/// O-PBR's projection buffers for the frame (52: the rays' six float columns, the resolve's
/// RGBA32F sum, float depth and 64-bit depth keys; I-PBR holds only the accumulation). Not
/// per pixel, so from the quarter left: O-PBR's fragment bins (per particle) and, with
/// semi-transparent meshes, 16 bytes a pixel per particle set the CPU frame projects at once.
/// GL: the same accumulator (20), O-PBR's depth keys and winners (2 x R32UI, 8) and the mesh
/// pass's colour, distance and depth targets (RGBA32F, R32F, DEPTH32F: 24), which the fused
/// passes read with or without meshes (cleared when there are none).
std::int64_t imageBytesPerPixel(BackEnd backEnd);

/// The part of a session's budget a frame's images may take: the rest stays for the view's data
/// (bricks for I-PBR, the particle sets for O-PBR, which the renderer coarsens until they fit,
/// and the meshes' geometry). With it the largest image leaves the data a quarter of the budget: a frame at
/// the figure renders wherever the view's data fits that quarter, and one above it never renders.
inline constexpr double kImageShareOfBudget = 0.75;

/// The most pixels (width x height) of a frame in a session of `budgetBytes`: the image share of
/// the budget over imageBytesPerPixel. Without a back end (not resolved yet) the least over both.
std::int64_t largestImagePixels(std::int64_t budgetBytes, std::optional<BackEnd> backEnd);

} // namespace apbr::bridge
