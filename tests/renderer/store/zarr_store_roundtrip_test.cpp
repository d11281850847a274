#include "store_test_util.hpp"

#include "test_support.hpp"

#include "store/zarr_array.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <atomic>
#include <fstream>
#include <thread>

namespace apbr::test {
namespace {

using renderer::BrickData;
using renderer::Compressor;
using renderer::StoreWriteOptions;
using renderer::ZarrStore;
using renderer::ZarrStoreWriter;

nlohmann::json readJson(const std::filesystem::path& file) {
  std::ifstream in(file);
  return nlohmann::json::parse(in);
}

struct RoundTripCase {
  ScalarType type;
  Compressor compressor;
};

std::string caseName(const testing::TestParamInfo<RoundTripCase>& p) {
  const char* compressors[] = {"None", "Lz4", "Zstd"};
  return std::string(renderer::scalarTypeName(p.param.type)) + compressors[static_cast<int>(p.param.compressor)];
}

class StoreRoundTrip : public testing::TestWithParam<RoundTripCase> {
protected:
  void SetUp() override {
    data_ = std::make_unique<MemoryDataset>(singleFieldInfo(GetParam().type, {70, 33, 5}, 16, 3));
    fillPattern(*data_);
    StoreWriteOptions options;
    options.compressor = GetParam().compressor;
    options.threads = 2;
    writeStore(*data_, dir_ / "s.zarr", options);
    store_ = std::make_unique<ZarrStore>(dir_ / "s.zarr");
  }
  TempDir dir_;
  std::unique_ptr<MemoryDataset> data_;
  std::unique_ptr<ZarrStore> store_;
};

TEST_P(StoreRoundTrip, ReadsBackEveryVoxel) { expectSameVoxels(*store_, *data_); }

TEST_P(StoreRoundTrip, BrickRangesMatchBruteForce) {
  const renderer::BrickGrid grid = data_->info().brickGrid();
  bool sawAllMissing = false;
  for (std::int64_t t = 0; t < data_->info().stepCount(); ++t)
    for (std::int64_t i = 0; i < grid.count(); ++i) {
      const Index3 b = grid.fromLinear(i);
      const BrickRange stored = store_->brickRange(0, t, b);
      const BrickRange expected = bruteForceRange(*data_, 0, t, b);
      EXPECT_TRUE(sameValue(stored.min, expected.min) && sameValue(stored.max, expected.max))
          << "step " << t << " brick " << i << ": [" << stored.min << ", " << stored.max << "] != [" << expected.min
          << ", " << expected.max << "]";
      sawAllMissing = sawAllMissing || stored.allMissing();
    }
  // The pattern makes brick (1, 0, 0) of step 0 all-missing in fields that have a marker.
  EXPECT_EQ(sawAllMissing, missingMarker(data_->info().fields[0]).has_value());
}

TEST_P(StoreRoundTrip, ValueRangesAreRecomputedFromTheData) {
  MemoryDataset expected = *data_;
  expected.updateValueRanges();
  const FieldInfo& stored = store_->info().fields[0];
  EXPECT_EQ(stored.valueMin, expected.info().fields[0].valueMin);
  EXPECT_EQ(stored.valueMax, expected.info().fields[0].valueMax);
  EXPECT_LT(stored.valueMin, stored.valueMax);
}

TEST_P(StoreRoundTrip, MetadataRoundTrips) {
  const DatasetInfo& a = store_->info();
  const DatasetInfo& b = data_->info();
  EXPECT_EQ(a.name, b.name);
  EXPECT_EQ(a.description, b.description);
  EXPECT_EQ(a.grid.dims, b.grid.dims);
  EXPECT_EQ(a.grid.spacing, b.grid.spacing);
  EXPECT_EQ(a.grid.origin, b.grid.origin);
  EXPECT_EQ(a.timeValues, b.timeValues);
  EXPECT_EQ(a.brickSize, b.brickSize);
  EXPECT_EQ(a.fields[0].name, b.fields[0].name);
  EXPECT_EQ(a.fields[0].type, b.fields[0].type);
  EXPECT_EQ(a.fields[0].missingValue, b.fields[0].missingValue);
  EXPECT_EQ(a.fields[0].units, b.fields[0].units);
}

INSTANTIATE_TEST_SUITE_P(
    TypesAndCompressors, StoreRoundTrip,
    testing::Values(RoundTripCase{ScalarType::UInt8, Compressor::None}, RoundTripCase{ScalarType::UInt8, Compressor::BloscLz4},
                    RoundTripCase{ScalarType::UInt8, Compressor::BloscZstd}, RoundTripCase{ScalarType::UInt16, Compressor::None},
                    RoundTripCase{ScalarType::UInt16, Compressor::BloscLz4}, RoundTripCase{ScalarType::UInt16, Compressor::BloscZstd},
                    RoundTripCase{ScalarType::Int16, Compressor::None}, RoundTripCase{ScalarType::Int16, Compressor::BloscLz4},
                    RoundTripCase{ScalarType::Int16, Compressor::BloscZstd}, RoundTripCase{ScalarType::Float32, Compressor::None},
                    RoundTripCase{ScalarType::Float32, Compressor::BloscLz4},
                    RoundTripCase{ScalarType::Float32, Compressor::BloscZstd}),
    caseName);

TEST(ZarrStoreWriter, WritesTheZarrMetadataTheLayoutSpecifies) {
  TempDir dir;
  MemoryDataset data(singleFieldInfo(ScalarType::Float32, {20, 10, 5}, 8, 2));
  StoreWriteOptions options;
  options.compressor = Compressor::BloscZstd;
  options.compressionLevel = 3;
  writeStore(data, dir / "s.zarr", options);
  EXPECT_EQ(readJson(dir / "s.zarr/.zgroup"), nlohmann::json({{"zarr_format", 2}}));
  EXPECT_EQ(readJson(dir / "s.zarr/.zattrs").at("apbr").at("format"), "apbr-dataset");
  const nlohmann::json a = readJson(dir / "s.zarr/f32/0/.zarray");
  EXPECT_EQ(a.at("zarr_format"), 2);
  EXPECT_EQ(a.at("shape"), nlohmann::json({2, 5, 10, 20}));
  EXPECT_EQ(a.at("chunks"), nlohmann::json({1, 8, 8, 8}));
  EXPECT_EQ(a.at("dtype"), "<f4");
  EXPECT_EQ(a.at("order"), "C");
  EXPECT_EQ(a.at("fill_value"), "NaN");
  EXPECT_EQ(a.at("filters"), nlohmann::json::parse(R"([{"id": "crc32"}])")); // StoreWriteOptions::checksums
  EXPECT_EQ(a.at("dimension_separator"), ".");
  EXPECT_EQ(a.at("compressor"),
            nlohmann::json({{"id", "blosc"}, {"cname", "zstd"}, {"clevel", 3}, {"shuffle", 1}, {"blocksize", 0}}));
  const nlohmann::json r = readJson(dir / "s.zarr/brick_range/f32/0/.zarray");
  EXPECT_EQ(r.at("shape"), nlohmann::json({2, 1, 2, 3, 2}));
  EXPECT_EQ(r.at("chunks"), nlohmann::json({1, 1, 2, 3, 2}));
  EXPECT_TRUE(r.at("compressor").is_null());
  EXPECT_TRUE(std::filesystem::exists(dir / "s.zarr/f32/0/1.0.1.2"));
  EXPECT_TRUE(std::filesystem::exists(dir / "s.zarr/brick_range/f32/0/1.0.0.0.0"));
}

/// A store of one uncompressed, checksummed 8^3 uint16 brick: its chunk file is the CRC and the voxels.
void writeOneUncompressedBrick(const std::filesystem::path& path) {
  MemoryDataset data(singleFieldInfo(ScalarType::UInt16, {8, 8, 8}, 8, 1));
  fillPattern(data);
  StoreWriteOptions options;
  options.compressor = Compressor::None;
  writeStore(data, path, options);
}

TEST(ZarrChecksum, Crc32IsZlibsAndSitsLittleEndianBeforeTheBrick) {
  // The standard check value of CRC-32 (IEEE 802.3, as zlib and numcodecs compute it).
  const std::string check = "123456789";
  EXPECT_EQ(renderer::store::crc32Of(std::as_bytes(std::span(check.data(), check.size()))), 0xCBF43926u);

  TempDir dir;
  writeOneUncompressedBrick(dir / "s.zarr");
  std::ifstream in(dir / "s.zarr/u16/0/0.0.0.0", std::ios::binary);
  const std::vector<char> file{std::istreambuf_iterator<char>(in), {}};
  ASSERT_EQ(file.size(), 4u + 8 * 8 * 8 * 2);
  const auto voxels = std::as_bytes(std::span(file).subspan(4));
  const std::uint32_t crc = renderer::store::crc32Of(voxels);
  for (int i = 0; i < 4; ++i) EXPECT_EQ(static_cast<unsigned char>(file[static_cast<std::size_t>(i)]), (crc >> (8 * i)) & 0xffu);
  const BrickData brick = ZarrStore(dir / "s.zarr").readBrick(0, 0, {0, 0, 0});
  EXPECT_TRUE(std::equal(voxels.begin(), voxels.end(), brick.data()));
}

TEST(ZarrChecksum, AChecksumAtTheEndIsReadAndOtherFiltersAreRefused) {
  TempDir dir;
  writeOneUncompressedBrick(dir / "s.zarr");
  const BrickData good = ZarrStore(dir / "s.zarr").readBrick(0, 0, {0, 0, 0});
  // numcodecs' CRC32(location="end"): the same 4 bytes after the voxels.
  const auto chunk = dir / "s.zarr/u16/0/0.0.0.0";
  std::vector<char> file;
  {
    std::ifstream in(chunk, std::ios::binary);
    file.assign(std::istreambuf_iterator<char>(in), {});
  }
  std::rotate(file.begin(), file.begin() + 4, file.end());
  std::ofstream(chunk, std::ios::binary | std::ios::trunc).write(file.data(), static_cast<std::streamsize>(file.size()));
  const auto meta = dir / "s.zarr/u16/0/.zarray";
  auto setFilters = [&](const char* filters) {
    auto j = readJson(meta);
    j["filters"] = nlohmann::json::parse(filters);
    std::ofstream(meta, std::ios::trunc) << j.dump();
  };
  setFilters(R"([{"id": "crc32", "location": "end"}])");
  const BrickData atEnd = ZarrStore(dir / "s.zarr").readBrick(0, 0, {0, 0, 0});
  EXPECT_TRUE(std::equal(good.data(), good.data() + good.byteSize(), atEnd.data()));
  // Read as if the checksum came first, the same bytes do not check.
  setFilters(R"([{"id": "crc32"}])");
  expectDataError([&] { ZarrStore(dir / "s.zarr").readBrick(0, 0, {0, 0, 0}); }, "CRC-32 does not match");
  for (const char* filters : {R"([{"id": "adler32"}])", R"([{"id": "crc32"}, {"id": "crc32"}])",
                              R"([{"id": "crc32", "location": "middle"}])", R"({"id": "crc32"})"}) {
    SCOPED_TRACE(filters);
    setFilters(filters);
    expectDataError([&] { ZarrStore store(dir / "s.zarr"); }, "filters are not supported");
  }
}

TEST(ZarrStoreWriter, IntegerFieldsHaveFillValueZero) {
  TempDir dir;
  MemoryDataset data(singleFieldInfo(ScalarType::Int16, {4, 4, 4}, 4, 1));
  writeStore(data, dir / "s.zarr");
  EXPECT_EQ(readJson(dir / "s.zarr/i16/0/.zarray").at("fill_value"), 0);
  EXPECT_EQ(readJson(dir / "s.zarr/i16/0/.zarray").at("dtype"), "<i2");
}

TEST(ZarrStoreWriter, EdgeChunksAreFullSizeAndPaddedWithTheFillValue) {
  TempDir dir;
  MemoryDataset data(singleFieldInfo(ScalarType::Float32, {5, 3, 2}, 4, 1));
  fillPattern(data);
  StoreWriteOptions options;
  options.compressor = Compressor::None;
  options.checksums = false; // the chunk file is then exactly the brick's voxels
  writeStore(data, dir / "s.zarr", options);
  EXPECT_TRUE(readJson(dir / "s.zarr/f32/0/.zarray").at("filters").is_null());
  const std::filesystem::path chunk = dir / "s.zarr/f32/0/0.0.0.1";
  ASSERT_EQ(std::filesystem::file_size(chunk), 4u * 4 * 4 * 4);
  std::ifstream in(chunk, std::ios::binary);
  std::vector<float> v(64);
  in.read(reinterpret_cast<char*>(v.data()), 256);
  // Brick (1, 0, 0) holds x = 4 only, for y < 3 and z < 2; the rest is NaN padding.
  for (int z = 0; z < 4; ++z)
    for (int y = 0; y < 4; ++y)
      for (int x = 0; x < 4; ++x) {
        const float value = v[static_cast<std::size_t>((z * 4 + y) * 4 + x)];
        if (x == 0 && y < 3 && z < 2) EXPECT_TRUE(sameValue(value, data.get(0, 0, {4, y, z})));
        else EXPECT_TRUE(std::isnan(value)) << x << "," << y << "," << z;
      }
}

TEST(ZarrStore, ReadsNestedChunkDirectories) {
  TempDir dir;
  MemoryDataset data(singleFieldInfo(ScalarType::UInt16, {20, 9, 7}, 8, 2));
  fillPattern(data);
  writeStore(data, dir / "s.zarr");
  // Turn the field into Zarr's nested layout: "t/z/y/x" paths and dimension_separator "/".
  const std::filesystem::path field = dir / "s.zarr/u16/0";
  nlohmann::json meta = readJson(field / ".zarray");
  meta["dimension_separator"] = "/";
  std::ofstream(field / ".zarray") << meta.dump();
  for (const auto& entry : std::filesystem::directory_iterator(field)) {
    const std::string name = entry.path().filename().string();
    if (name.starts_with(".")) continue;
    std::string nested = name;
    std::replace(nested.begin(), nested.end(), '.', '/');
    std::filesystem::create_directories((field / nested).parent_path());
    std::filesystem::rename(entry.path(), field / nested);
  }
  ASSERT_TRUE(std::filesystem::exists(field / "1/0/1/2"));
  expectSameVoxels(ZarrStore(dir / "s.zarr"), data);
}

TEST(ZarrStore, StoresMeshesWithTheirColourAndOpacity) {
  TempDir dir;
  MemoryDataset data(singleFieldInfo(ScalarType::UInt8, {4, 4, 4}, 4, 1));
  renderer::TriangleMesh mesh;
  mesh.name = "wall";
  mesh.positions = {{0, 0, 0}, {1, 0, 0}, {0, 1.5f, -2}, {3, 3, 3}};
  mesh.triangles = {{0, 1, 2}, {1, 3, 2}};
  mesh.colour = {0.25f, 0.5f, 1.0f};
  mesh.opacity = 0.375f;
  {
    ZarrStoreWriter writer(dir / "s.zarr", data.info(), {});
    writer.writeStep(0, 0, *data.slabReader(0, 0));
    writer.addMesh(mesh);
    writer.commit();
  }
  const ZarrStore store(dir / "s.zarr");
  ASSERT_EQ(store.info().meshes.size(), 1u);
  EXPECT_EQ(store.info().meshes[0].name, "wall");
  const renderer::TriangleMesh back = store.readMesh(0);
  EXPECT_EQ(back.name, mesh.name);
  EXPECT_EQ(back.positions, mesh.positions);
  EXPECT_EQ(back.triangles, mesh.triangles);
  EXPECT_EQ(back.colour, mesh.colour);
  EXPECT_EQ(back.opacity, mesh.opacity);
  EXPECT_THROW(store.readMesh(1), renderer::RequestError);
}

TEST(ZarrStoreWriter, RejectsAMeshWithIndicesPastItsVertices) {
  TempDir dir;
  ZarrStoreWriter writer(dir / "s.zarr", singleFieldInfo(ScalarType::UInt8, {4, 4, 4}, 4, 1), {});
  renderer::TriangleMesh mesh;
  mesh.name = "bad";
  mesh.positions = {{0, 0, 0}, {1, 0, 0}, {0, 1, 0}};
  mesh.triangles = {{0, 1, 3}};
  expectRequestError([&] { writer.addMesh(mesh); }, "triangle index");
}

TEST(ZarrStore, ReadingOneBrickOpensOnlyItsChunk) {
  TempDir dir;
  MemoryDataset data(singleFieldInfo(ScalarType::UInt8, {40, 20, 5}, 16, 1));
  fillPattern(data);
  writeStore(data, dir / "s.zarr");
  const ZarrStore store(dir / "s.zarr");
  std::filesystem::remove(dir / "s.zarr/u8/0/0.0.1.2");
  const BrickData brick = store.readBrick(0, 0, {0, 1, 0});
  EXPECT_EQ(brick.value(3, 2, 1), data.get(0, 0, {3, 16 + 2, 1}));
  expectDataError([&] { store.readBrick(0, 0, {2, 1, 0}); }, "0.0.1.2' is missing");
}

TEST(ZarrStore, OutOfRangeRequestsAreRequestErrors) {
  TempDir dir;
  MemoryDataset data(singleFieldInfo(ScalarType::UInt8, {40, 20, 5}, 16, 2));
  writeStore(data, dir / "s.zarr");
  const ZarrStore store(dir / "s.zarr");
  EXPECT_THROW(store.readBrick(1, 0, {0, 0, 0}), renderer::RequestError);
  EXPECT_THROW(store.readBrick(0, 2, {0, 0, 0}), renderer::RequestError);
  EXPECT_THROW(store.readBrick(0, 0, {3, 0, 0}), renderer::RequestError);
  EXPECT_THROW(store.brickRange(0, -1, {0, 0, 0}), renderer::RequestError);
}

TEST(ZarrStore, ConcurrentReadsReturnTheStoredData) {
  TempDir dir;
  MemoryDataset data(singleFieldInfo(ScalarType::Float32, {64, 32, 32}, 16, 1));
  fillPattern(data);
  writeStore(data, dir / "s.zarr");
  const ZarrStore store(dir / "s.zarr");
  const renderer::BrickGrid grid = data.info().brickGrid();
  std::atomic<int> mismatches{0};
  std::vector<std::jthread> threads;
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&, t] {
      for (int round = 0; round < 4; ++round)
        for (std::int64_t i = 0; i < grid.count(); ++i) {
          const Index3 b = grid.fromLinear((i + t) % grid.count());
          const BrickData brick = store.readBrick(0, 0, b);
          const Index3 o = grid.voxelBegin(b);
          if (!sameValue(brick.value(5, 6, 7), data.get(0, 0, {o[0] + 5, o[1] + 6, o[2] + 7}))) ++mismatches;
        }
    });
  threads.clear();
  EXPECT_EQ(mismatches.load(), 0);
}

