#include "store_test_util.hpp"

#include "test_support.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <fstream>
#include <algorithm>
#include <functional>
#include <random>

namespace apbr::test {
namespace {

namespace fs = std::filesystem;
using renderer::Compressor;
using renderer::ZarrStore;

std::vector<char> readBytes(const fs::path& file) {
  std::ifstream in(file, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), {}};
}

void writeBytes(const fs::path& file, const std::vector<char>& bytes) {
  std::ofstream out(file, std::ios::binary | std::ios::trunc);
  out.write(bytes.data(), static_cast<std::streamsize>(bytes.size()));
}

void editJson(const fs::path& file, const std::function<void(nlohmann::json&)>& edit) {
  nlohmann::json j;
  {
    std::ifstream in(file);
    j = nlohmann::json::parse(in);
  }
  edit(j);
  std::ofstream(file, std::ios::trunc) << j.dump();
}

/// A brick's decoded bytes: 16^3 float32 voxels, behind their 4-byte CRC-32 when checksummed.
constexpr std::size_t kBrickBytes = 16u * 16 * 16 * 4;
constexpr std::size_t kChecksummedBrickBytes = kBrickBytes + 4;

/// A small float32 store (3 x 2 x 1 bricks of 16, one step) to damage; its bricks checksummed
/// (the writer's default) unless `checksums` is false.
class StoreCorruption : public testing::Test {
protected:
  void write(Compressor compressor, bool checksums = true) {
    data_ = std::make_unique<MemoryDataset>(singleFieldInfo(ScalarType::Float32, {40, 20, 5}, 16, 1));
    fillPattern(*data_);
    renderer::StoreWriteOptions options;
    options.compressor = compressor;
    options.checksums = checksums;
    writeStore(*data_, path(), options);
  }
  fs::path path() const { return dir_ / "s.zarr"; }
  fs::path chunk() const { return path() / "f32/0/0.0.1.2"; }
  void readDamagedBrick(const std::string& needle) {
    const ZarrStore store(path());
    expectDataError([&] { store.readBrick(0, 0, {2, 1, 0}); }, needle);
  }
  void openDamagedStore(const std::string& needle) {
    expectDataError([&] { ZarrStore store(path()); }, needle);
  }

