#include "apbr/renderer/zarr_store.hpp"

#include "core/parallel.hpp"

#include "apbr/renderer/errors.hpp"
#include "store/blosc_codec.hpp"
#include "store/box_mean.hpp"
#include "store/file_io.hpp"
#include "store/store_layout.hpp"
#include "store/value_range.hpp"
#include "store/zarr_array.hpp"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <atomic>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <exception>
#include <limits>
#include <mutex>
#include <random>
#include <thread>

#include <fcntl.h>

namespace apbr::renderer {

// Chunks hold the host's bytes as they are, and every dtype we write is little-endian.
static_assert(std::endian::native == std::endian::little, "the store writes little-endian chunks from host memory");
static_assert(sizeof(glm::vec3) == 12 && sizeof(glm::uvec3) == 12, "mesh arrays are written straight from memory");

Compressor parseCompressorName(const std::string& name) {
  if (name == "none") return Compressor::None;
  if (name == "lz4") return Compressor::BloscLz4;
  if (name == "zstd") return Compressor::BloscZstd;
  throw RequestError("unknown compressor '" + name + "' (expected none, lz4 or zstd)");
}

namespace {

namespace fs = std::filesystem;

/// Upper bound on compression threads; each holds two brick buffers (2 MiB at B = 64, float32).
constexpr int maxWriterThreads = 64;

std::string randomSuffix() {
  std::random_device rd;
  const std::uint64_t bits = (static_cast<std::uint64_t>(rd()) << 32) ^ rd();
  char text[17];
  std::snprintf(text, sizeof text, "%016llx", static_cast<unsigned long long>(bits));
  return text;
}

void makeDirectory(const fs::path& dir) {
  std::error_code ec;
  if (!fs::create_directory(dir, ec) || ec)
    throw DataError("cannot create directory '" + dir.string() + "': " + (ec ? ec.message() : "it already exists"));
}

void writeGroup(const fs::path& dir) {
  makeDirectory(dir);
  store::writeJsonFile(dir / ".zgroup", {{"zarr_format", 2}});
}

nlohmann::json fillValueJson(ScalarType type) {
  // Zarr v2 spells float NaN as the string "NaN"; JSON has no NaN literal.
  return type == ScalarType::Float32 ? nlohmann::json("NaN") : nlohmann::json(0);
}

/// The temporary directory a writer fills; removed with everything in it unless released.
class PartialDirectory {
public:
  explicit PartialDirectory(const fs::path& target) {
    // A few tries only: a collision of 64 random bits means something else is wrong.
    for (int attempt = 0; attempt < 8 && path_.empty(); ++attempt) {
      fs::path candidate = target;
      candidate += ".partial-" + randomSuffix();
      std::error_code ec;
      if (fs::create_directory(candidate, ec)) path_ = candidate;
      else if (ec) throw DataError("cannot create directory '" + candidate.string() + "': " + ec.message());
    }
    if (path_.empty()) throw DataError("cannot create a temporary directory next to '" + target.string() + "'");
  }
  ~PartialDirectory() {
    if (path_.empty()) return;
    std::error_code ignored; // a destructor cannot report; the worst case is a visible .partial- dir
    fs::remove_all(path_, ignored);
  }
  PartialDirectory(const PartialDirectory&) = delete;
  PartialDirectory& operator=(const PartialDirectory&) = delete;
  const fs::path& path() const { return path_; }
  void release() { path_.clear(); }

private:
  fs::path path_;
};

/// Per-thread buffers: one brick as stored and, when compressing, its worst-case Blosc output.
struct WorkerBuffers {
  std::vector<std::byte> brick;
  std::vector<std::byte> checked; // the brick behind its CRC-32 (StoreWriteOptions::checksums)
  std::vector<std::byte> packed;
  store::ValueRange range;
  std::vector<std::int64_t> counts; // value_counts of the step so far (integer fields)
};

/// Counts `count` stored voxels of an integer type into `counts` (store::valueCodes entries).
void countCodes(ScalarType type, const std::byte* data, std::size_t count, std::vector<std::int64_t>& counts) {
  if (type == ScalarType::UInt8) {
    for (std::size_t i = 0; i < count; ++i) ++counts[static_cast<std::uint8_t>(data[i])];
    return;
  }
  for (std::size_t i = 0; i < count; ++i) {
    std::uint16_t v;
    std::memcpy(&v, data + 2 * i, 2);
    // int16: the two's-complement bits plus 32768 are the offset code.
    ++counts[type == ScalarType::Int16 ? static_cast<std::uint16_t>(v ^ 0x8000u) : v];
  }
}

/// Where the bricks of one level go while a step is written.
struct LevelTarget {
  int level = 0;
  Index3 dims{};
  fs::path dir;                     // the level's array directory
  std::vector<float>* ranges = nullptr; // level 0 measures its bricks; coarse levels merge children
};

/// A coarse level while a step is written: its running mean and its slab of B slices.
struct CoarseLevel {
  store::BoxMeanLevel mean;
  std::vector<std::byte> slab;
  LevelTarget target;
};

/// The brick ranges of a coarser level from those of the level above: a coarse brick covers the
/// (up to) 2 x 2 x 2 finer bricks 2b, 2b + 1 per axis, so its range is their union, and by
/// induction the range of every level-0 voxel under it.
std::vector<float> coarserRanges(const std::vector<float>& fine, const BrickGrid& fineGrid, const BrickGrid& coarseGrid) {
  const Index3 fineCounts = fineGrid.counts();
  std::vector<float> out(static_cast<std::size_t>(coarseGrid.count()) * 2);
  for (std::int64_t i = 0; i < coarseGrid.count(); ++i) {
    const Index3 b = coarseGrid.fromLinear(i);
    store::ValueRange range;
    for (std::int64_t z = 2 * b[2]; z < std::min(2 * b[2] + 2, fineCounts[2]); ++z)
      for (std::int64_t y = 2 * b[1]; y < std::min(2 * b[1] + 2, fineCounts[1]); ++y)
        for (std::int64_t x = 2 * b[0]; x < std::min(2 * b[0] + 2, fineCounts[0]); ++x) {
          const auto at = static_cast<std::size_t>(fineGrid.linear({x, y, z}) * 2);
          if (fine[at] != fine[at]) continue; // all missing
          range.merge({fine[at], fine[at + 1]});
        }
    const BrickRange r = range.toBrickRange();
    out[static_cast<std::size_t>(i) * 2] = r.min;
    out[static_cast<std::size_t>(i) * 2 + 1] = r.max;
  }
  return out;
}

fs::path normalisedTarget(fs::path path) {
  path = path.lexically_normal();
  if (!path.has_filename()) path = path.parent_path(); // "out.zarr/" names the directory out.zarr
  if (path.empty()) throw RequestError("empty store path");
  return path;
}

} // namespace

struct ZarrStoreWriter::Impl {
  Impl(fs::path target, DatasetInfo dataset, StoreWriteOptions writeOptions)
      : path(normalisedTarget(std::move(target))), info(std::move(dataset)), options(std::move(writeOptions)),
        partial(validated(path, info, options)) {}