TEST(ZarrStore, StoredBytesCountsTheChunkFiles) {
  TempDir dir;
  MemoryDataset data(singleFieldInfo(ScalarType::UInt16, {20, 20, 20}, 8, 2));
  StoreWriteOptions options;
  options.compressor = Compressor::None;
  writeStore(data, dir / "s.zarr", options);
  // 27 bricks a step at level 0 (8 at level 1, 1 at level 2), 2 steps, 512 voxels of 2 bytes
  // each behind a 4-byte CRC-32.
  const ZarrStore store(dir / "s.zarr");
  EXPECT_EQ(store.storedBytes(0), 27 * 2 * (512 * 2 + 4));
  EXPECT_EQ(store.storedBytes(1), 8 * 2 * (512 * 2 + 4));
  EXPECT_EQ(store.storedBytes(), (27 + 8 + 1) * 2 * (512 * 2 + 4));
}

TEST(ZarrStoreWriter, ReportsProgressAfterEachSlab) {
  TempDir dir;
  MemoryDataset data(patternInfo({10, 10, 20}, 8, 1)); // 3 slabs a step, 4 fields
  std::vector<std::pair<std::int64_t, std::int64_t>> calls;
  StoreWriteOptions options;
  options.progress = [&](std::int64_t done, std::int64_t total) { calls.emplace_back(done, total); };
  writeStore(data, dir / "s.zarr", options);
  ASSERT_EQ(calls.size(), 12u);
  EXPECT_EQ(calls.front(), (std::pair<std::int64_t, std::int64_t>{800, 8000}));
  EXPECT_EQ(calls.back(), (std::pair<std::int64_t, std::int64_t>{8000, 8000}));
}

