#include "cpu/resident_volume.hpp"

#include "apbr/renderer/errors.hpp"

#include <tbb/parallel_for.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <string>
#include <type_traits>

namespace apbr::renderer::cpu {

namespace {

/// Fills the block's per-cell voxel ranges: cell c covers lower corners brick-local
/// [c C, (c + 1) C), whose trilinear stencils read brick-local c C ... (c + 1) C; the range starts
/// one lower for the grid's first cell, whose corner may be at -1 (the box starts at -0.5), and
/// for a sample on the cell's low face that the SIMD path's float position rounds into the cell
/// below. A sample that rounds up across the high face has fraction 0 there, so the voxel past
/// (c + 1) C has no weight. Only the alpha decides whether a sample adds anything, and it reads
/// the trilinear value alone: the central differences of shading need no range (a wider stencil
/// here kept 12^3 voxels per 8^3 cell instead of 9^3 and marked more cells occupied).
template <typename T> void cellRanges(VoxelBlock& block, std::int64_t brickSize) {
  const std::int64_t c = skipCellSize(brickSize), cells = brickSize / c, e = block.edge;
  const T* v = reinterpret_cast<const T*>(block.bytes.data());
  block.cellLow.assign(static_cast<std::size_t>(cells * cells * cells), 0.0f);
  block.cellHigh.assign(block.cellLow.size(), 0.0f);
  for (std::int64_t cz = 0; cz < cells; ++cz)
    for (std::int64_t cy = 0; cy < cells; ++cy)
      for (std::int64_t cx = 0; cx < cells; ++cx) {
        const std::int64_t x0 = cx * c + kBlockMargin - 1, x1 = std::min((cx + 1) * c + kBlockMargin, e - 1);
        const std::int64_t y0 = cy * c + kBlockMargin - 1, y1 = std::min((cy + 1) * c + kBlockMargin, e - 1);
        const std::int64_t z0 = cz * c + kBlockMargin - 1, z1 = std::min((cz + 1) * c + kBlockMargin, e - 1);
        float low = std::numeric_limits<float>::infinity(), high = -low;
        for (std::int64_t z = z0; z <= z1; ++z)
          for (std::int64_t y = y0; y <= y1; ++y)
            for (std::int64_t x = x0; x <= x1; ++x) {
              const float value = static_cast<float>(v[(z * e + y) * e + x]);
              low = std::min(low, value);
              high = std::max(high, value);
            }
        const auto i = static_cast<std::size_t>((cz * cells + cy) * cells + cx);
        block.cellLow[i] = low;
        block.cellHigh[i] = high;
      }
}

template <typename T> bool holdsSpecial(const std::byte* bytes, std::size_t count, const std::optional<double>& missing) {
  const T* v = reinterpret_cast<const T*>(bytes);
  for (std::size_t i = 0; i < count; ++i) {
    if constexpr (std::is_floating_point_v<T>) {
      if (!std::isfinite(v[i])) return true;
    }
    if (missing && static_cast<double>(v[i]) == *missing) return true;
  }
  return false;
}

} // namespace

std::int64_t skipCellSize(std::int64_t brickSize) {
  for (std::int64_t c : {8, 4, 2})
    if (brickSize % c == 0 && brickSize > c) return c;
  return brickSize;
}

std::int64_t blockBytes(ScalarType type, std::int64_t brickSize) {
  const std::int64_t edge = brickSize + 2 * kBlockMargin;
  const std::int64_t cells = brickSize / skipCellSize(brickSize);
  return edge * edge * edge * static_cast<std::int64_t>(bytesPerVoxel(type)) +
         2 * cells * cells * cells * static_cast<std::int64_t>(sizeof(float));
}

std::int64_t blockTableBytes(const DatasetInfo& info) {
  return static_cast<std::int64_t>(info.fields.size()) * info.brickGrid().count() *
         static_cast<std::int64_t>(sizeof(std::unique_ptr<VoxelBlock>));
}

ResidentVolume::ResidentVolume(GpuMemoryAccount& account, const BrickSource* source, std::int64_t step)
    : account_(account), source_(source), step_(step) {
  const DatasetInfo& info = source->info();
  blocks_.resize(info.fields.size());
  for (auto& perField : blocks_) perField.resize(static_cast<std::size_t>(info.brickGrid().count()));
}

ResidentVolume::~ResidentVolume() { clear(); }

void ResidentVolume::clear() {
  for (auto& perField : blocks_)
    for (auto& slot : perField) slot.reset();
  if (bytes_ + tableBytes_ > 0) account_.release(GpuMemoryUse::Bricks, bytes_ + tableBytes_);
  bytes_ = 0;
  tableBytes_ = 0;
  count_ = 0;
}

std::unique_ptr<VoxelBlock> ResidentVolume::build(BrickCache& cache, std::size_t field, const Index3& brick) const {
  const DatasetInfo& info = source_->info();
  const BrickGrid grid = info.brickGrid();
  const Index3 counts = grid.counts();
  const std::int64_t size = grid.brickSize;
  auto made = std::make_unique<VoxelBlock>();
  made->type = info.fields[field].type;
  made->edge = size + 2 * kBlockMargin;
  const std::int64_t edge = made->edge;
  const std::size_t elementBytes = bytesPerVoxel(made->type);
  made->bytes.resize(static_cast<std::size_t>(edge * edge * edge) * elementBytes);

  // Per axis and block voxel: which of the 3 neighbouring bricks holds its (clamped) grid voxel,
  // and where in that brick.
  std::array<std::vector<int>, 3> which;
  std::array<std::vector<std::int64_t>, 3> local;
  for (int a = 0; a < 3; ++a) {
    made->origin[static_cast<std::size_t>(a)] = brick[static_cast<std::size_t>(a)] * size - kBlockMargin;
    for (std::int64_t i = 0; i < edge; ++i) {
      const std::int64_t g = std::clamp(made->origin[static_cast<std::size_t>(a)] + i, std::int64_t{0},
                                        info.grid.dims[static_cast<std::size_t>(a)] - 1);
      const std::int64_t b = g / size;
      which[static_cast<std::size_t>(a)].push_back(static_cast<int>(b - brick[static_cast<std::size_t>(a)] + 1));
      local[static_cast<std::size_t>(a)].push_back(g - b * size);
    }
  }
  std::array<std::shared_ptr<const BrickData>, 27> neighbours;
  for (int z = 0; z < 3; ++z)
    for (int y = 0; y < 3; ++y)
      for (int x = 0; x < 3; ++x) {
        const Index3 b{brick[0] + x - 1, brick[1] + y - 1, brick[2] + z - 1};
        bool used = true;
        for (int a = 0; a < 3; ++a) {
          const int want = a == 0 ? x : a == 1 ? y : z;
          used = used && std::find(which[static_cast<std::size_t>(a)].begin(), which[static_cast<std::size_t>(a)].end(), want) !=
                             which[static_cast<std::size_t>(a)].end();
        }
        if (!used) continue;
        auto data = cache.get(BrickKey{field, step_, b});
        if (!data || data->edge() != size || data->type() != made->type)
          throw DataError("brick (" + std::to_string(b[0]) + ", " + std::to_string(b[1]) + ", " + std::to_string(b[2]) +
                          ") of field " + std::to_string(field) + " has the wrong size or type");
        neighbours[static_cast<std::size_t>((z * 3 + y) * 3 + x)] = std::move(data);
      }
  (void)counts;
  // Along x, the block's voxels come in runs of consecutive voxels of one brick (the margin from
  // the brick before, the brick's own row, the margin from the one after; a clamped edge repeats
  // one voxel, a run of 1): each run is one copy. A copy per voxel made this loop most of the
  // cost of a step change in playback (a new step's blocks all built anew).
  struct Run {
    int which = 0;          // neighbour along x (0, 1, 2)
    std::int64_t local = 0; // first voxel in that brick
    std::int64_t length = 0;
  };
  std::vector<Run> runs;
  for (std::size_t i = 0; i < static_cast<std::size_t>(edge); ++i) {
    const int w = which[0][i];
    const std::int64_t l = local[0][i];
    if (!runs.empty() && runs.back().which == w && runs.back().local + runs.back().length == l)
      ++runs.back().length;
    else
      runs.push_back({w, l, 1});
  }
  std::byte* out = made->bytes.data();
  for (std::int64_t k = 0; k < edge; ++k)
    for (std::int64_t j = 0; j < edge; ++j) {
      const int row = (which[2][static_cast<std::size_t>(k)] * 3 + which[1][static_cast<std::size_t>(j)]) * 3;
      for (const Run& run : runs) {
        const BrickData& src = *neighbours[static_cast<std::size_t>(row + run.which)];
        const std::size_t at =
            src.linear(run.local, local[1][static_cast<std::size_t>(j)], local[2][static_cast<std::size_t>(k)]);
        const std::size_t bytes = static_cast<std::size_t>(run.length) * elementBytes;
        std::memcpy(out, src.data() + at * elementBytes, bytes);
        out += bytes;
      }
    }
  const std::optional<double>& missing = info.fields[field].missingValue;
  const std::size_t count = static_cast<std::size_t>(edge * edge * edge);
  switch (made->type) {
  case ScalarType::UInt8: made->special = holdsSpecial<std::uint8_t>(made->bytes.data(), count, missing); break;
  case ScalarType::UInt16: made->special = holdsSpecial<std::uint16_t>(made->bytes.data(), count, missing); break;
  case ScalarType::Int16: made->special = holdsSpecial<std::int16_t>(made->bytes.data(), count, missing); break;
  case ScalarType::Float32: made->special = holdsSpecial<float>(made->bytes.data(), count, missing); break;
  }
  if (!made->special) {
    switch (made->type) {
    case ScalarType::UInt8: cellRanges<std::uint8_t>(*made, size); break;
    case ScalarType::UInt16: cellRanges<std::uint16_t>(*made, size); break;
    case ScalarType::Int16: cellRanges<std::int16_t>(*made, size); break;
    case ScalarType::Float32: cellRanges<float>(*made, size); break;
    }
  }
  return made;
}

void ResidentVolume::update(BrickCache& cache, const std::vector<std::vector<std::uint8_t>>& needed) {
  const BrickGrid grid = source_->info().brickGrid();
  // Free what is no longer needed first, so the new blocks can use its room.
  std::vector<std::pair<std::size_t, std::int64_t>> missing;
  std::int64_t freed = 0;
  for (std::size_t f = 0; f < blocks_.size(); ++f)
    for (std::size_t b = 0; b < blocks_[f].size(); ++b) {
      const bool want = f < needed.size() && needed[f][b] != 0;
      if (!want && blocks_[f][b]) {
        freed += blockBytes(blocks_[f][b]->type, grid.brickSize);
        blocks_[f][b].reset();
        --count_;
      } else if (want && !blocks_[f][b]) {
        missing.emplace_back(f, static_cast<std::int64_t>(b));
      }
    }
  if (freed > 0) {
    account_.release(GpuMemoryUse::Bricks, freed);
    bytes_ -= freed;
  }
  if (missing.empty()) return;
  std::int64_t add = 0;
  for (const auto& m : missing) add += blockBytes(source_->info().fields[m.first].type, grid.brickSize);
  const std::int64_t table = tableBytes_ > 0 ? 0 : blockTableBytes(source_->info()); // with the first blocks
  add += table;
  try {
    account_.charge(GpuMemoryUse::Bricks, add);
  } catch (...) {
    clear();
    throw;
  }
  tableBytes_ += table;
  bytes_ += add - table;
  try {
    tbb::parallel_for(std::size_t{0}, missing.size(), [&](std::size_t i) {
      const auto [field, brick] = missing[i];
      blocks_[field][static_cast<std::size_t>(brick)] = build(cache, field, grid.fromLinear(brick));
    });
  } catch (...) {
    clear();
    throw;
  }
  count_ += static_cast<std::int64_t>(missing.size());
}

} // namespace apbr::renderer::cpu
