// The multi-threaded CPU particle generator. Work is split into (layer, occupied brick) units
// taken in order from one counter; each unit's particles depend only on its cells' RNG keys, and
// the units are joined in order, so the set is identical for any thread count.
#include "apbr/renderer/particles.hpp"

#include "core/parallel.hpp"

#include "apbr/renderer/errors.hpp"
#include "particles/cell_keys.hpp"
#include "particles/cell_normals.hpp"
#include "particles/cell_ranges.hpp"
#include "particles/cell_sampler.hpp"

#include <algorithm>
#include <atomic>
#include <bit>
#include <cstddef>
#include <cstring>
#include <exception>
#include <limits>
#include <mutex>
#include <new>
#include <memory>
#include <cstdlib>
#include <thread>
#include <type_traits>
#include <utility>

#ifdef __linux__
#include <sys/mman.h>
#include <unistd.h>
#endif

namespace apbr::renderer {

namespace {

/// Octahedral map of a unit vector to [-1, 1]^2 (Cigolle et al. 2014), as two snorm8.
std::uint32_t encodeOctahedral(const glm::vec3& n) {
  const float s = std::abs(n.x) + std::abs(n.y) + std::abs(n.z);
  float px = n.x / s, py = n.y / s;
  if (n.z < 0.0f) {
    const float ox = (1.0f - std::abs(py)) * (px >= 0.0f ? 1.0f : -1.0f);
    const float oy = (1.0f - std::abs(px)) * (py >= 0.0f ? 1.0f : -1.0f);
    px = ox;
    py = oy;
  }
  auto snorm8 = [](float v) {
    const auto i = static_cast<std::int32_t>(std::floor(std::clamp(v, -1.0f, 1.0f) * 127.0f + 0.5f));
    return static_cast<std::uint32_t>(static_cast<std::uint8_t>(static_cast<std::int8_t>(i)));
  };
  return snorm8(px) | (snorm8(py) << 8);
}

/// Asks for transparent huge pages under a fresh set's buffer (where the kernel leaves them to
/// madvise): a set of Lr 16 on ch2 is 20 MB, and its first touch otherwise faults in 4 KiB pages
/// one by one, which took about a tenth of the generation. Only a hint: nothing depends on it.
void adviseHugePages(void* data, std::size_t bytes) {
#ifdef __linux__
  constexpr std::uintptr_t kHuge = std::uintptr_t{2} << 20;
  const auto begin = (reinterpret_cast<std::uintptr_t>(data) + kHuge - 1) & ~(kHuge - 1);
  const auto end = (reinterpret_cast<std::uintptr_t>(data) + bytes) & ~(kHuge - 1);
  if (end > begin) (void)madvise(reinterpret_cast<void*>(begin), end - begin, MADV_HUGEPAGE);
#else
  (void)data;
  (void)bytes;
#endif
}

/// Faults in the pages under [data, data + bytes) in one call (MADV_POPULATE_WRITE, Linux 5.14):
/// a buffer about to be written whole. On this kind of VM each page fault costs about 4 us
/// besides the zeroing, so a 20 MB set's head and tail (4 KiB pages outside the huge ones)
/// cost more in traps than in writes. Only a hint: where the kernel refuses, the writes fault.
void populatePages(void* data, std::size_t bytes) {
#if defined(__linux__) && defined(MADV_POPULATE_WRITE)
  if (bytes == 0) return;
  const auto page = static_cast<std::uintptr_t>(sysconf(_SC_PAGESIZE));
  const auto begin = reinterpret_cast<std::uintptr_t>(data) & ~(page - 1);
  const auto end = (reinterpret_cast<std::uintptr_t>(data) + bytes + page - 1) & ~(page - 1);
  (void)madvise(reinterpret_cast<void*>(begin), end - begin, MADV_POPULATE_WRITE);
#else
  (void)data;
  (void)bytes;
#endif
}

/// An allocator whose resize leaves new elements of a trivial type uninitialised: the scratch of
/// a batch of candidates and of a brick's kept particles is sized before it is written whole,
/// and std::vector's zeroing of it on every resize took about 3% of a generation.
template <typename T> struct UninitialisedAllocator : std::allocator<T> {
  template <typename U> struct rebind { using other = UninitialisedAllocator<U>; };
  UninitialisedAllocator() = default;
  template <typename U> UninitialisedAllocator(const UninitialisedAllocator<U>&) noexcept {}
  template <typename U> void construct(U* p) noexcept { ::new (static_cast<void*>(p)) U; }
  template <typename U, typename... Args> void construct(U* p, Args&&... args) {
    ::new (static_cast<void*>(p)) U(std::forward<Args>(args)...);
  }
};
template <typename T> using ScratchVector = std::vector<T, UninitialisedAllocator<T>>;
static_assert(std::is_trivial_v<float> && std::is_trivial_v<std::uint32_t>);

/// Candidates per batch of the generator's SIMD sampling: 64 K of them (1 MiB of scratch) keep
/// the passes over a batch in L2.
constexpr std::size_t kCandidateBatch = std::size_t{1} << 16;

/// Cells per block of the generator's loop over sets: 2048 cells' majorants, corners and keys
/// (about 180 KiB) stay in L2 while all the sets draw from them.
constexpr std::size_t kCellBlock = 2048;

/// Entries of the generator's memo of cell majorants by value range (a power of two): uint8
/// data has at most 32 K ranges, and most bricks far fewer.
constexpr std::size_t kMajorantMemo = 4096;

/// Where one worker keeps one set's particles until the set is joined: a first block of 256 KiB,
/// then blocks that double from 2 MiB to 32 MiB (a part larger than a block gets its own), those
/// of 2 MiB and more advised to huge pages. Faulting in the parts 4 KiB at a time took a fifth of
/// the generation when each was a vector of its own; and with a set's parts in blocks of their
/// own, joining the set frees them, so the peak stays one copy of the sets and a part.
class ParticleArena {
public:
  Particle* take(std::size_t count) {
    if (count == 0) return nullptr;
    if (blocks_.empty() || used_ + count > capacity_) {
      // The first block small (a set of a small scene stays small), every later one a huge page
      // or more: a worker's part of a large set then faults in 2 MiB at a time.
      capacity_ =
          blocks_.empty() ? std::max(count, kSmallest) : std::max(count, std::clamp(2 * capacity_, kHuge, kLargest));
      const std::size_t bytes = capacity_ * sizeof(Particle);
      constexpr std::size_t kAlign = std::size_t{2} << 20;
      void* block = std::aligned_alloc(kAlign, (bytes + kAlign - 1) / kAlign * kAlign);
      if (!block) throw std::bad_alloc();
      blocks_.emplace_back(static_cast<Particle*>(block));
      if (bytes >= (std::size_t{2} << 20)) adviseHugePages(block, bytes);
      used_ = 0;
    }
    Particle* at = blocks_.back().get() + used_;
    used_ += count;
    return at;
  }
  /// Room for `more` particles right after the part [*begin, *begin + count), the last one
  /// taken or extended: where the block has no room, the part moves to a new block first (a
  /// part's particles stay contiguous, as joinSet copies them).
  Particle* extend(Particle*& begin, std::size_t count, std::size_t more) {
    if (count == 0) {
      begin = take(more);
      return begin;
    }
    if (used_ + more <= capacity_) {
      used_ += more;
      return begin + count;
    }
    const Particle* old = begin;
    begin = take(count + more);
    std::memcpy(static_cast<void*>(begin), old, count * sizeof(Particle));
    return begin + count;
  }
  void release() {
    blocks_.clear();
    used_ = capacity_ = 0;
  }

private:
  static constexpr std::size_t kSmallest = (std::size_t{256} << 10) / sizeof(Particle);
  static constexpr std::size_t kHuge = (std::size_t{2} << 20) / sizeof(Particle);
  static constexpr std::size_t kLargest = (std::size_t{32} << 20) / sizeof(Particle);
  struct Free {
    void operator()(Particle* p) const { std::free(p); }
  };
  std::vector<std::unique_ptr<Particle, Free>> blocks_;
  std::size_t used_ = 0, capacity_ = 0;
};

constexpr std::uint32_t kNoNormal = particles::kNoNormalCode; // snorm8 -128: the spare code for -1
static_assert(sizeof(Particle) == 4 * sizeof(float) && offsetof(Particle, attributes) == 3 * sizeof(float),
              "cellParticles writes a particle as four floats");

} // namespace

std::uint32_t packParticleAttributes(std::uint32_t scalarCode, const std::optional<glm::vec3>& unitNormal) {
  const std::uint32_t normal = unitNormal ? encodeOctahedral(*unitNormal) : kNoNormal;
  return (scalarCode & 0xffffu) | (normal << 16);
}

std::uint32_t particleScalarCode(std::uint32_t attributes) { return attributes & 0xffffu; }

std::optional<glm::vec3> particleNormal(std::uint32_t attributes) {
  const auto x8 = static_cast<std::int8_t>(static_cast<std::uint8_t>(attributes >> 16));
  const auto y8 = static_cast<std::int8_t>(static_cast<std::uint8_t>(attributes >> 24));
  if (x8 == -128) return std::nullopt;
  glm::vec3 v(static_cast<float>(x8) / 127.0f, static_cast<float>(y8) / 127.0f, 0.0f);
  v.z = 1.0f - std::abs(v.x) - std::abs(v.y);
  if (v.z < 0.0f) {
    const float ox = (1.0f - std::abs(v.y)) * (v.x >= 0.0f ? 1.0f : -1.0f);
    const float oy = (1.0f - std::abs(v.x)) * (v.y >= 0.0f ? 1.0f : -1.0f);
    v.x = ox;
    v.y = oy;
  }
  return glm::normalize(v);
}

ParticleSet generateParticles(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                              const BrickOccupancy& occupancy, int ensemble, const ParticleGenerationSettings& settings) {
  const particles::GenerationPlan plan = particles::makeGenerationPlan(
      bricks.source(), step, layers, occupancy, settings.radius, settings.maxPerCell, settings.maxParticles);
  return particles::generateSet(bricks, step, plan, ensemble, settings.seed, settings.threads);
}

namespace particles {

namespace {

/// One set's particles of one unit, in the worker's arena of the set until the set is joined.
struct Part {
  Particle* particles = nullptr;
  std::size_t count = 0;
  std::int64_t candidates = 0;
  std::int64_t cappedCells = 0;
};

/// One occupied brick of one layer: the generator's unit of work.
struct Unit {
  std::uint32_t layer;
  Index3 brick;
  std::vector<Part> parts; // one per set
};

/// A remembered majorantOf(lo, hi): valid for the unit whose stamp it carries (a unit's memo
/// depends on its layer's TF). Stamps instead of clearing the kMajorantMemo entries per brick.
struct MajorantMemo {
  std::uint32_t lo = 0, hi = 0; // the range's float bits
  std::uint32_t stamp = 0;      // 0: never filled
  bool nonZero = false;
  std::uint32_t distinct = 0;   // where nonZero: the majorant's place in WorkerScratch::distinct
};

/// One busy cell's count draw in a batch of drawBusyCells.
struct CellDraw {
  std::uint32_t examined;     // candidates (the count, at most maxCandidates)
  std::uint32_t firstCounter; // the stream's counter of the first candidate's first uniform
  bool overCandidates;        // the count passed maxCandidates
};

/// What one worker keeps between units (nothing is allocated once it is big enough).
struct WorkerScratch {
  std::vector<MajorantMemo> memo; // kMajorantMemo entries
  std::uint32_t memoStamp = 0;    // the current unit's
  std::vector<ParticleArena>* arenas = nullptr; // the worker's, one per set
  std::vector<float> padded, lo, hi;
  CellRangeScratch ranges;
  std::vector<CellMajorant> distinct;   // the brick's distinct non-zero majorants
  std::vector<std::uint32_t> majorant;  // per occupied cell with a non-zero majorant: its place in distinct
  std::vector<glm::vec3> corners;       // theirs (cellCorner)
  std::vector<std::uint32_t> keyPrefix; // theirs: the set-independent half of cellKey
  std::vector<float> zeroBelow;         // theirs: PoissonSampler::zeroBelow
  std::vector<std::uint32_t> busy, keys; // one set's cells that draw candidates, and their keys
  std::vector<float> firstUniforms;      // and their streams' first uniforms
  // One batch of drawBusyCells: its cells' count draws, its candidates' streams (key, counter,
  // cell corner), points, thinning uniforms and samples.
  std::vector<CellDraw> cellDraws;
  ScratchVector<std::uint32_t> candidateKeys, candidateCounters;
  ScratchVector<float> candidateCorners, candidatePoints, candidateKeep, candidateValues;
  ScratchVector<float> candidateMajorants;      // their cells' sigmaMax (NaN where it overflowed)
  ScratchVector<std::uint32_t> candidateCells;  // their cells' places in the batch
  ScratchVector<std::uint8_t> candidateAnswers; // thinningAnswers, then keepCandidate's where it was 2
  std::vector<ScratchVector<float>> setPoints,
      setValues; // each set's kept particles (index space) before packing, where voxels are missing
  ScratchVector<float> keptPoints, keptValues; // a batch's kept particles before packing, where none is
  std::vector<float> normals;
  std::vector<std::uint8_t> hasNormal;
};

/// The brick of the unit in hand: its voxels (in the worker's scratch) and how they are read.
struct BrickInHand {
  const LayerPlan* layer = nullptr;
  PaddedBrickView view;
  NormalBatch batch; // the same voxels for the SIMD kernels
  ParticlePacking pack;
  bool anyMissing = false; // any NaN voxel: the SIMD kernels (all-valid branch only) do not apply
  float valueLo = 0.0f, valueHi = 0.0f; // the occupied cells' value range
};

/// One generateSets call: the plan, the sets and their RNG keys.
struct SetsJob {
  BrickCache& bricks;
  std::int64_t step;
  const GenerationPlan& plan;
  std::uint32_t firstEnsemble;
  std::size_t sets;
  std::uint32_t seed;
};

std::vector<Unit> makeUnits(const GenerationPlan& plan) {
  std::vector<Unit> units;
  for (std::size_t l = 0; l < plan.layers.size(); ++l)
    for (const Index3& b : plan.layers[l].bricks) units.push_back({static_cast<std::uint32_t>(l), b, {}});
  return units;
}

/// Loads the unit's padded brick and lists its cells that can draw particles (a non-zero
/// majorant), with their majorants, corners and key prefixes; false where there are none.
bool loadBrickCells(const SetsJob& job, const Unit& unit, WorkerScratch& scratch, BrickInHand& brick) {
  const GenerationPlan& plan = job.plan;
  const LayerPlan& layer = plan.layers[unit.layer];
  loadPaddedBrick(job.bricks, job.step, plan, layer, unit.brick, scratch.padded.data());
  const Index3 begin = plan.brickGrid.voxelBegin(unit.brick), end = plan.brickGrid.voxelEnd(unit.brick);
  const Index3 origin{begin[0] - kPadding, begin[1] - kPadding, begin[2] - kPadding};
  brick.layer = &layer;
  brick.view = PaddedBrickView{scratch.padded.data(), origin, plan.paddedEdge()};
  const int size[3] = {static_cast<int>(end[0] - begin[0]), static_cast<int>(end[1] - begin[1]),
                       static_cast<int>(end[2] - begin[2])};
  const std::size_t cellCount = static_cast<std::size_t>(size[0]) * static_cast<std::size_t>(size[1]) *
                                static_cast<std::size_t>(size[2]);
  scratch.lo.resize(cellCount);
  scratch.hi.resize(cellCount);
  cellRanges(scratch.padded.data(), plan.paddedEdge(), size, scratch.ranges, scratch.lo.data(), scratch.hi.data());
  if (++scratch.memoStamp == 0) { // wrapped: forget every entry once
    for (MajorantMemo& m : scratch.memo) m.stamp = 0;
    scratch.memoStamp = 1;
  }
  scratch.distinct.clear();
  scratch.majorant.clear();
  scratch.corners.clear();
  scratch.keyPrefix.clear();
  scratch.zeroBelow.clear();
  float valueLo = std::numeric_limits<float>::infinity(), valueHi = -valueLo;
  std::size_t c = 0;
  for (std::int64_t z = begin[2]; z < end[2]; ++z)
    for (std::int64_t y = begin[1]; y < end[1]; ++y)
      for (std::int64_t x = begin[0]; x < end[0]; ++x, ++c) {
        if (!(scratch.lo[c] <= scratch.hi[c])) continue; // no valid voxel
        // majorantOf is a function of (lo, hi) alone, and a brick's cells repeat a few pairs
        // (integer voxels above all): remembered per pair, direct-mapped.
        const auto loBits = std::bit_cast<std::uint32_t>(scratch.lo[c]),
                   hiBits = std::bit_cast<std::uint32_t>(scratch.hi[c]);
        MajorantMemo& memo = scratch.memo[pcgHash(loBits ^ pcgHash(hiBits)) & (kMajorantMemo - 1)];
        if (memo.stamp != scratch.memoStamp || memo.lo != loBits || memo.hi != hiBits) {
          memo.stamp = scratch.memoStamp;
          memo.lo = loBits;
          memo.hi = hiBits;
          CellMajorant m;
          memo.nonZero = majorantOf(scratch.lo[c], scratch.hi[c], plan, layer, m);
          memo.distinct = static_cast<std::uint32_t>(scratch.distinct.size());
          if (memo.nonZero) scratch.distinct.push_back(m);
        }
        if (!memo.nonZero) continue;
        const CellMajorant& m = scratch.distinct[memo.distinct];
        const Index3 cell{x, y, z};
        const std::uint64_t linear = cellLinear(cell, plan.dims);
        // cellKey's first two rounds: hashKey(a, b, ensemble, seed) = pcg(seed ^ pcg(ensemble ^ pcg(b ^ pcg(a)))).
        scratch.keyPrefix.push_back(pcgHash((static_cast<std::uint32_t>(linear >> 32) ^ (unit.layer << 24)) ^
                                            pcgHash(static_cast<std::uint32_t>(linear))));
        scratch.zeroBelow.push_back(m.count.zeroBelow());
        scratch.corners.push_back(cellCorner(cell));
        scratch.majorant.push_back(memo.distinct);
        valueLo = std::min(valueLo, scratch.lo[c]);
        valueHi = std::max(valueHi, scratch.hi[c]);
      }
  if (scratch.majorant.empty()) return false;
  brick.valueLo = valueLo;
  brick.valueHi = valueHi;
  brick.anyMissing = std::any_of(scratch.padded.begin(), scratch.padded.end(), [](float v) { return std::isnan(v); });
  brick.batch.voxels = scratch.padded.data();
  brick.batch.edge = plan.paddedEdge();
  for (int a = 0; a < 3; ++a) {
    brick.batch.origin[a] = origin[a];
    brick.batch.dims[a] = plan.dims[a];
  }
  std::memcpy(brick.batch.gradientToWorld, &plan.gradientToWorld[0][0], sizeof brick.batch.gradientToWorld);
  std::memcpy(brick.pack.worldFromIndex, &plan.worldFromIndex[0][0], sizeof brick.pack.worldFromIndex);
  brick.pack.low = layer.quantisation.low;
  brick.pack.scale = layer.quantisation.scale;
  return true;
}

/// The majorant of the brick's occupied cell i (in loadBrickCells' list).
const CellMajorant& cellMajorant(const WorkerScratch& scratch, std::size_t i) { return scratch.distinct[scratch.majorant[i]]; }

/// drawCandidates for the busy cells of one set of a brick without missing voxels, in passes
/// over batches of cells: each cell's count from its stream (scalar), its candidates' uniforms
/// from the same stream (SIMD lanes, candidateUniforms), their samples (SIMD gathers,
/// interpolateAt's all-valid branch operation for operation), then the thinning and the per-cell
/// cap in draw order. Same particles, same counts; the kept ones are appended to points (index
/// space, 3 floats each) and values.
void drawBusyCells(const GenerationPlan& plan, const BrickInHand& brick, const ExtinctionBounds& bounds,
                   std::size_t busy, WorkerScratch& scratch, Part& part, ParticleArena& arena) {
  ThinningBins thinning;
  thinning.low = bounds.lowBounds();
  thinning.high = bounds.highBounds();
  thinning.count = bounds.bins();
  thinning.lo = static_cast<float>(bounds.lo()); // the brick's float value range: exact
  thinning.hi = static_cast<float>(bounds.hi());
  thinning.invWidth = static_cast<float>(bounds.invWidth());
  for (int a = 0; a < 3; ++a) thinning.boxHigh[a] = plan.boxHigh[a];
  std::size_t k = 0;
  while (k < busy) {
    // A batch: cells until kCandidateBatch candidates (or the one cell that holds more).
    scratch.cellDraws.clear();
    const std::size_t first = k;
    std::size_t candidates = 0;
    for (; k < busy && (k == first || candidates < kCandidateBatch); ++k) {
      // An inversion count is its first uniform's, which cellsWithCandidates drew already.
      const PoissonSampler& sampler = cellMajorant(scratch, scratch.busy[k]).count;
      std::uint32_t n = 0, firstCounter = 1;
      if (sampler.inverts()) {
        n = sampler.inversionCount(scratch.firstUniforms[k]);
      } else {
        CounterTabledStream rng(scratch.keys[k]);
        n = sampler.draw(rng);
        firstCounter = rng.counter();
      }
      const std::uint32_t examined = std::min(n, plan.maxCandidates);
      scratch.cellDraws.push_back({examined, firstCounter, n > plan.maxCandidates});
      candidates += examined;
    }
    scratch.candidateKeys.resize(candidates);
    scratch.candidateCounters.resize(candidates);
    scratch.candidateCorners.resize(3 * candidates);
    scratch.candidatePoints.resize(3 * candidates);
    scratch.candidateKeep.resize(candidates);
    scratch.candidateValues.resize(candidates);
    scratch.candidateMajorants.resize(candidates);
    scratch.candidateCells.resize(candidates);
    scratch.candidateAnswers.resize(candidates);
    std::size_t c = 0;
    for (std::size_t b = first; b < k; ++b) {
      const CellDraw& draw = scratch.cellDraws[b - first];
      const std::uint32_t key = scratch.keys[b];
      const glm::vec3 corner = scratch.corners[scratch.busy[b]];
      // Per candidate four uniforms: x, y, z of the position, then the thinning test's.
      const CellMajorant& m = cellMajorant(scratch, scratch.busy[b]);
      const float sigmaMax = m.overflow ? std::numeric_limits<float>::quiet_NaN() : m.sigmaMax; // NaN: undecided
      for (std::uint32_t j = 0; j < draw.examined; ++j, ++c) {
        scratch.candidateMajorants[c] = sigmaMax;
        scratch.candidateCells[c] = static_cast<std::uint32_t>(b - first);
        scratch.candidateKeys[c] = key;
        scratch.candidateCounters[c] = draw.firstCounter + 4 * j;
        scratch.candidateCorners[3 * c] = corner.x;
        scratch.candidateCorners[3 * c + 1] = corner.y;
        scratch.candidateCorners[3 * c + 2] = corner.z;
      }
    }
    candidateUniforms(scratch.candidateKeys.data(), scratch.candidateCounters.data(), scratch.candidateCorners.data(),
                      candidates, scratch.candidatePoints.data(), scratch.candidateKeep.data());
    cellSamples(brick.batch, scratch.candidatePoints.data(), candidates, scratch.candidateValues.data());
    // The thinning in SIMD lanes: the bounds' answers (the rare undecided ones then by
    // keepCandidate), and the kept candidates of every cell that cannot reach maxPerCell
    // compacted in runs; a cell that can (more candidates than maxPerCell) takes the scalar
    // loop of drawCandidates for its cap. The tests' answers as branches were mispredicted
    // about as often as taken.
    thinningAnswers(thinning, scratch.candidatePoints.data(), scratch.candidateKeep.data(),
                    scratch.candidateValues.data(), scratch.candidateMajorants.data(), candidates,
                    scratch.candidateAnswers.data());
    std::uint8_t* answers = scratch.candidateAnswers.data();
    for (std::size_t i = 0; i < candidates; ++i) {
      const void* at = std::memchr(answers + i, 2, candidates - i);
      if (at == nullptr) break;
      i = static_cast<std::size_t>(static_cast<const std::uint8_t*>(at) - answers);
      const CellMajorant& m = cellMajorant(scratch, scratch.busy[first + scratch.candidateCells[i]]);
      answers[i] =
          keepCandidate(scratch.candidateKeep[i], CellSample{scratch.candidateValues[i], 1.0f}, m, *brick.layer->tf)
              ? 1
              : 0;
    }
    ScratchVector<float>& points = scratch.keptPoints;
    ScratchVector<float>& values = scratch.keptValues;
    values.resize(candidates);
    points.resize(3 * candidates);
    std::size_t kept = 0;
    auto compactRun = [&](std::size_t from, std::size_t to) {
      kept +=
          compactKept(scratch.candidateAnswers.data() + from, scratch.candidatePoints.data() + 3 * from,
                      scratch.candidateValues.data() + from, to - from, points.data() + 3 * kept, values.data() + kept);
    };
    std::size_t runBegin = 0;
    c = 0;
    for (std::size_t b = first; b < k; ++b) {
      const CellDraw& draw = scratch.cellDraws[b - first];
      if (draw.examined <= plan.maxPerCell) { // joins the run: never capped here
        c += draw.examined;
        part.candidates += draw.examined;
        part.cappedCells += draw.overCandidates ? 1 : 0;
        continue;
      }
      compactRun(runBegin, c);
      std::uint32_t cellKept = 0, examined = draw.examined;
      bool capped = draw.overCandidates;
      for (std::uint32_t j = 0; j < draw.examined; ++j) {
        if (scratch.candidateAnswers[c + j] == 0) continue;
        if (cellKept == plan.maxPerCell) {
          capped = true;
          examined = j + 1;
          break;
        }
        ++cellKept;
        values[kept] = scratch.candidateValues[c + j];
        for (std::size_t a = 0; a < 3; ++a) points[3 * kept + a] = scratch.candidatePoints[3 * (c + j) + a];
        ++kept;
      }
      c += draw.examined;
      runBegin = c;
      part.candidates += examined;
      part.cappedCells += capped ? 1 : 0;
    }
    compactRun(runBegin, c);
    // Packed into the set's arena batch by batch, while the points are in cache; the part
    // stays contiguous (ParticleArena::extend).
    Particle* out = arena.extend(part.particles, part.count, kept);
    cellParticles(brick.batch, brick.pack, points.data(), values.data(), kept, reinterpret_cast<float*>(out));
    part.count += kept;
  }
}

/// drawCell for the cells [block, block + blockCells) of the brick in set s, split in two: the
/// keys and first uniforms in SIMD lanes find the cells that draw candidates; only those run
/// the scalar draws, from the same stream. The kept particles go to the set's arena (no voxel
/// missing) or to its points and values (packPart).
void drawSetBlock(const SetsJob& job, const BrickInHand& brick, const ExtinctionBounds& bounds, std::size_t block,
                  std::size_t blockCells, std::size_t s, WorkerScratch& scratch, Part& part) {
  ScratchVector<float>& points = scratch.setPoints[s];
  ScratchVector<float>& values = scratch.setValues[s];
  auto emit = [&](const glm::vec3& p, float value) {
    points.insert(points.end(), {p.x, p.y, p.z});
    values.push_back(value);
  };
  const std::uint32_t e = job.firstEnsemble + static_cast<std::uint32_t>(s);
  const std::size_t busy =
      cellsWithCandidates(scratch.keyPrefix.data() + block, scratch.zeroBelow.data() + block, blockCells, e, job.seed,
                          scratch.busy.data(), scratch.keys.data(), scratch.firstUniforms.data());
  for (std::size_t k = 0; k < busy; ++k) scratch.busy[k] += static_cast<std::uint32_t>(block);
  if (!brick.anyMissing) {
    drawBusyCells(job.plan, brick, bounds, busy, scratch, part, (*scratch.arenas)[s]);
    return;
  }
  for (std::size_t k = 0; k < busy; ++k) {
    const std::size_t i = scratch.busy[k];
    const CellMajorant& m = cellMajorant(scratch, i);
    CounterTabledStream rng(scratch.keys[k]);
    const CellCounts counts = drawCandidates(
        brick.view, scratch.corners[i], rng, m, job.plan,
        [&](float uKeep, const CellSample& sample) { return bounds.keep(uKeep, sample, m); }, emit);
    part.candidates += counts.candidates;
    part.cappedCells += counts.capped ? 1 : 0;
  }
}

/// Set s's kept particles of a brick with missing voxels: their normals, then packed into the
/// set's arena with their world positions (a brick without them packs batch by batch in
/// drawBusyCells).
void packPart(const SetsJob& job, const BrickInHand& brick, std::size_t s, WorkerScratch& scratch, Part& part) {
  const GenerationPlan& plan = job.plan;
  const ScratchVector<float>& points = scratch.setPoints[s];
  const ScratchVector<float>& values = scratch.setValues[s];
  const std::size_t kept = values.size();
  Particle* out = (*scratch.arenas)[s].take(kept);
  part.particles = out;
  part.count = kept;
  const ScalarQuantisation& quantisation = brick.layer->quantisation;
  scratch.normals.resize(3 * kept);
  scratch.hasNormal.resize(kept);
  for (std::size_t k = 0; k < kept; ++k) {
    glm::vec3 n(0.0f);
    const glm::vec3 p(points[3 * k], points[3 * k + 1], points[3 * k + 2]);
    scratch.hasNormal[k] = worldNormalAt(brick.view, p, values[k], plan.dims, plan.gradientToWorld, n) ? 1 : 0;
    for (int a = 0; a < 3; ++a) scratch.normals[3 * k + static_cast<std::size_t>(a)] = n[a];
  }
  for (std::size_t k = 0; k < kept; ++k) {
    const glm::vec3 p(points[3 * k], points[3 * k + 1], points[3 * k + 2]);
    const glm::vec3 n(scratch.normals[3 * k], scratch.normals[3 * k + 1], scratch.normals[3 * k + 2]);
    out[k] = {glm::vec3(plan.worldFromIndex * glm::vec4(p, 1.0f)),
              packParticleAttributes(quantisation.encode(values[k]), scratch.hasNormal[k] ? std::optional(n) : std::nullopt)};
  }
}

/// One brick of one layer for every set: its voxels, cell ranges and majorants are found once
/// and drawn from `sets` times (each set's cells keyed by its own index, so every set is the
/// one generateSet would make alone).
void runUnit(const SetsJob& job, Unit& unit, WorkerScratch& scratch) {
  unit.parts.assign(job.sets, {});
  BrickInHand brick;
  if (!loadBrickCells(job, unit, scratch, brick)) return;
  const std::size_t cells = scratch.majorant.size();
  // About 64 cells a bin and at most 1024 bins: the table costs little beside the draws.
  const ExtinctionBounds bounds(*brick.layer->tf, brick.valueLo, brick.valueHi,
                                static_cast<int>(std::clamp<std::size_t>(cells / 64, 16, 1024)));
  const std::size_t room = std::min(cells, kCellBlock) + cellKeyLanes();
  scratch.busy.resize(room);
  scratch.keys.resize(room);
  scratch.firstUniforms.resize(room);
  scratch.setPoints.resize(job.sets);
  scratch.setValues.resize(job.sets);
  for (std::size_t s = 0; s < job.sets; ++s) {
    scratch.setPoints[s].clear();
    scratch.setValues[s].clear();
  }
  // Block by block of cells, every set: a block's majorants, corners and keys stay in cache
  // while the sets draw from them (set by set over the whole brick, they were read from
  // memory once per set). Each set's particles still come in its cells' order.
  for (std::size_t block = 0; block < cells; block += kCellBlock)
    for (std::size_t s = 0; s < job.sets; ++s)
      drawSetBlock(job, brick, bounds, block, std::min(kCellBlock, cells - block), s, scratch, unit.parts[s]);
  if (brick.anyMissing) // the all-valid path packed its batches as it drew them
    for (std::size_t s = 0; s < job.sets; ++s) packPart(job, brick, s, scratch, unit.parts[s]);
}

/// Runs the units on the workers; returns how many were taken (always a prefix of them). A
/// thread stops taking once the finished units hold more than maxParticles in every set: each
/// set's first maxParticles particles then lie inside the taken prefix (its finished part alone
/// holds more), whichever units finished.
std::size_t generateUnits(const SetsJob& job, std::vector<Unit>& units, std::vector<std::vector<ParticleArena>>& arenas,
                          int workers) {
  std::atomic<std::size_t> next{0};
  std::vector<std::atomic<std::int64_t>> finished(job.sets);
  for (auto& f : finished) f = 0;
  auto allFull = [&] {
    for (const auto& f : finished)
      if (f.load() <= job.plan.maxParticles) return false;
    return true;
  };
  runWorkers(workers, [&](int worker, const std::atomic<bool>& failed) {
    WorkerScratch scratch;
    scratch.memo.resize(kMajorantMemo);
    scratch.arenas = &arenas[static_cast<std::size_t>(worker)];
    scratch.padded.resize(job.plan.paddedVoxels() + 1); // NormalBatch: one float of room past the brick
    while (!failed && !allFull()) {
      const std::size_t u = next++;
      if (u >= units.size()) break;
      runUnit(job, units[u], scratch);
      for (std::size_t s = 0; s < job.sets; ++s) finished[s] += static_cast<std::int64_t>(units[u].parts[s].count);
    }
  });
  return std::min(next.load(), units.size());
}

/// Set s from the taken units' parts, in unit order, cut at maxParticles; frees the set's arenas.
void joinSet(const GenerationPlan& plan, std::vector<Unit>& units, std::size_t taken,
             std::vector<std::vector<ParticleArena>>& arenas, std::size_t s, ParticleSet& set) {
  std::int64_t total = 0;
  for (std::size_t u = 0; u < taken; ++u) total += static_cast<std::int64_t>(units[u].parts[s].count);
  set.capReached = total > plan.maxParticles;
  set.particles.reserve(static_cast<std::size_t>(std::min(total, plan.maxParticles)));
  adviseHugePages(set.particles.data(), set.particles.capacity() * sizeof(Particle));
  populatePages(set.particles.data(), set.particles.capacity() * sizeof(Particle));
  set.layerBegin.assign(plan.layers.size() + 1, 0);
  std::size_t u = 0;
  for (std::size_t l = 0; l < plan.layers.size(); ++l) {
    set.layerBegin[l] = static_cast<std::int64_t>(set.particles.size());
    set.quantisation.push_back(plan.layers[l].quantisation);
    for (; u < units.size() && units[u].layer == l; ++u) {
      // Units past the one that filled the set add nothing, not even to the statistics: which
      // of them were generated depends on the threads' timing.
      if (u >= taken || set.particles.size() >= static_cast<std::size_t>(plan.maxParticles)) continue;
      Part& part = units[u].parts[s];
      set.candidates += part.candidates;
      set.cappedCells += part.cappedCells;
      const auto room = static_cast<std::size_t>(plan.maxParticles) - set.particles.size();
      set.particles.insert(set.particles.end(), part.particles, part.particles + std::min(room, part.count));
    }
  }
  set.layerBegin.back() = static_cast<std::int64_t>(set.particles.size());
  for (std::vector<ParticleArena>& worker : arenas) worker[s].release(); // the set's peak is one copy, not two
}

} // namespace

ParticleSet generateSet(BrickCache& bricks, std::int64_t step, const GenerationPlan& plan, int ensemble, std::uint32_t seed,
                        int threadCount) {
  std::vector<ParticleSet> sets = generateSets(bricks, step, plan, ensemble, 1, seed, threadCount);
  return std::move(sets.front());
}

std::vector<ParticleSet> generateSets(BrickCache& bricks, std::int64_t step, const GenerationPlan& plan, int firstEnsemble,
                                      int count, std::uint32_t seed, int threadCount) {
  if (firstEnsemble < 0) throw RequestError("particle set index must be >= 0");
  if (count < 1) throw RequestError("at least one particle set must be generated");
  if (threadCount < 0) throw RequestError("threads must be >= 0");
  const SetsJob job{bricks, step, plan, static_cast<std::uint32_t>(firstEnsemble), static_cast<std::size_t>(count), seed};
  std::vector<Unit> units = makeUnits(plan);
  const int workers = workerCount(threadCount, static_cast<long long>(units.size()));
  std::vector<std::vector<ParticleArena>> arenas(static_cast<std::size_t>(workers));
  for (std::vector<ParticleArena>& worker : arenas) worker.resize(job.sets);
  const std::size_t taken = generateUnits(job, units, arenas, workers);
  // Each set is joined on its own (a worker's alone), in unit order.
  std::vector<ParticleSet> out(job.sets);
  std::atomic<std::size_t> nextSet{0};
  runWorkers(workerCount(threadCount, static_cast<long long>(job.sets)), [&](int, const std::atomic<bool>& failed) {
    for (std::size_t s = nextSet++; s < job.sets && !failed; s = nextSet++) joinSet(plan, units, taken, arenas, s, out[s]);
  });
  return out;
}

} // namespace particles

} // namespace apbr::renderer
