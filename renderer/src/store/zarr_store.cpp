#include "apbr/renderer/zarr_store.hpp"

#include "apbr/renderer/errors.hpp"
#include "store/file_io.hpp"
#include "store/store_layout.hpp"
#include "store/zarr_array.hpp"

#include <nlohmann/json.hpp>

#include <bit>
#include <cstring>
#include <optional>
#include <variant>

namespace apbr::renderer {

// Chunks are decoded straight into host memory, and only little-endian dtypes are accepted.
static_assert(std::endian::native == std::endian::little, "the store reads little-endian chunks into host memory");

namespace {

namespace fs = std::filesystem;

/// Reads a whole 2-D array of `columns` columns in any chunking into `out` (rows x columns
/// elements of `elementBytes`, C order). Meshes are small enough to read at once.
void readRows(const store::ZarrArray& array, std::int64_t rows, std::int64_t columns, std::size_t elementBytes,
              std::span<std::byte> out) {
  const std::int64_t chunkRows = array.chunks()[0];
  const std::int64_t chunkColumns = array.chunks()[1];
  // Chunk extents are checked against maxMeshRows at open, so this buffer is bounded as a mesh is.
  std::vector<std::byte> chunk(static_cast<std::size_t>(chunkRows * chunkColumns) * elementBytes);
  for (std::int64_t r0 = 0; r0 < rows; r0 += chunkRows)
    for (std::int64_t c0 = 0; c0 < columns; c0 += chunkColumns) {
      const std::int64_t index[] = {r0 / chunkRows, c0 / chunkColumns};
      array.readChunk(index, chunk);
      const std::int64_t n = std::min(chunkRows, rows - r0);
      const std::int64_t m = std::min(chunkColumns, columns - c0);
      for (std::int64_t r = 0; r < n; ++r)
        std::memcpy(out.data() + static_cast<std::size_t>((r0 + r) * columns + c0) * elementBytes,
                    chunk.data() + static_cast<std::size_t>(r * chunkColumns) * elementBytes,
                    static_cast<std::size_t>(m) * elementBytes);
    }
}

/// A mesh's two arrays, checked at open so that readMesh() fails only on chunk data.
struct MeshArrays {
  store::ZarrArray vertices;
  store::ZarrArray triangles;
};

store::ZarrArray openMeshArray(const fs::path& dir, std::string_view dtype) {
  store::ZarrArray array(dir);
  array.requireDtype(dtype);
  const auto& shape = array.shape();
  const auto& chunks = array.chunks();
  const std::string where = store::quoted(array.metadataFile()) + ": ";
  if (shape.size() != 2 || shape[1] != 3 || shape[0] < 1) throw DataError(where + "shape must be [n, 3] with n >= 1");
  if (shape[0] > store::maxMeshRows) throw DataError(where + "more than " + std::to_string(store::maxMeshRows) + " rows");
  if (chunks[0] > store::maxMeshRows || chunks[1] > 3) throw DataError(where + "chunks larger than the array is wide or long");
  return array;
}

/// One level of one field: its array and its brick ranges, [step][bz][by][bx][min, max] as the
/// brick_range array stores them.
struct FieldLevel {
  store::ZarrArray array;
  std::vector<float> ranges;
};

/// Reads one level's brick-range array (every step) after checking its layout.
std::vector<float> readRangeTable(const fs::path& dir, std::int64_t steps, const Index3& counts) {
  store::ZarrArray rangeArray(dir);
  rangeArray.requireDtype("<f4");
  rangeArray.requireLayout({steps, counts[2], counts[1], counts[0], 2}, {1, counts[2], counts[1], counts[0], 2});
  // Bounded by datasetInfoProblem(): at most maxBrickRangeBytes a field at level 0, and each
  // coarser level holds at most a quarter of the bricks of the one above (an eighth but at edges).
  const std::size_t perStep = static_cast<std::size_t>(counts[0] * counts[1] * counts[2] * 2);
  std::vector<float> table(perStep * static_cast<std::size_t>(steps));
  for (std::int64_t t = 0; t < steps; ++t) {
    const std::int64_t index[] = {t, 0, 0, 0, 0};
    rangeArray.readChunk(index, std::as_writable_bytes(std::span(table).subspan(static_cast<std::size_t>(t) * perStep, perStep)));
  }
  return table;
}

/// A field's array of one level, checked against the dataset metadata.
store::ZarrArray openFieldArray(const fs::path& dir, const FieldInfo& f, std::int64_t steps, const Index3& dims,
                                std::int64_t b) {
  store::ZarrArray array(dir);
  std::optional<ScalarType> type;
  try {
    type = parseZarrDtype(array.dtype());
  } catch (const DataError& e) {
    throw DataError(store::quoted(array.metadataFile()) + ": " + e.what());
  }
  if (*type != f.type)
    throw DataError(store::quoted(array.metadataFile()) + ": dtype '" + array.dtype() + "' does not match field '" + f.name +
                    "', which the metadata says is " + std::string(scalarTypeName(f.type)));
  array.requireLayout({steps, dims[2], dims[1], dims[0]}, {1, b, b, b});
  return array;
}

} // namespace

struct ZarrStore::Impl {
  fs::path path;
  DatasetInfo info;
  int levelCount = 1;
  /// Per field, per level.
  std::vector<std::vector<FieldLevel>> fields;
  std::vector<MeshArrays> meshes;
  /// Per field: its value_counts array, where the store has one.
  std::vector<std::optional<store::ZarrArray>> valueCounts;