TEST(ZarrStoreWriter, RejectsInputOfTheWrongTypeOrDims) {
  TempDir dir;
  ZarrStoreWriter writer(dir / "s.zarr", singleFieldInfo(ScalarType::UInt8, {4, 4, 4}, 4, 1), {});
  MemoryDataset wrongType(singleFieldInfo(ScalarType::UInt16, {4, 4, 4}, 4, 1));
  MemoryDataset wrongDims(singleFieldInfo(ScalarType::UInt8, {4, 4, 5}, 4, 1));
  expectRequestError([&] { writer.writeStep(0, 0, *wrongType.slabReader(0, 0)); }, "uint16");
  expectRequestError([&] { writer.writeStep(0, 0, *wrongDims.slabReader(0, 0)); }, "dims");
  expectRequestError([&] { writer.writeStep(0, 1, *wrongDims.slabReader(0, 0)); }, "step 1 out of range");
}

TEST(ZarrStoreWriter, RejectsWritingAStepTwice) {
  TempDir dir;
  MemoryDataset data(singleFieldInfo(ScalarType::UInt8, {4, 4, 4}, 4, 1));
  ZarrStoreWriter writer(dir / "s.zarr", data.info(), {});
  writer.writeStep(0, 0, *data.slabReader(0, 0));
  expectRequestError([&] { writer.writeStep(0, 0, *data.slabReader(0, 0)); }, "already written");
}

