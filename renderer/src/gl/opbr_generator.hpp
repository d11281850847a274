#pragma once
// GPU particle generation for O-PBR: the compute-shader twin of the CPU generator
// (renderer/src/particles). Occupied bricks are uploaded in batches as padded float bricks
// (charged as GpuMemoryUse::Bricks, freed with releaseStaging), and each batch runs a count
// pass, a prefix sum and a write pass, so a set is written in the CPU generator's order and its
// buffer grows exactly to what the counts ask for.
#include "apbr/renderer/particles.hpp"
#include "gl/gl_objects.hpp"
#include "particles/generation_plan.hpp"

#include <cstdint>
#include <optional>
#include <tuple>
#include <vector>

namespace apbr::renderer::gl {

/// Where a set lies in its particle buffer (from index 0) and what its generation saw.
struct SetLayout {
  std::int64_t count = 0;
  std::vector<std::int64_t> layerBegin;          // layers + 1
  std::vector<ScalarQuantisation> quantisation;  // per layer
  std::int64_t candidates = 0;
  std::int64_t cappedCells = 0;
  bool capReached = false;

  static SetLayout of(const ParticleSet& set);
};

/// A particle SSBO (GpuMemoryUse::Particles) that grows, keeping its first `keep` particles.
class ParticleBuffer {
public:
  /// Makes room for `particles`; growth is by at least half again (bounded by `most`), so a set
  /// appended batch by batch is copied a logarithmic number of times.
  void reserve(GpuMemoryAccount& account, std::int64_t particles, std::int64_t keep, std::int64_t most);
  GLuint get() const { return buffer_.get(); }
  std::int64_t capacity() const { return capacity_; }
  void reset() {
    buffer_ = Buffer();
    capacity_ = 0;
  }

private:
  Buffer buffer_;
  std::int64_t capacity_ = 0;
};

/// Runs `groups` work groups of a 1D kernel as a 2D grid (GL guarantees 65535 groups per axis);
/// the program reads its row width from the uniform at `widthLocation`.
void dispatchLinear(GLuint program, GLint widthLocation, std::int64_t groups);

class OpbrGpuGenerator {
public:
  explicit OpbrGpuGenerator(GpuMemoryAccount& account);
  /// Generates set `ensemble` of every layer into `target` from index 0, growing it as needed.
  /// The layers' TF buffers (TransferFunctionBuffers) must be bound. Throws GpuBudgetExceeded
  /// when the staging or the particles do not fit (what it allocated stays owned and accounted:
  /// the caller releases it).
  SetLayout generate(BrickCache& bricks, std::int64_t step, const particles::GenerationPlan& plan, int ensemble,
                     std::uint32_t seed, ParticleBuffer& target);
  /// Frees the brick staging and count buffers.
  void releaseStaging();
  int batchBricks() const { return batchBricks_; }

private:
  /// What the staging holds when it holds every occupied brick of every layer: then the Lr
  /// sets of a render convert and upload the bricks once, not once per set.
  struct StagedBricks {
    const BrickCache* cache = nullptr;
    std::int64_t step = -1;
    std::vector<std::tuple<std::size_t, float, float, std::optional<double>, std::vector<Index3>>> layers;
    bool operator==(const StagedBricks&) const = default;
  };

  void ensurePrograms();
  void ensureStaging(const particles::GenerationPlan& plan);
  /// Converts `count` bricks of a layer to padded floats and uploads them (with their origins)
  /// into staging slots from `firstSlot` on.
  void stage(BrickCache& bricks, std::int64_t step, const particles::GenerationPlan& plan,
             const particles::LayerPlan& layer, std::size_t firstBrick, std::size_t count, std::size_t firstSlot);
  void setPlanUniforms(const particles::GenerationPlan& plan, int ensemble, std::uint32_t seed);
  /// Every layer's bricks in their own slots, when they fit: staged once for all the sets (kept
  /// while the plan's bricks are those staged). Returns each layer's first slot, or nullopt where
  /// they do not fit (the bricks are then staged batch by batch).
  std::optional<std::vector<std::size_t>> stageWhole(BrickCache& bricks, std::int64_t step,
                                                     const particles::GenerationPlan& plan);
  void bindBatch() const;
  /// The count pass and the scan over a batch of `cells`: returns the particles the batch keeps.
  std::int64_t countBatch(std::int64_t cells);
  /// The write pass: the batch's `batchTotal` particles from index `total` on, those from `kept`
  /// on dropped (the set cap).
  void writeBatch(std::int64_t cells, std::int64_t total, std::int64_t kept, std::int64_t batchTotal,
                  const particles::GenerationPlan& plan, ParticleBuffer& target);

  GpuMemoryAccount& account_;
  Program generate_;
  Program scan_;
  int batchBricks_ = 0;      // bricks per dispatch (one layer's at a time)
  std::size_t slots_ = 0;    // bricks the staging holds
  std::int64_t stagedBrickSize_ = 0;
  Buffer voxels_;    // slots_ padded bricks, float
  Buffer batch_;     // BatchBlock: statistics and slots_ origins
  Buffer counts_;    // per cell of a batch
  Buffer blockSums_; // per 1024 cells, plus the total
  std::vector<float> hostVoxels_;
  std::optional<StagedBricks> staged_; // set while the staging holds all bricks of a plan
};

} // namespace apbr::renderer::gl