  /// The levels of one field: the multiscales group of this layout, or the one array of a store
  /// written before levels existed.
  std::vector<FieldLevel> openField(const FieldInfo& f) const;

  void checkLevel(int level) const {
    if (level < 0 || level >= levelCount)
      throw RequestError("level " + std::to_string(level) + " out of range for store '" + path.string() + "' (" +
                         std::to_string(levelCount) + " levels)");
  }

  void checkRequest(std::size_t field, std::int64_t step, const Index3& brick, int level = 0) const {
    if (field >= info.fields.size())
      throw RequestError("field index " + std::to_string(field) + " out of range for store '" + path.string() + "'");
    if (step < 0 || step >= info.stepCount())
      throw RequestError("step " + std::to_string(step) + " out of range for store '" + path.string() + "' (" +
                         std::to_string(info.stepCount()) + " steps)");
    checkLevel(level);
    const Index3 counts = renderer::levelBrickGrid(info, level).counts();
    for (int a = 0; a < 3; ++a)
      if (brick[a] < 0 || brick[a] >= counts[a])
        throw RequestError("brick (" + std::to_string(brick[0]) + ", " + std::to_string(brick[1]) + ", " +
                           std::to_string(brick[2]) + ") outside the brick grid of store '" + path.string() + "'");
  }
};

ZarrStore::ZarrStore(std::filesystem::path path) : impl_(std::make_unique<Impl>()) {
  Impl& s = *impl_;
  s.path = std::move(path);
  std::error_code ec;
  if (!fs::is_directory(s.path, ec)) throw DataError(store::quoted(s.path) + " is not a Zarr store (no such directory)");

  const fs::path groupFile = s.path / ".zgroup";
  const nlohmann::json group = store::readJsonFile(groupFile);
  if (!group.is_object() || !group.contains("zarr_format") || group.at("zarr_format") != 2)
    throw DataError(store::quoted(groupFile) + ": not a Zarr v2 group (zarr_format is not 2)");

  const fs::path attrsFile = s.path / ".zattrs";
  if (!fs::exists(attrsFile, ec))
    throw DataError(store::quoted(attrsFile) + " is missing: '" + s.path.string() + "' has no APBR dataset metadata");
  const nlohmann::json attrs = store::readJsonFile(attrsFile);
  if (!attrs.is_object() || !attrs.contains("apbr"))
    throw DataError(store::quoted(attrsFile) + " has no \"apbr\" entry: not an APBR dataset store");
  try {
    s.info = attrs.at("apbr").get<DatasetInfo>();
  } catch (const DataError& e) {
    throw DataError(store::quoted(attrsFile) + ": " + e.what());
  } catch (const nlohmann::json::exception& e) { // a member of the wrong JSON type
    throw DataError(store::quoted(attrsFile) + ": malformed dataset metadata (" + e.what() + ")");
  }
  if (const std::string problem = store::datasetInfoProblem(s.info); !problem.empty())
    throw DataError(store::quoted(attrsFile) + ": " + problem);

  for (std::size_t i = 0; i < s.info.fields.size(); ++i) {
    std::vector<FieldLevel> levels = s.openField(s.info.fields[i]);
    const int count = static_cast<int>(levels.size());
    if (i > 0 && count != s.levelCount)
      throw DataError(store::quoted(s.path / s.info.fields[i].name / ".zattrs") + ": " + std::to_string(count) +
                      " levels, where field '" + s.info.fields[0].name + "' has " + std::to_string(s.levelCount));
    s.levelCount = count;
    s.fields.push_back(std::move(levels));
  }

  for (const FieldInfo& f : s.info.fields) {
    const fs::path dir = s.path / store::valueCountGroup / f.name;
    std::optional<store::ZarrArray> counts;
    if (const std::int64_t codes = store::valueCodes(f.type); codes > 0 && fs::exists(dir / ".zarray", ec)) {
      counts.emplace(dir);
      counts->requireDtype("<i8");
      counts->requireLayout({s.info.stepCount(), codes}, {1, codes});
    }
    s.valueCounts.push_back(std::move(counts));
  }

  for (const MeshInfo& m : s.info.meshes) {
    const fs::path dir = s.path / store::meshGroup / m.name;
    s.meshes.push_back({openMeshArray(dir / "vertices", "<f4"), openMeshArray(dir / "triangles", "<u4")});
  }
}

std::vector<FieldLevel> ZarrStore::Impl::openField(const FieldInfo& f) const {
  const std::int64_t b = info.brickSize;
  const std::int64_t steps = info.stepCount();
  const fs::path dir = path / f.name;
  const fs::path ranges = path / store::brickRangeGroup / f.name;
  std::vector<FieldLevel> levels;
  std::error_code ec;
  if (fs::exists(dir / ".zarray", ec)) { // the layout before levels: one array, one range array
    levels.push_back({openFieldArray(dir, f, steps, info.grid.dims, b), readRangeTable(ranges, steps, info.brickGrid().counts())});
    return levels;
  }
  const fs::path attrsFile = dir / ".zattrs";
  if (!fs::exists(attrsFile, ec))
    throw DataError(store::quoted(dir / ".zarray") + " is missing (and so is " + store::quoted(attrsFile) +
                    ", the levels of a multiscale field)");
  const auto stated = store::multiscalesLevelCount(store::readJsonFile(attrsFile));
  if (const auto* problem = std::get_if<std::string>(&stated)) throw DataError(store::quoted(attrsFile) + ": " + *problem);
  const int count = std::get<int>(stated);
  const int full = fullLevelCount(info.grid.dims, b);
  if (count > full)
    throw DataError(store::quoted(attrsFile) + ": " + std::to_string(count) + " levels, more than the " +
                    std::to_string(full) + " of a full pyramid over the grid");
  for (int level = 0; level < count; ++level)
    levels.push_back({openFieldArray(dir / store::levelName(level), f, steps, levelDims(info.grid.dims, level), b),
                      readRangeTable(ranges / store::levelName(level), steps, renderer::levelBrickGrid(info, level).counts())});
  return levels;
}

ZarrStore::~ZarrStore() = default;

const DatasetInfo& ZarrStore::info() const { return impl_->info; }

const std::filesystem::path& ZarrStore::path() const { return impl_->path; }

BrickData ZarrStore::readBrick(std::size_t field, std::int64_t step, const Index3& brick) const {
  return readBrick(field, step, 0, brick);
}

BrickRange ZarrStore::brickRange(std::size_t field, std::int64_t step, const Index3& brick) const {
  return brickRange(field, step, 0, brick);
}

BrickData ZarrStore::readBrick(std::size_t field, std::int64_t step, int level, const Index3& brick) const {
  const Impl& s = *impl_;
  s.checkRequest(field, step, brick, level);
  BrickData out(s.info.fields[field].type, s.info.brickSize);
  const std::int64_t index[] = {step, brick[2], brick[1], brick[0]};
  s.fields[field][static_cast<std::size_t>(level)].array.readChunk(index, std::span(out.data(), out.byteSize()));
  return out;
}

BrickRange ZarrStore::brickRange(std::size_t field, std::int64_t step, int level, const Index3& brick) const {
  const Impl& s = *impl_;
  s.checkRequest(field, step, brick, level);
  const BrickGrid grid = renderer::levelBrickGrid(s.info, level);
  const std::size_t at = static_cast<std::size_t>((step * grid.count() + grid.linear(brick)) * 2);
  const std::vector<float>& table = s.fields[field][static_cast<std::size_t>(level)].ranges;
  return {table[at], table[at + 1]};
}

int ZarrStore::levelCount() const { return impl_->levelCount; }

GridGeometry ZarrStore::levelGrid(int level) const {
  impl_->checkLevel(level);
  return renderer::levelGrid(impl_->info.grid, level);
}

BrickGrid ZarrStore::levelBrickGrid(int level) const {
  impl_->checkLevel(level);
  return renderer::levelBrickGrid(impl_->info, level);
}

std::vector<std::int64_t> ZarrStore::valueCounts(std::size_t field, std::int64_t step) const {
  const Impl& s = *impl_;
  s.checkRequest(field, step, {0, 0, 0});
  const std::optional<store::ZarrArray>& array = s.valueCounts[field];
  if (!array) return {};
  std::vector<std::int64_t> counts(static_cast<std::size_t>(array->shape()[1]));
  const std::int64_t at[] = {step, 0};
  array->readChunk(at, std::as_writable_bytes(std::span(counts)));
  std::int64_t total = 0;
  for (const std::int64_t c : counts) {
    if (c < 0 || c > s.info.grid.voxelCount() - total)
      throw DataError(store::quoted(array->chunkFile(at)) + ": value counts that are negative or sum past the " +
                      std::to_string(s.info.grid.voxelCount()) + " voxels of a step");
    total += c;
  }
  return counts;
}

std::int64_t ZarrStore::brickBytes(std::size_t field) const {
  const Impl& s = *impl_;
  if (field >= s.info.fields.size())
    throw RequestError("field index " + std::to_string(field) + " out of range for store '" + s.path.string() + "'");
  const std::int64_t b = s.info.brickSize;
  return b * b * b * static_cast<std::int64_t>(bytesPerVoxel(s.info.fields[field].type));
}

TriangleMesh ZarrStore::readMesh(std::size_t mesh) const {
  const Impl& s = *impl_;
  if (mesh >= s.meshes.size())
    throw RequestError("mesh index " + std::to_string(mesh) + " out of range for store '" + s.path.string() + "' (" +
                       std::to_string(s.meshes.size()) + " meshes)");
  const MeshInfo& info = s.info.meshes[mesh];
  const MeshArrays& arrays = s.meshes[mesh];
  TriangleMesh out;
  out.name = info.name;
  out.colour = info.colour;
  out.opacity = info.opacity;
  const std::int64_t vertices = arrays.vertices.shape()[0];
  const std::int64_t triangles = arrays.triangles.shape()[0];
  out.positions.resize(static_cast<std::size_t>(vertices));
  out.triangles.resize(static_cast<std::size_t>(triangles));
  readRows(arrays.vertices, vertices, 3, 4, std::as_writable_bytes(std::span(out.positions)));
  readRows(arrays.triangles, triangles, 3, 4, std::as_writable_bytes(std::span(out.triangles)));
  for (const glm::uvec3& t : out.triangles)
    if (t.x >= out.positions.size() || t.y >= out.positions.size() || t.z >= out.positions.size())
      throw DataError("mesh '" + info.name + "' in '" + s.path.string() + "' has a triangle index past its " +
                      std::to_string(vertices) + " vertices");
  return out;
}

std::int64_t ZarrStore::storedBytes() const {
  std::int64_t total = 0;
  for (int level = 0; level < impl_->levelCount; ++level) total += storedBytes(level);
  return total;
}

std::int64_t ZarrStore::storedBytes(int level) const {
  const Impl& s = *impl_;
  s.checkLevel(level);
  std::int64_t total = 0;
  for (const std::vector<FieldLevel>& levels : s.fields) {
    const store::ZarrArray& array = levels[static_cast<std::size_t>(level)].array;
    std::error_code ec;
    for (fs::recursive_directory_iterator it(array.dir(), ec), end; !ec && it != end; it.increment(ec)) {
      // Chunk files only: metadata files start with a dot.
      if (it->path().filename().string().starts_with(".")) continue;
      std::error_code sizeError;
      if (!it->is_regular_file(sizeError)) continue;
      const std::uintmax_t size = it->file_size(sizeError);
      if (!sizeError) total += static_cast<std::int64_t>(size);
    }
    if (ec) throw DataError("cannot list '" + array.dir().string() + "': " + ec.message());
  }
  return total;
}

} // namespace apbr::renderer