TEST(ZarrStoreWriter, RejectsFieldNamesThatAreNotOnePathComponent) {
  TempDir dir;
  for (const char* name : {"../escape", "a/b", ".zarray", "", "brick_range", "meshes"}) {
    DatasetInfo info = singleFieldInfo(ScalarType::UInt8, {4, 4, 4}, 4, 1);
    info.fields[0].name = name;
    EXPECT_THROW(ZarrStoreWriter(dir / "s.zarr", info, {}), renderer::RequestError) << name;
  }
  EXPECT_TRUE(std::filesystem::is_empty(dir.path()));
}

TEST(ZarrStoreWriter, RejectsDescriptionsTheReaderWouldRefuse) {
  TempDir dir;
  DatasetInfo nanSpacing = singleFieldInfo(ScalarType::UInt8, {4, 4, 4}, 4, 1);
  nanSpacing.grid.spacing.x = std::nan("");
  expectRequestError([&] { ZarrStoreWriter(dir / "s.zarr", nanSpacing, {}); }, "spacing");
  DatasetInfo floatMissing = singleFieldInfo(ScalarType::Float32, {4, 4, 4}, 4, 1);
  floatMissing.fields[0].missingValue = -1e34;
  expectRequestError([&] { ZarrStoreWriter(dir / "s.zarr", floatMissing, {}); }, "NaN");
  DatasetInfo wideMissing = singleFieldInfo(ScalarType::UInt8, {4, 4, 4}, 4, 1);
  wideMissing.fields[0].missingValue = 300;
  expectRequestError([&] { ZarrStoreWriter(dir / "s.zarr", wideMissing, {}); }, "missing_value");
  renderer::StoreWriteOptions badLevel;
  badLevel.compressionLevel = 10;
  expectRequestError([&] { ZarrStoreWriter(dir / "s.zarr", singleFieldInfo(ScalarType::UInt8), badLevel); }, "level");
  EXPECT_TRUE(std::filesystem::is_empty(dir.path()));
}

