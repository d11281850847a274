#pragma once
// I-PBR (DESIGN.md 2): per pixel and ensemble, a ray marched through the resident bricks; at each
// sample a birth with the step-corrected alpha (stochastic estimator) or front-to-back
// compositing of the same samples (expected estimator); fused with the mesh pass's surviving
// surface. Owns the brick residency (3D textures of the occupied bricks with ghost voxels).
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "gl/ensemble_accumulator.hpp"
#include "gl/mesh_pass.hpp"

#include <functional>
#include <memory>

namespace apbr::renderer::gl {

/// How a timed strip's seconds are measured: a GL_TIME_ELAPSED query (the device's own time of
/// the dispatch; a hardware GPU's), or the wall time from issue until a fence after it signals
/// (llvmpipe, whose timer query does not time compute dispatches: it reports some 20 ns for a
/// strip of milliseconds). Both wait for the strip before it returns.
enum class StripClock { TimerQuery, Fence };

class IpbrPass {
public:
  /// `maxAtlasBytes` caps one brick atlas texture (0: the default, kMaxAtlasBytes); tests pass
  /// less to exercise several atlases. `slicePixels` bounds the pixels of one dispatch (0: the
  /// default, kIpbrSlicePixels); tests pass less to cut a small image into several slices.
  /// `sliceSeconds` > 0: where a frame may hand over (renderEnsemble with `betweenSlices`), the
  /// slices are strips sized by their measured time to take about this long each (StripPlanner)
  /// instead of `slicePixels`, measured by `clock`; 0: always `slicePixels`.
  explicit IpbrPass(GpuMemoryAccount& account, std::int64_t maxAtlasBytes = 0, std::int64_t slicePixels = 0,
                    double sliceSeconds = 0.0, StripClock clock = StripClock::TimerQuery);
  ~IpbrPass();
  /// Makes the occupied bricks of (step, layers) resident; a repeat call with the same source,
  /// step, fields and occupancy keeps what is resident. Otherwise the bricks missing are uploaded
  /// (BrickResidency: an LRU under the account). Throws GpuBudgetExceeded, holding no bricks,
  /// when they do not fit the account.
  void prepare(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
               const BrickOccupancy& occupancy, GpuRenderStats& stats);
  /// The same for the visible occupied bricks only (FrustumQuery::visibleBricks), uploading at
  /// most `maxUploads` (field, brick) slots now (< 0: all). Returns the slots still missing; the
  /// pass can render once it returns 0 (complete()).
  std::int64_t prepareVisible(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                              const BrickOccupancy& occupancy, const std::vector<std::int64_t>& visible,
                              std::int64_t maxUploads, GpuRenderStats& stats);
  bool complete() const;
  /// Bytes charged for the bricks and their table.
  std::int64_t bytes() const;
  /// (field, brick) slots resident now, and uploaded over the pass's life.
  std::int64_t residentBricks() const;
  std::int64_t uploadedBricks() const;
  /// Adds one ensemble into the accumulator. The frame UBO (with this ensemble's index) and the
  /// TF buffers are bound; `meshes` has been rendered for this ensemble. The image is cut into
  /// slices of whole rows (at least one pixel group high), one dispatch each: at most
  /// slicePixels pixels, or, with a slice deadline and `betweenSlices`, strips sized to the
  /// deadline by the time the strips measured (StripClock; either waits for the strip before
  /// the next slice, so the strip has run on the device, not only been issued, when the frame
  /// hands over). `betweenSlices`, when given, runs between two
  /// slices (not after the last): where a frame may stop (it throws) or hand the context to
  /// another frame. When it returns, the frame UBO and TF buffers must be bound again (the
  /// caller's), and the pass binds its own program, bricks and images again itself. The slices
  /// cover disjoint pixels and the RNG is keyed per pixel, so the image does not depend on the
  /// slices' heights.
  void renderEnsemble(EnsembleAccumulator& accumulator, const MeshPass& meshes, IpbrEstimator estimator,
                      const std::function<void()>& betweenSlices = {});
  /// Rows of one fixed slice at `width` pixels a row (slicePixels).
  int sliceRows(int width) const;
  /// The slice deadline (0: none).
  double sliceSeconds() const;
  /// Tests: the seconds a timed strip counts as, given its first row, its rows and the seconds
  /// it measured (empty: the measured ones), so that a test can plan strips of known costs.
  using StripCost = std::function<double(int firstRow, int rows, double measuredSeconds)>;
  void setStripCost(StripCost cost);
  /// Frees the resident bricks (switching to O-PBR).
  void release();
  /// Atlas textures in use (0 when nothing is resident).
  int atlasCount() const;

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::renderer::gl
