#pragma once
// The value range of every cell of a padded brick at once (cellValueRange for a whole brick):
// separable 3-voxel minima and maxima along x, y and z, vectorised with Highway and chosen at
// run time for the CPU's instruction set. Minima and maxima are exact, so each cell's range is
// the one cellValueRange finds voxel by voxel.
#include <cstddef>
#include <cstdint>
#include <vector>

namespace apbr::renderer::particles {

/// Scratch of cellRanges, kept by a worker between bricks (nothing is allocated once it is big enough).
struct CellRangeScratch {
  std::vector<float> lo, hi, rowLo, rowHi;
};

/// For the cells (x, y, z) in [0, size) of a padded brick (`edge` floats a row, element
/// (x + kPadding, y + kPadding, z + kPadding) the cell's own voxel): lo / hi of the valid (non-NaN)
/// values of the 3x3x3 voxels around it, into lo / hi (size[0] fastest, then size[1]); a cell
/// with no valid voxel gets lo = +inf, hi = -inf.
void cellRanges(const float* padded, int edge, const int size[3], CellRangeScratch& scratch, float* lo, float* hi);

/// The instruction set cellRanges runs with (Highway's name).
const char* cellRangesTarget();

} // namespace apbr::renderer::particles