  /// Validates everything before the temporary directory exists, so a bad request leaves nothing.
  static const fs::path& validated(const fs::path& target, DatasetInfo& dataset, const StoreWriteOptions& opts) {
    // Value ranges are recomputed; given ones (NaN, say) must not fail validation.
    for (FieldInfo& f : dataset.fields) f.valueMin = f.valueMax = 0.0;
    // Meshes come from addMesh(); listing one that is never written would leave the store lying.
    dataset.meshes.clear();
    if (const std::string problem = store::datasetInfoProblem(dataset); !problem.empty())
      throw RequestError("cannot write store '" + target.string() + "': " + problem);
    try {
      nlohmann::json j = dataset;
      (void)j.get<DatasetInfo>(); // what the reader will parse must parse
    } catch (const DataError& e) {
      throw RequestError("cannot write store '" + target.string() + "': " + e.what());
    }
    if (opts.compressionLevel < 0 || opts.compressionLevel > 9)
      throw RequestError("compression level " + std::to_string(opts.compressionLevel) + " is not in [0, 9]");
    if (opts.threads < 0) throw RequestError("thread count must not be negative");
    store::requireBloscCodec(opts.compressor);
    std::error_code ec;
    if (fs::exists(target, ec)) throw RequestError("store '" + target.string() + "' already exists; not overwriting it");
    const fs::path parent = target.parent_path().empty() ? fs::path(".") : target.parent_path();
    if (!fs::is_directory(parent, ec)) throw RequestError("directory '" + parent.string() + "' does not exist");
    return target;
  }

