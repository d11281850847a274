#pragma once
// The steps of one CPU frame (defined in cpu_renderer.cpp), shared by CpuRenderer (one finished
// image per call) and the adaptive controller's CPU back end (ensembles accumulated across frames).
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/renderer.hpp"
#include "core/strip_planner.hpp"
#include "cpu/ray_caster.hpp"
#include "cpu/resident_volume.hpp"

#include <cstdint>
#include <functional>
#include <tbb/task_arena.h>
#include <vector>

namespace apbr::renderer::cpu {

/// Which bricks each layer can draw from (BrickOccupancy's exact rule, or every brick when
/// skipping is off) into setup.brickMask; returns per field a flag per brick that must be resident.
std::vector<std::vector<std::uint8_t>> markBricks(const FrameRequest& request, const BrickOccupancy& occupancy,
                                                  FrameSetup& setup);
/// Each layer's TF table, missing value and resident blocks (`resident` null: O-PBR, no voxels).
void bindLayers(const FrameRequest& request, const ResidentVolume* resident, FrameSetup& setup);
/// The skip cells of the occupied bricks (`sampled`: I-PBR, which reads voxels).
void markOccupiedCells(const FrameRequest& request, bool sampled, FrameSetup& setup);
/// The grid's placement, the sample step, termination and shading, in the form the kernels take.
void describeSampling(const FrameRequest& request, FrameSetup& setup);
/// Where an I-PBR image is cut into slices (issue 16): strips of whole tile rows, each one
/// parallel loop over its tiles, planned by `planner` (its band is one tile row, kRayTileSide) to
/// take about its deadline each; `boundary` runs between two strips on the caller's thread.
struct RaySlices {
  StripPlanner* planner = nullptr;
  const std::function<void()>* boundary = nullptr;
};
/// The side of castRays' square tiles, the band of a RaySlices planner: 256 rays amortise a
/// task's cost and keep a tile's bricks in cache.
constexpr int kRayTileSide = 16;

/// I-PBR: the image in tiles as oneTBB tasks in `arena`; stats get the samples evaluated and skipped.
/// `cancelled` (null or empty: never) is asked before each tile; once it says true the remaining
/// tiles are skipped, and the image is incomplete: the caller asks it again and drops the image.
/// `slices` (null, or without a boundary or a deadline: one loop over every tile): the image in
/// strips with the boundary between them, which may throw (the frame stops there). The image is
/// the same bit for bit however it is cut.
Image castRays(const FrameSetup& setup, int width, int height, tbb::task_arena& arena, FrameStats& stats,
               const std::function<bool()>* cancelled = nullptr, const RaySlices* slices = nullptr);

} // namespace apbr::renderer::cpu