TEST(ZarrStoreWriter, InputErrorPropagatesAndLeavesTheStepUnwritten) {
  class FailingReader final : public renderer::SlabReader {
  public:
    ScalarType type() const override { return ScalarType::UInt8; }
    Index3 dims() const override { return {4, 4, 8}; }
    void readSlab(std::int64_t z0, std::int64_t, std::span<std::byte> out) override {
      if (z0 > 0) throw renderer::DataError("input.raw is truncated");
      std::fill(out.begin(), out.end(), std::byte{1});
    }
  };
  TempDir dir;
  MemoryDataset data(singleFieldInfo(ScalarType::UInt8, {4, 4, 8}, 4, 1));
  ZarrStoreWriter writer(dir / "s.zarr", data.info(), {});
  FailingReader failing;
  expectDataError([&] { writer.writeStep(0, 0, failing); }, "input.raw is truncated");
  expectRequestError([&] { writer.commit(); }, "u8 step 0");
  writer.writeStep(0, 0, *data.slabReader(0, 0)); // a retry succeeds
  writer.commit();
  expectSameVoxels(ZarrStore(dir / "s.zarr"), data);
}

TEST(ParseCompressorName, KnowsTheThreeNames) {
  EXPECT_EQ(renderer::parseCompressorName("none"), Compressor::None);
  EXPECT_EQ(renderer::parseCompressorName("lz4"), Compressor::BloscLz4);
  EXPECT_EQ(renderer::parseCompressorName("zstd"), Compressor::BloscZstd);
  expectRequestError([] { renderer::parseCompressorName("gzip"); }, "gzip");
}

} // namespace
} // namespace apbr::test