  std::size_t slot(std::size_t field, std::int64_t step) const {
    return field * static_cast<std::size_t>(info.stepCount()) + static_cast<std::size_t>(step);
  }

  int threadCount(std::int64_t bricksPerSlab) const {
    int n = options.threads > 0 ? options.threads : static_cast<int>(std::thread::hardware_concurrency());
    n = std::clamp(n, 1, maxWriterThreads);
    return static_cast<int>(std::min<std::int64_t>(n, bricksPerSlab));
  }

  fs::path levelDir(const FieldInfo& f, int level) const { return partial.path() / f.name / store::levelName(level); }
  fs::path countDir(const FieldInfo& f) const { return partial.path() / store::valueCountGroup / f.name; }
  fs::path rangeDir(const FieldInfo& f, int level) const {
    return partial.path() / store::brickRangeGroup / f.name / store::levelName(level);
  }

  void writeSkeleton() {
    const fs::path& root = partial.path();
    store::writeJsonFile(root / ".zgroup", {{"zarr_format", 2}});
    const std::int64_t b = info.brickSize;
    writeGroup(root / store::brickRangeGroup);
    writeGroup(root / store::meshGroup);
    writeGroup(root / store::valueCountGroup);
    for (const FieldInfo& f : info.fields) {
      if (const std::int64_t codes = store::valueCodes(f.type); codes > 0) {
        makeDirectory(countDir(f));
        store::writeJsonFile(countDir(f) / ".zarray", store::zarrArrayJson({info.stepCount(), codes}, {1, codes}, "<i8",
                                                                           0, Compressor::None, 0));
      }
      writeGroup(root / f.name);
      store::writeJsonFile(root / f.name / ".zattrs", store::multiscalesAttributes(info, f.name, levelCount));
      writeGroup(root / store::brickRangeGroup / f.name);
      for (int level = 0; level < levelCount; ++level) {
        const Index3 d = levelDims(info.grid.dims, level);
        const Index3 counts = levelBrickGrid(info, level).counts();
        makeDirectory(levelDir(f, level));
        store::writeJsonFile(levelDir(f, level) / ".zarray",
                             store::zarrArrayJson({info.stepCount(), d[2], d[1], d[0]}, {1, b, b, b}, zarrDtype(f.type),
                                                  fillValueJson(f.type), options.compressor, options.compressionLevel,
                                                  options.checksums));
        makeDirectory(rangeDir(f, level));
        store::writeJsonFile(rangeDir(f, level) / ".zarray",
                             store::zarrArrayJson({info.stepCount(), counts[2], counts[1], counts[0], 2},
                                                  {1, counts[2], counts[1], counts[0], 2}, "<f4", "NaN", Compressor::None, 0));
      }
    }
  }

