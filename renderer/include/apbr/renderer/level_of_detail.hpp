#pragma once
// Levels of detail in rendering (DESIGN.md 3; issue 15): which level of a source's pyramid a
// frame draws, and a level presented as a dataset of its own, so every renderer, cache key and
// memory account works on a coarse level exactly as on level 0.
//
// The choice, per frame and method:
// - I-PBR: the coarsest level whose voxel (its longest world edge) projects to at most
//   `pixelsPerVoxel` pixels at the nearest visible occupied brick, so no voxel of the frame is
//   larger than that anywhere in the image. One level for the whole frame: nothing to stitch, no
//   seam; a view from inside or close to the data draws level 0.
// - O-PBR: the coarsest level whose voxel edge is at most the particle's diameter: a particle
//   covers the voxel it is drawn from, so the finer level adds no detail the particles can show.
//   Generation from level l visits 8^-l of the cells; the density rho keeps its meaning (a
//   coarse cell's expected particle count is rho times its 8^l times larger volume).
#include "apbr/renderer/brick.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/renderer.hpp"

#include <cstdint>
#include <vector>

namespace apbr::renderer {

/// Level `level` of `parent` as a single-level source: info() has the level's grid (levelGrid,
/// its box ending where level 0's does) and a description that names the level; readBrick and
/// brickRange read the level's bricks and ranges. The parent must outlive it.
class LevelSource final : public BrickSource {
public:
  LevelSource(const BrickSource& parent, int level); // throws RequestError for a level the parent lacks

  const DatasetInfo& info() const override { return info_; }
  BrickData readBrick(std::size_t field, std::int64_t step, const Index3& brick) const override;
  BrickRange brickRange(std::size_t field, std::int64_t step, const Index3& brick) const override;
  int presentedLevel() const override { return level_; }
  const BrickSource& parent() const { return parent_; }

private:
  const BrickSource& parent_;
  int level_;
  DatasetInfo info_;
};

struct LevelOfDetailSettings {
  /// false: every frame draws level 0 (`--lod off`, for comparison).
  bool enabled = true;
  /// I-PBR: the largest projected size, in pixels, of a voxel of the chosen level. 1: the finest
  /// level the image can tell apart from the next coarser one. > 0.
  double pixelsPerVoxel = 1.0;
  /// I-PBR, coarse first (issue 15 item 3): while the chosen level's bricks are not all in the
  /// host cache, a frame draws the finest coarser level whose bricks are, and the chosen one is
  /// read ahead (coarser levels first, each nearest the eye first), so a cold view shows a whole
  /// image at once and sharpens level by level. false (or `enabled` false): the frame reads what
  /// it lacks and waits.
  bool coarseFirst = true;
  /// Coarse first: how long a frame of the same still view waits for the read-ahead before it
  /// draws what is there (the next frame follows at once; the wait bounds the frame rate of a
  /// view that is still sharpening, instead of frames that find nothing new). >= 0, <= 10.
  double streamWaitSeconds = 0.2;
  void validate() const; // throws RequestError naming the bad setting
};

/// World size of one pixel at view depth `depth` (distance along the view direction; clamped up
/// to the near plane) for an image `height` pixels high; orthographic: the same everywhere.
double worldPerPixel(const Camera& camera, int height, double depth);

/// The longest world edge of a voxel of `grid` (an anisotropic or sheared voxel's largest one).
double largestVoxelEdge(const GridGeometry& grid);

/// The coarsest level < levelCount whose voxel's largest edge (2^l times level 0's) is at most
/// `worldSize`; 0 when even level 0's is larger.
int coarsestLevelWithin(const GridGeometry& grid, int levelCount, double worldSize);

/// Smallest view depth (along the view direction) of the level-0 bricks `visible` (BrickGrid
/// linear indices of `grid`'s bricks): where the frame's voxels project largest. +infinity when
/// the list is empty.
double nearestBrickDepth(const Camera& camera, const GridGeometry& grid, const BrickGrid& bricks,
                         const std::vector<std::int64_t>& visible);

/// `visible` (BrickGrid linear indices of `grid`'s bricks) ordered by their nearest view depth,
/// nearest first (ties by index): the order a level's bricks are read in when streamed.
std::vector<std::int64_t> nearestFirst(const Camera& camera, const GridGeometry& grid, const BrickGrid& bricks,
                                       std::vector<std::int64_t> visible);

/// I-PBR's level: the coarsest whose voxel projects to at most settings.pixelsPerVoxel pixels at
/// the nearest of the visible occupied level-0 bricks; 0 when LOD is off. With nothing visible,
/// the coarsest level (nothing is drawn, and its view costs least).
int ipbrLevel(const Camera& camera, int height, const GridGeometry& grid, const BrickGrid& bricks,
              const std::vector<std::int64_t>& visible, int levelCount, const LevelOfDetailSettings& settings);

/// O-PBR's level for particles of world radius `radius`: the coarsest whose voxel's largest edge
/// is at most the diameter 2 * radius; 0 when LOD is off.
int opbrLevel(double radius, const GridGeometry& grid, int levelCount, const LevelOfDetailSettings& settings);

class BrickCache;

/// The level a one-shot request (Renderer::render) draws when handed `whole.level(l)` as its
/// bricks: for O-PBR opbrLevel of the request's radius (the automatic one where it is 0), else
/// ipbrLevel over level 0's visible occupied bricks. `whole` is the level-0 cache.
int frameLevel(BrickCache& whole, const FrameRequest& request, const LevelOfDetailSettings& settings);

} // namespace apbr::renderer