  TempDir dir_;
  std::unique_ptr<MemoryDataset> data_;
};

TEST_F(StoreCorruption, TruncatedCompressedChunkIsADataErrorNamingIt) {
  write(Compressor::BloscLz4);
  std::vector<char> bytes = readBytes(chunk());
  bytes.resize(bytes.size() / 2);
  writeBytes(chunk(), bytes);
  readDamagedBrick("0.0.1.2");
  readDamagedBrick("truncated");
}

TEST_F(StoreCorruption, ChunkShorterThanABloscHeaderIsADataError) {
  write(Compressor::BloscZstd);
  std::vector<char> bytes = readBytes(chunk());
  bytes.resize(9);
  writeBytes(chunk(), bytes);
  readDamagedBrick("too short for a Blosc header");
}

TEST_F(StoreCorruption, FlippedSizeBytesInTheBloscHeaderAreADataError) {
  write(Compressor::BloscLz4);
  const std::vector<char> original = readBytes(chunk());
  for (int byte : {4, 5, 6, 12, 13}) { // nbytes and cbytes
    std::vector<char> bytes = original;
    bytes[static_cast<std::size_t>(byte)] = static_cast<char>(bytes[static_cast<std::size_t>(byte)] ^ 0x5a);
    writeBytes(chunk(), bytes);
    SCOPED_TRACE("flipped header byte " + std::to_string(byte));
    readDamagedBrick("Blosc header");
  }
}

TEST_F(StoreCorruption, EverySingleByteHeaderFlipIsAnErrorOrACleanRead) {
  // Blosc has no checksum, so a flip of, say, the type size can decode to other values; what must
  // never happen is a crash or an over-read (this runs under ASan too).
  write(Compressor::BloscLz4);
  const std::vector<char> original = readBytes(chunk());
  int errors = 0;
  for (std::size_t byte = 0; byte < 16; ++byte)
    for (int mask : {0x01, 0x02, 0x10, 0x80, 0xff}) {
      std::vector<char> bytes = original;
      bytes[byte] = static_cast<char>(bytes[byte] ^ mask);
      writeBytes(chunk(), bytes);
      const ZarrStore store(path());
      try {
        EXPECT_EQ(store.readBrick(0, 0, {2, 1, 0}).byteSize(), 16u * 16 * 16 * 4);
      } catch (const renderer::DataError&) {
        ++errors;
      }
    }
  EXPECT_GT(errors, 20) << "most header damage is detected";
}

TEST_F(StoreCorruption, PayloadDamageWithoutChecksumsIsAnErrorOrACleanRead) {
  // Without checksums some damage decodes to other voxels: what must never happen is a crash or
  // an over-read (this runs under ASan too).
  write(Compressor::BloscZstd, false);
  const std::vector<char> original = readBytes(chunk());
  ASSERT_GT(original.size(), 64u);
  std::mt19937 random(1234);
  for (int trial = 0; trial < 100; ++trial) {
    std::vector<char> bytes = original;
    for (int k = 0; k < 4; ++k) {
      const std::size_t at = 16 + random() % (bytes.size() - 16);
      bytes[at] = static_cast<char>(bytes[at] ^ static_cast<char>(1 + random() % 255));
    }
    writeBytes(chunk(), bytes);
    const ZarrStore store(path());
    try {
      (void)store.readBrick(0, 0, {2, 1, 0});
    } catch (const renderer::DataError& e) {
      EXPECT_NE(std::string(e.what()).find("0.0.1.2"), std::string::npos) << e.what();
    }
  }
}

TEST_F(StoreCorruption, PayloadDamageWithChecksumsIsAnErrorOrTheSameVoxels) {
  // With the CRC-32 behind every brick, damage that still decompresses is caught as well: each
  // read either fails naming the chunk or returns exactly the voxels written.
  for (const Compressor compressor : {Compressor::BloscLz4, Compressor::BloscZstd}) {
    write(compressor);
    const auto good = ZarrStore(path()).readBrick(0, 0, {2, 1, 0});
    const std::vector<char> original = readBytes(chunk());
    ASSERT_GT(original.size(), 64u);
    std::mt19937 random(1234);
    int checksumErrors = 0;
    for (int trial = 0; trial < 200; ++trial) {
      std::vector<char> bytes = original;
      const std::size_t at = 16 + random() % (bytes.size() - 16); // past Blosc's header
      bytes[at] = static_cast<char>(bytes[at] ^ static_cast<char>(1 + random() % 255));
      writeBytes(chunk(), bytes);
      const ZarrStore store(path());
      try {
        const auto read = store.readBrick(0, 0, {2, 1, 0});
        ASSERT_EQ(read.byteSize(), good.byteSize());
        EXPECT_TRUE(std::equal(read.data(), read.data() + read.byteSize(), good.data()))
            << "byte " << at << " damaged: other voxels read back with no error";
      } catch (const renderer::DataError& e) {
        EXPECT_NE(std::string(e.what()).find("0.0.1.2"), std::string::npos) << e.what();
        if (std::string(e.what()).find("CRC-32") != std::string::npos) ++checksumErrors;
      }
    }
    // The checksum, not only the decompressor, is what finds some of them.
    EXPECT_GT(checksumErrors, 0);
    fs::remove_all(path());
  }
}

TEST_F(StoreCorruption, TheLastByteFlippedDecodesToOtherVoxelsUnlessChecksummed) {
  // An LZ4 stream ends in literals, so the chunk's last byte is a voxel byte (or a byte of a
  // block Blosc stored as is): flipped, it decompresses cleanly to different voxels.
  for (const bool checksums : {false, true}) {
    SCOPED_TRACE(checksums ? "checksummed" : "no checksums");
    write(Compressor::BloscLz4, checksums);
    const auto good = ZarrStore(path()).readBrick(0, 0, {2, 1, 0});
    std::vector<char> bytes = readBytes(chunk());
    bytes.back() = static_cast<char>(bytes.back() ^ 0x01);
    writeBytes(chunk(), bytes);
    if (checksums) {
      readDamagedBrick("CRC-32 does not match");
    } else {
      const auto read = ZarrStore(path()).readBrick(0, 0, {2, 1, 0});
      ASSERT_EQ(read.byteSize(), good.byteSize());
      EXPECT_FALSE(std::equal(read.data(), read.data() + read.byteSize(), good.data()))
          << "the flip should have changed a voxel";
    }
    fs::remove_all(path());
  }
}

TEST_F(StoreCorruption, AnyFlippedByteOfAnUncompressedChecksummedChunkIsACrcError) {
  write(Compressor::None);
  const std::vector<char> original = readBytes(chunk());
  ASSERT_EQ(original.size(), kChecksummedBrickBytes);
  for (std::size_t at = 0; at < original.size(); at += 97) {
    std::vector<char> bytes = original;
    bytes[at] = static_cast<char>(bytes[at] ^ 0x01);
    writeBytes(chunk(), bytes);
    SCOPED_TRACE("flipped byte " + std::to_string(at));
    readDamagedBrick("CRC-32 does not match");
  }
  writeBytes(chunk(), original);
  EXPECT_NO_THROW(ZarrStore(path()).readBrick(0, 0, {2, 1, 0}));
}

TEST_F(StoreCorruption, CompressedChunkLargerThanAnyEncodingIsADataError) {
  write(Compressor::BloscLz4);
  std::vector<char> bytes = readBytes(chunk());
  bytes.resize(kChecksummedBrickBytes + 17, 'x');
  writeBytes(chunk(), bytes);
  readDamagedBrick("more than the");
}

TEST_F(StoreCorruption, UncompressedChunkOfTheWrongSizeIsADataError) {
  for (const bool checksums : {true, false}) {
    SCOPED_TRACE(checksums ? "checksummed" : "no checksums");
    write(Compressor::None, checksums);
    const std::size_t size = checksums ? kChecksummedBrickBytes : kBrickBytes;
    std::vector<char> bytes = readBytes(chunk());
    ASSERT_EQ(bytes.size(), size);
    bytes.push_back(0);
    writeBytes(chunk(), bytes);
    readDamagedBrick("expected exactly " + std::to_string(size));
    bytes.resize(100);
    writeBytes(chunk(), bytes);
    readDamagedBrick("is 100 bytes");
    fs::remove_all(path());
  }
}

TEST_F(StoreCorruption, DirectoryWhereAChunkShouldBeIsADataError) {
  write(Compressor::None);
  fs::remove(chunk());
  fs::create_directory(chunk());
  readDamagedBrick("not a regular file");
}

TEST_F(StoreCorruption, WrongDtypeInZarrayIsADataError) {
  write(Compressor::BloscLz4);
  editJson(path() / "f32/0/.zarray", [](nlohmann::json& j) { j["dtype"] = "<u2"; });
  openDamagedStore("dtype '<u2' does not match field 'f32'");
}

TEST_F(StoreCorruption, BigEndianDtypeIsADataError) {
  write(Compressor::BloscLz4);
  editJson(path() / "f32/0/.zarray", [](nlohmann::json& j) { j["dtype"] = ">f4"; });
  openDamagedStore("big-endian");
}

TEST_F(StoreCorruption, ShapeDisagreeingWithTheMetadataIsADataError) {
  write(Compressor::BloscLz4);
  editJson(path() / "f32/0/.zarray", [](nlohmann::json& j) { j["shape"] = {1, 5, 20, 41}; });
  openDamagedStore("shape [1, 5, 20, 41] does not match the dataset metadata, which needs [1, 5, 20, 40]");
}

TEST_F(StoreCorruption, ChunksOtherThanOneBrickAreADataError) {
  write(Compressor::BloscLz4);
  editJson(path() / "f32/0/.zarray", [](nlohmann::json& j) { j["chunks"] = {1, 8, 8, 8}; });
  openDamagedStore("chunks [1, 8, 8, 8]");
}

TEST_F(StoreCorruption, UnsupportedCompressorIsADataError) {
  write(Compressor::BloscLz4);
  editJson(path() / "f32/0/.zarray", [](nlohmann::json& j) { j["compressor"] = {{"id", "zlib"}, {"level", 1}}; });
  openDamagedStore("is not supported");
}

TEST_F(StoreCorruption, FortranOrderIsADataError) {
  write(Compressor::BloscLz4);
  editJson(path() / "f32/0/.zarray", [](nlohmann::json& j) { j["order"] = "F"; });
  openDamagedStore("order");
}

TEST_F(StoreCorruption, FiltersAreADataError) {
  write(Compressor::BloscLz4);
  editJson(path() / "f32/0/.zarray", [](nlohmann::json& j) { j["filters"] = {{{"id", "delta"}, {"dtype", "<f4"}}}; });
  openDamagedStore("filters are not supported");
}

TEST_F(StoreCorruption, UnknownDimensionSeparatorIsADataError) {
  write(Compressor::BloscLz4);
  editJson(path() / "f32/0/.zarray", [](nlohmann::json& j) { j["dimension_separator"] = "_"; });
  openDamagedStore("dimension_separator");
}

TEST_F(StoreCorruption, WrongJsonTypesInZarrayAreADataError) {
  write(Compressor::BloscLz4);
  editJson(path() / "f32/0/.zarray", [](nlohmann::json& j) { j["order"] = 5; });
  openDamagedStore("f32/0/.zarray': malformed array metadata");
  editJson(path() / "f32/0/.zarray", [](nlohmann::json& j) {
    j["order"] = "C";
    j["compressor"] = {{"id", 7}};
  });
  openDamagedStore("f32/0/.zarray': malformed array metadata");
}

TEST_F(StoreCorruption, InvalidJsonIsADataErrorNamingTheFile) {
  write(Compressor::BloscLz4);
  std::ofstream(path() / "f32/0/.zarray", std::ios::trunc) << "{\"zarr_format\": 2,";
  openDamagedStore("f32/0/.zarray' is not valid JSON");
}

TEST_F(StoreCorruption, MissingZattrsIsADataError) {
  write(Compressor::BloscLz4);
  fs::remove(path() / ".zattrs");
  openDamagedStore(".zattrs' is missing");
}

TEST_F(StoreCorruption, ZattrsWithoutApbrMetadataIsADataError) {
  write(Compressor::BloscLz4);
  std::ofstream(path() / ".zattrs", std::ios::trunc) << "{\"other\": 1}";
  openDamagedStore("no \"apbr\" entry");
}

TEST_F(StoreCorruption, MalformedApbrMetadataIsADataErrorNamingZattrs) {
  write(Compressor::BloscLz4);
  editJson(path() / ".zattrs", [](nlohmann::json& j) { j["apbr"]["brick_size"] = "sixteen"; });
  openDamagedStore(".zattrs': dataset brick_size");
  editJson(path() / ".zattrs", [](nlohmann::json& j) { j["apbr"]["name"] = 5; });
  openDamagedStore(".zattrs'");
}

TEST_F(StoreCorruption, MissingZgroupIsADataError) {
  write(Compressor::BloscLz4);
  fs::remove(path() / ".zgroup");
  openDamagedStore(".zgroup' is missing");
}

TEST_F(StoreCorruption, FieldNameClimbingOutOfTheStoreIsADataError) {
  write(Compressor::BloscLz4);
  editJson(path() / ".zattrs", [](nlohmann::json& j) { j["apbr"]["fields"][0]["name"] = "../f32"; });
  openDamagedStore("cannot be a directory name");
}

TEST_F(StoreCorruption, MissingFieldArrayIsADataError) {
  write(Compressor::BloscLz4);
  fs::remove(path() / "f32/0/.zarray");
  openDamagedStore("f32/0/.zarray' is missing");
}

TEST_F(StoreCorruption, MissingBrickRangeArrayIsADataError) {
  write(Compressor::BloscLz4);
  fs::remove(path() / "brick_range/f32/0/0.0.0.0.0");
  openDamagedStore("brick_range/f32/0/0.0.0.0.0' is missing");
}

TEST_F(StoreCorruption, BrickRangeOfTheWrongShapeIsADataError) {
  write(Compressor::BloscLz4);
  editJson(path() / "brick_range/f32/0/.zarray", [](nlohmann::json& j) { j["shape"] = {1, 1, 2, 3, 3}; });
  openDamagedStore("brick_range/f32/0/.zarray': shape");
}

TEST_F(StoreCorruption, PathThatIsNoDirectoryIsADataError) {
  expectDataError([&] { ZarrStore store(dir_ / "absent.zarr"); }, "absent.zarr' is not a Zarr store");
}

TEST_F(StoreCorruption, MeshListedButAbsentIsADataError) {
  write(Compressor::BloscLz4);
  editJson(path() / ".zattrs", [](nlohmann::json& j) {
    j["apbr"]["meshes"] = {{{"name", "wall"}, {"colour", {1, 1, 1}}, {"opacity", 0.5}}};
  });
  openDamagedStore("meshes/wall/vertices/.zarray' is missing");
}

} // namespace
} // namespace apbr::test