  /// Cuts, encodes and writes one brick of a slab of `target`'s level; level 0 also measures it.
  void encodeBrick(std::size_t field, std::int64_t step, const LevelTarget& target, std::int64_t bz, std::int64_t bx,
                   std::int64_t by, std::span<const std::byte> slab, std::int64_t slices, WorkerBuffers& w) {
    const FieldInfo& f = info.fields[field];
    const std::size_t bpv = bytesPerVoxel(f.type);
    const std::int64_t b = info.brickSize;
    const Index3& d = target.dims;
    const std::int64_t nx = std::min(b, d[0] - bx * b);
    const std::int64_t ny = std::min(b, d[1] - by * b);
    if (nx < b || ny < b || slices < b) {
      // Zarr edge chunks are full size, the part past the grid holding the fill value.
      if (f.type == ScalarType::Float32) {
        const float nan = std::numeric_limits<float>::quiet_NaN();
        for (std::size_t i = 0; i < w.brick.size(); i += 4) std::memcpy(w.brick.data() + i, &nan, 4);
      } else {
        std::fill(w.brick.begin(), w.brick.end(), std::byte{0});
      }
    }
    store::ValueRange range;
    for (std::int64_t z = 0; z < slices; ++z)
      for (std::int64_t y = 0; y < ny; ++y) {
        const std::byte* src = slab.data() + static_cast<std::size_t>((z * d[1] + by * b + y) * d[0] + bx * b) * bpv;
        std::memcpy(w.brick.data() + static_cast<std::size_t>((z * b + y) * b) * bpv, src, static_cast<std::size_t>(nx) * bpv);
        if (target.ranges) store::accumulateRange(f.type, src, static_cast<std::size_t>(nx), f.missingValue, range);
        if (target.ranges && !w.counts.empty()) countCodes(f.type, src, static_cast<std::size_t>(nx), w.counts);
      }
    if (target.ranges) {
      w.range.merge(range);
      const BrickRange r = range.toBrickRange();
      const Index3 counts = BrickGrid{d, b}.counts();
      const std::size_t at = static_cast<std::size_t>(((bz * counts[1] + by) * counts[0] + bx) * 2);
      (*target.ranges)[at] = r.min;
      (*target.ranges)[at + 1] = r.max;
    }

    std::span<const std::byte> encoded = w.brick;
    if (options.checksums) {
      store::prependChecksum(w.brick, w.checked);
      encoded = w.checked;
    }
    if (options.compressor != Compressor::None)
      encoded = std::span(w.packed).first(store::bloscCompress(options.compressor, options.compressionLevel, bpv, encoded, w.packed));
    const std::int64_t index[] = {step, bz, by, bx};
    store::writeFile(target.dir / store::chunkName(index, '.'), encoded, "chunk");
  }

  /// Encodes every brick of one slab of `target`'s level on up to `workers.size()` threads.
  void encodeSlab(std::size_t field, std::int64_t step, const LevelTarget& target, std::int64_t bz,
                  std::span<const std::byte> slab, std::int64_t slices, std::vector<WorkerBuffers>& workers) {
    const Index3 counts = BrickGrid{target.dims, info.brickSize}.counts();
    const std::int64_t bricks = counts[0] * counts[1];
    std::atomic<std::int64_t> next{0};
    runWorkers(static_cast<int>(workers.size()), [&](int worker, const std::atomic<bool>& failed) {
      WorkerBuffers& w = workers[static_cast<std::size_t>(worker)];
      while (!failed.load(std::memory_order_relaxed)) {
        const std::int64_t i = next.fetch_add(1);
        if (i >= bricks) return;
        encodeBrick(field, step, target, bz, i % counts[0], i / counts[0], slab, slices, w);
      }
    });
  }

  /// Takes the coarse slice `z` that level `levels[i]` just completed: into its slab (encoded when
  /// the slab is full or the level ends), and on into the next coarser level.
  void completeCoarseSlice(std::size_t field, std::int64_t step, std::vector<CoarseLevel>& levels, std::size_t i,
                           std::int64_t z, std::vector<WorkerBuffers>& workers) {
    CoarseLevel& c = levels[i];
    const FieldInfo& f = info.fields[field];
    const std::int64_t b = info.brickSize;
    const std::size_t sliceBytes = c.mean.sliceVoxels() * bytesPerVoxel(f.type);
    const std::int64_t inSlab = z % b;
    c.mean.storeSlice(f.type, f.missingValue,
                      std::span(c.slab).subspan(static_cast<std::size_t>(inSlab) * sliceBytes, sliceBytes));
    if (inSlab == b - 1 || z == c.target.dims[2] - 1)
      encodeSlab(field, step, c.target, z / b, std::span(c.slab).first(static_cast<std::size_t>(inSlab + 1) * sliceBytes),
                 inSlab + 1, workers);
    if (i + 1 < levels.size() && levels[i + 1].mean.addSums(z, c.mean.sums(), c.mean.counts()))
      completeCoarseSlice(field, step, levels, i + 1, z / 2, workers);
    c.mean.clear();
  }

  fs::path path;
  DatasetInfo info;
  StoreWriteOptions options;
  PartialDirectory partial;
  std::vector<bool> written;
  std::vector<store::ValueRange> fieldRanges;
  int levelCount = 1;
  std::int64_t voxelsWritten = 0;
  bool committed = false;
};

ZarrStoreWriter::ZarrStoreWriter(std::filesystem::path path, DatasetInfo info, StoreWriteOptions options)
    : impl_(std::make_unique<Impl>(std::move(path), std::move(info), std::move(options))) {
  impl_->written.assign(impl_->info.fields.size() * static_cast<std::size_t>(impl_->info.stepCount()), false);
  impl_->fieldRanges.resize(impl_->info.fields.size());
  const int full = fullLevelCount(impl_->info.grid.dims, impl_->info.brickSize);
  if (impl_->options.levels < 0) throw RequestError("the level count must not be negative");
  impl_->levelCount = impl_->options.levels == 0 ? full : std::min(impl_->options.levels, full);
  impl_->writeSkeleton(); // on a throw, impl_'s PartialDirectory removes what was written
}

ZarrStoreWriter::~ZarrStoreWriter() = default;

void ZarrStoreWriter::writeStep(std::size_t field, std::int64_t step, SlabReader& input) {
  Impl& s = *impl_;
  if (s.committed) throw RequestError("store '" + s.path.string() + "' is already committed");
  if (field >= s.info.fields.size()) throw RequestError("field index " + std::to_string(field) + " out of range");
  if (step < 0 || step >= s.info.stepCount()) throw RequestError("step " + std::to_string(step) + " out of range");
  const FieldInfo& f = s.info.fields[field];
  if (input.type() != f.type)
    throw RequestError("input for field '" + f.name + "' is " + std::string(scalarTypeName(input.type())) + ", the field is " +
                       std::string(scalarTypeName(f.type)));
  const Index3& d = s.info.grid.dims;
  if (const Index3 given = input.dims(); given != d)
    throw RequestError("input for field '" + f.name + "' has dims " + store::formatShape({given.begin(), given.end()}) +
                       ", the grid is " + store::formatShape({d.begin(), d.end()}));
  if (s.written[s.slot(field, step)])
    throw RequestError("field '" + f.name + "' step " + std::to_string(step) + " was already written");

  const std::int64_t b = s.info.brickSize;
  const std::size_t bpv = bytesPerVoxel(f.type);
  const Index3 counts = s.info.brickGrid().counts();
  const std::size_t sliceBytes = static_cast<std::size_t>(d[0] * d[1]) * bpv;
  // Memory bound of a step: this one slab of B slices, one slab and one slice of sums and counts
  // per coarse level (below), plus three bricks per worker thread.
  std::vector<std::byte> slab(sliceBytes * static_cast<std::size_t>(std::min(b, d[2])));
  std::vector<WorkerBuffers> workers(static_cast<std::size_t>(s.threadCount(counts[0] * counts[1])));
  const std::size_t brickBytes = static_cast<std::size_t>(b * b * b) * bpv;
  for (WorkerBuffers& w : workers) {
    w.brick.resize(brickBytes);
    const std::size_t encodedBytes = brickBytes + (s.options.checksums ? store::checksumBytes : 0);
    if (s.options.checksums) w.checked.resize(encodedBytes);
    if (s.options.compressor != Compressor::None) w.packed.resize(encodedBytes + store::bloscOverhead);
    w.counts.assign(static_cast<std::size_t>(store::valueCodes(f.type)), 0);
  }
  std::vector<float> ranges(static_cast<std::size_t>(s.info.brickGrid().count()) * 2);
  const LevelTarget full{0, d, s.levelDir(f, 0), &ranges};
  std::vector<CoarseLevel> coarse;
  coarse.reserve(static_cast<std::size_t>(s.levelCount - 1));
  for (int level = 1; level < s.levelCount; ++level) {
    store::BoxMeanLevel mean(levelDims(d, level - 1));
    const Index3 dims = mean.dims();
    std::vector<std::byte> levelSlab(mean.sliceVoxels() * bpv * static_cast<std::size_t>(std::min(b, dims[2])));
    coarse.push_back({std::move(mean), std::move(levelSlab), LevelTarget{level, dims, s.levelDir(f, level), nullptr}});
  }

  const std::int64_t total = s.info.grid.voxelCount() * static_cast<std::int64_t>(s.written.size());
  std::int64_t done = s.voxelsWritten;
  for (std::int64_t bz = 0; bz < counts[2]; ++bz) {
    const std::int64_t z0 = bz * b;
    const std::int64_t slices = std::min(b, d[2] - z0);
    const std::span<std::byte> part = std::span(slab).first(sliceBytes * static_cast<std::size_t>(slices));
    input.readSlab(z0, slices, part);
    s.encodeSlab(field, step, full, bz, part, slices, workers);
    for (std::int64_t z = 0; z < slices && !coarse.empty(); ++z)
      if (coarse[0].mean.addStored(z0 + z, part.subspan(static_cast<std::size_t>(z) * sliceBytes, sliceBytes), f.type,
                                   f.missingValue))
        s.completeCoarseSlice(field, step, coarse, 0, (z0 + z) / 2, workers);
    done += d[0] * d[1] * slices;
    if (s.options.progress) s.options.progress(done, total);
  }

  const std::int64_t index[] = {step, 0, 0, 0, 0};
  store::writeFile(s.rangeDir(f, 0) / store::chunkName(index, '.'), std::as_bytes(std::span(ranges)), "chunk");
  for (int level = 1; level < s.levelCount; ++level) {
    ranges = coarserRanges(ranges, levelBrickGrid(s.info, level - 1), levelBrickGrid(s.info, level));
    store::writeFile(s.rangeDir(f, level) / store::chunkName(index, '.'), std::as_bytes(std::span(ranges)), "chunk");
  }
  for (const WorkerBuffers& w : workers) s.fieldRanges[field].merge(w.range);
  if (store::valueCodes(f.type) > 0) {
    std::vector<std::int64_t> values(static_cast<std::size_t>(store::valueCodes(f.type)), 0);
    for (const WorkerBuffers& w : workers)
      for (std::size_t c = 0; c < values.size(); ++c) values[c] += w.counts[c];
    const std::int64_t at[] = {step, 0};
    store::writeFile(s.countDir(f) / store::chunkName(at, '.'), std::as_bytes(std::span(values)), "chunk");
  }
  s.voxelsWritten = done;
  s.written[s.slot(field, step)] = true;
}

void ZarrStoreWriter::addMesh(const TriangleMesh& mesh) {
  Impl& s = *impl_;
  if (s.committed) throw RequestError("store '" + s.path.string() + "' is already committed");
  const std::string what = "mesh '" + mesh.name + "'";
  if (!store::isSafeName(mesh.name)) throw RequestError(what + ": the name cannot be a directory name");
  for (const MeshInfo& m : s.info.meshes)
    if (m.name == mesh.name) throw RequestError(what + " was already added");
  if (mesh.positions.empty() || mesh.triangles.empty()) throw RequestError(what + " has no triangles");
  const auto vertices = static_cast<std::int64_t>(mesh.positions.size());
  const auto triangles = static_cast<std::int64_t>(mesh.triangles.size());
  if (vertices > store::maxMeshRows || triangles > store::maxMeshRows) throw RequestError(what + " is too large");
  for (const glm::uvec3& t : mesh.triangles)
    if (t.x >= mesh.positions.size() || t.y >= mesh.positions.size() || t.z >= mesh.positions.size())
      throw RequestError(what + " has a triangle index past its " + std::to_string(vertices) + " vertices");
  if (!(mesh.opacity >= 0.0f && mesh.opacity <= 1.0f)) throw RequestError(what + ": opacity must be in [0, 1]");
  for (int c = 0; c < 3; ++c)
    if (!std::isfinite(mesh.colour[c])) throw RequestError(what + ": colour must be finite");

  const fs::path dir = s.partial.path() / store::meshGroup / mesh.name;
  writeGroup(dir);
  const std::int64_t origin[] = {0, 0};
  makeDirectory(dir / "vertices");
  store::writeJsonFile(dir / "vertices" / ".zarray",
                       store::zarrArrayJson({vertices, 3}, {vertices, 3}, "<f4", "NaN", Compressor::None, 0));
  store::writeFile(dir / "vertices" / store::chunkName(origin, '.'), std::as_bytes(std::span(mesh.positions)), "chunk");
  makeDirectory(dir / "triangles");
  store::writeJsonFile(dir / "triangles" / ".zarray",
                       store::zarrArrayJson({triangles, 3}, {triangles, 3}, "<u4", 0, Compressor::None, 0));
  store::writeFile(dir / "triangles" / store::chunkName(origin, '.'), std::as_bytes(std::span(mesh.triangles)), "chunk");
  s.info.meshes.push_back(MeshInfo{mesh.name, mesh.colour, mesh.opacity});
}

void ZarrStoreWriter::commit() {
  Impl& s = *impl_;
  if (s.committed) throw RequestError("store '" + s.path.string() + "' is already committed");
  std::string missing;
  int listed = 0;
  for (std::size_t field = 0; field < s.info.fields.size(); ++field)
    for (std::int64_t step = 0; step < s.info.stepCount(); ++step)
      if (!s.written[s.slot(field, step)] && listed++ < 5)
        missing += (missing.empty() ? "" : ", ") + s.info.fields[field].name + " step " + std::to_string(step);
  if (listed > 0)
    throw RequestError("cannot commit store '" + s.path.string() + "': " + std::to_string(listed) +
                       " field steps were not written (" + missing + (listed > 5 ? ", ..." : "") + ")");

  for (std::size_t field = 0; field < s.info.fields.size(); ++field) {
    // A field without one valid voxel gets [0, 0]: the metadata holds finite numbers only.
    const store::ValueRange& r = s.fieldRanges[field];
    s.info.fields[field].valueMin = r.empty() ? 0.0 : r.min;
    s.info.fields[field].valueMax = r.empty() ? 0.0 : r.max;
  }
  store::writeJsonFile(s.partial.path() / ".zattrs", {{"apbr", s.info}});

  // RENAME_NOREPLACE makes "refuse if path exists" atomic; a plain rename() would silently
  // replace an empty directory that appeared since the check in the constructor.
  int rc = ::renameat2(AT_FDCWD, s.partial.path().c_str(), AT_FDCWD, s.path.c_str(), RENAME_NOREPLACE);
  int err = rc == 0 ? 0 : errno;
  if (rc != 0 && err == EINVAL) {
    // A file system without RENAME_NOREPLACE: check, then rename (a narrow race, said here).
    std::error_code ec;
    if (fs::exists(s.path, ec)) err = EEXIST;
    else if ((rc = std::rename(s.partial.path().c_str(), s.path.c_str())) != 0) err = errno;
    else err = 0;
  }
  if (err != 0) {
    if (err == EEXIST || err == ENOTEMPTY)
      throw RequestError("store '" + s.path.string() + "' already exists; not overwriting it");
    throw DataError("cannot rename '" + s.partial.path().string() + "' to '" + s.path.string() + "': " + std::strerror(err));
  }
  s.partial.release();
  s.committed = true;
}

} // namespace apbr::renderer
