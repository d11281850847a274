#include "io_test_util.hpp"

#include <glm/gtc/matrix_access.hpp>

#include <algorithm>

namespace apbr::test {
namespace {

std::vector<std::uint16_t> pattern16(std::size_t n) {
  std::vector<std::uint16_t> values(n);
  for (std::size_t i = 0; i < n; ++i) values[i] = static_cast<std::uint16_t>(i * 2654435761u >> 16);
  return values;
}

std::vector<std::uint8_t> bigEndian(const std::vector<std::uint16_t>& values) {
  std::vector<std::uint8_t> bytes;
  for (auto v : values) {
    bytes.push_back(static_cast<std::uint8_t>(v >> 8));
    bytes.push_back(static_cast<std::uint8_t>(v & 0xff));
  }
  return bytes;
}

std::filesystem::path writeAttached(const TempDir& dir, const std::string& name, const std::string& header,
                                    const std::vector<std::uint8_t>& data) {
  std::vector<std::uint8_t> file(header.begin(), header.end());
  file.insert(file.end(), data.begin(), data.end());
  writeValues(dir / name, file);
  return dir / name;
}

glm::dvec3 world(const renderer::GridGeometry& g, glm::dvec3 index) {
  return glm::dvec3(g.worldFromIndex() * glm::dvec4(index, 1.0));
}

TEST(NrrdReader, ReadsAnAttachedBigEndianRawHeader) {
  TempDir dir;
  const auto values = pattern16(4 * 3 * 5);
  const auto path = writeAttached(dir, "a.nrrd",
                                  "NRRD0004\n# a comment\ntype: unsigned short\ndimension: 3\nsizes: 4 3 5\n"
                                  "endian: big\nencoding: raw\nspacings: 0.5 0.25 2\nkey:=value\n\n",
                                  bigEndian(values));
  const auto volume = renderer::openInputVolume(path.string(), {});
  const auto& d = volume->description();
  EXPECT_EQ(d.type, ScalarType::UInt16);
  EXPECT_EQ(d.grid.dims, (Index3{4, 3, 5}));
  EXPECT_EQ(d.grid.spacing, glm::dvec3(0.5, 0.25, 2.0));
  EXPECT_EQ(asValues<std::uint16_t>(readStep(*volume, 0, 2)), values);
}

TEST(NrrdReader, ReadsAttachedGzipWithSpaceDirectionsAndOrigin) {
  TempDir dir;
  std::vector<float> values(6 * 5 * 4);
  for (std::size_t i = 0; i < values.size(); ++i) values[i] = 0.5f * static_cast<float>(i) - 3.0f;
  const auto packed = gzipBytes(values.data(), values.size() * 4);
  // A rotation of 90 degrees about z with spacings 2, 3, 4, and an origin.
  const auto path = writeAttached(dir, "g.nrrd",
                                  "NRRD0005\ntype: float\ndimension: 3\nspace: left-posterior-superior\n"
                                  "sizes: 6 5 4\nspace directions: (0,2,0) (-3,0,0) (0,0,4)\n"
                                  "space origin: (10,20,30)\nendian: little\nencoding: gz\n\n",
                                  packed);
  const auto volume = renderer::openInputVolume(path.string(), {});
  const auto& g = volume->description().grid;
  EXPECT_EQ(g.spacing, glm::dvec3(2.0, 3.0, 4.0));
  for (const glm::dvec3 index : {glm::dvec3(0, 0, 0), glm::dvec3(1, 0, 0), glm::dvec3(2, 3, 1), glm::dvec3(5, 4, 3)}) {
    const glm::dvec3 expected = glm::dvec3(10, 20, 30) + index.x * glm::dvec3(0, 2, 0) + index.y * glm::dvec3(-3, 0, 0) +
                                index.z * glm::dvec3(0, 0, 4);
    EXPECT_LT(glm::length(world(g, index) - expected), 1e-12);
  }
  EXPECT_EQ(asValues<float>(readStep(*volume, 0)), values);
}

TEST(NrrdReader, ReadsDetachedDataWithByteSkip) {
  TempDir dir;
  const auto values = pattern16(3 * 3 * 3);
  std::vector<std::uint8_t> file(17, 0xab);
  const auto* p = reinterpret_cast<const std::uint8_t*>(values.data());
  file.insert(file.end(), p, p + values.size() * 2);
  writeValues(dir / "d.raw", file);
  writeText(dir / "d.nhdr", "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 3 3 3\nendian: little\n"
                            "encoding: raw\nbyte skip: 17\ndata file: d.raw\n");
  const auto a = renderer::openInputVolume((dir / "d.nhdr").string(), {});
  EXPECT_EQ(asValues<std::uint16_t>(readStep(*a, 0)), values);
  // byte skip -1: the data are the file's last bytes.
  writeText(dir / "e.nhdr", "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 3 3 3\nendian: little\n"
                            "encoding: raw\nbyte skip: -1\ndata file: d.raw\n");
  const auto b = renderer::openInputVolume((dir / "e.nhdr").string(), {});
  EXPECT_EQ(asValues<std::uint16_t>(readStep(*b, 0)), values);
}

TEST(NrrdReader, ReadsNumberedDataFilesAndLists) {
  TempDir dir;
  const auto values = pattern16(4 * 2 * 6);
  for (int k = 0; k < 6; ++k) {
    const std::vector<std::uint16_t> slice(values.begin() + k * 8, values.begin() + (k + 1) * 8);
    char name[32];
    std::snprintf(name, sizeof name, "s%03d.raw", 2 * k + 1);
    writeValues(dir / name, slice);
  }
  writeText(dir / "p.nhdr", "NRRD0004\ntype: short\ndimension: 3\nsizes: 4 2 6\nendian: little\nencoding: raw\n"
                            "data file: s%03d.raw 1 11 2\n");
  const auto a = renderer::openInputVolume((dir / "p.nhdr").string(), {});
  EXPECT_EQ(asValues<std::uint16_t>(readStep(*a, 0, 4)), values);
  // The same slices named one by one (LIST with sub-dimension 2: one slice per file).
  writeText(dir / "l.nhdr", "NRRD0004\ntype: short\ndimension: 3\nsizes: 4 2 6\nendian: little\nencoding: raw\n"
                            "data file: LIST 2\ns001.raw\ns003.raw\ns005.raw\ns007.raw\ns009.raw\ns011.raw\n");
  const auto b = renderer::openInputVolume((dir / "l.nhdr").string(), {});
  EXPECT_EQ(asValues<std::uint16_t>(readStep(*b, 0, 5)), values);
}

TEST(NrrdReader, MissingFileInAListIsADataErrorNamingIt) {
  TempDir dir;
  for (int k = 1; k <= 4; ++k)
    if (k != 3) writeValues(dir / ("q." + std::to_string(k)), std::vector<std::uint8_t>(16));
  writeText(dir / "q.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 4 4\nencoding: raw\ndata file: q.%d 1 4 1\n");
  expectError<DataError>([&] { renderer::openInputVolume((dir / "q.nhdr").string(), {}); },
                         {"q.nhdr", "data file 3 of 4", "q.3", "no such file"});
}

TEST(NrrdReader, FourthAxisBecomesTimeSteps) {
  TempDir dir;
  std::vector<std::uint8_t> values(3 * 2 * 2 * 4);
  for (std::size_t i = 0; i < values.size(); ++i) values[i] = static_cast<std::uint8_t>(i);
  const auto path = writeAttached(dir, "t.nrrd",
                                  "NRRD0004\ntype: uint8\ndimension: 4\nsizes: 3 2 2 4\nkinds: space space space time\n"
                                  "spacings: 1 1 1 0.5\naxis mins: nan nan nan 10\nencoding: raw\n\n",
                                  values);
  const auto volume = renderer::openInputVolume(path.string(), {});
  const auto& d = volume->description();
  EXPECT_EQ(d.grid.dims, (Index3{3, 2, 2}));
  EXPECT_EQ(d.timeValues, (std::vector<double>{10.0, 10.5, 11.0, 11.5}));
  for (std::int64_t t = 3; t >= 0; --t) { // backwards: each step reopens the stream
    const auto out = asValues<std::uint8_t>(readStep(*volume, t));
    EXPECT_EQ(out, std::vector<std::uint8_t>(values.begin() + t * 12, values.begin() + (t + 1) * 12));
  }
}

TEST(NrrdReader, VectorVolumesAreRejected) {
  TempDir dir;
  const auto path = writeAttached(dir, "v.nrrd",
                                  "NRRD0004\ntype: float\ndimension: 4\nsizes: 3 2 2 2\nkinds: vector space space space\n"
                                  "endian: little\nencoding: raw\n\n",
                                  std::vector<std::uint8_t>(3 * 8 * 4));
  expectError<DataError>([&] { renderer::openInputVolume(path.string(), {}); }, {"v.nrrd", "3 values per voxel"});
}

TEST(NrrdReader, BadHeadersAreDataErrors) {
  TempDir dir;
  writeValues(dir / "x.raw", std::vector<std::uint8_t>(8));
  writeText(dir / "type.nhdr", "NRRD0004\ntype: block\nblock size: 4\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: x.raw\n");
  expectError<DataError>([&] { renderer::openInputVolume((dir / "type.nhdr").string(), {}); }, {"type.nhdr", "type 'block'"});
  writeText(dir / "enc.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: bzip2\ndata file: x.raw\n");
  expectError<DataError>([&] { renderer::openInputVolume((dir / "enc.nhdr").string(), {}); }, {"enc.nhdr", "bzip2"});
  writeText(dir / "sizes.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2\nencoding: raw\ndata file: x.raw\n");
  expectError<DataError>([&] { renderer::openInputVolume((dir / "sizes.nhdr").string(), {}); }, {"sizes.nhdr", "'sizes'"});
  // Past int64 the cast was undefined (found by tests/fuzz): a clear error instead.
  writeText(dir / "huge.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2.8e39\nencoding: raw\ndata file: x.raw\n");
  expectError<DataError>([&] { renderer::openInputVolume((dir / "huge.nhdr").string(), {}); }, {"huge.nhdr", "below 2^53"});
  writeText(dir / "magic.nrrd", "not a header\n");
  expectError<DataError>([&] { renderer::openInputVolume((dir / "magic.nrrd").string(), {}); }, {"magic.nrrd", "not a NRRD"});
}

TEST(NrrdReader, TruncatedDataFileIsADataError) {
  TempDir dir;
  writeValues(dir / "x.raw", std::vector<std::uint16_t>(2 * 2 * 2 - 1));
  writeText(dir / "t.nhdr", "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 2 2 2\nendian: little\nencoding: raw\ndata file: x.raw\n");
  expectError<DataError>([&] { renderer::openInputVolume((dir / "t.nhdr").string(), {}); }, {"x.raw", "truncated", "14 bytes", "16"});
}

TEST(NrrdReader, CorruptGzipIsADataErrorWhenRead) {
  TempDir dir;
  std::vector<std::uint16_t> values(32 * 32 * 32);
  for (std::size_t i = 0; i < values.size(); ++i) values[i] = static_cast<std::uint16_t>((i * i) % 5003);
  auto packed = gzipBytes(values.data(), values.size() * 2);
  for (std::size_t i = packed.size() / 3; i < packed.size() / 3 + 16; ++i) packed[i] ^= 0x5a;
  writeValues(dir / "c.raw.gz", packed);
  writeText(dir / "c.nhdr", "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 32 32 32\nendian: little\nencoding: gzip\n"
                            "data file: c.raw.gz\n");
  const auto volume = renderer::openInputVolume((dir / "c.nhdr").string(), {});
  expectError<DataError>([&] { readStep(*volume, 0, 8); }, {"c.raw.gz", "gzip"});
  // Data that are not gzip at all are caught when the stream opens.
  writeValues(dir / "n.raw.gz", std::vector<std::uint8_t>(100, 7));
  writeText(dir / "n.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: gzip\ndata file: n.raw.gz\n");
  const auto notGzip = renderer::openInputVolume((dir / "n.nhdr").string(), {});
  expectError<DataError>([&] { readStep(*notGzip, 0); }, {"n.raw.gz", "not gzip"});
}

TEST(NrrdReader, ReadsTheNucleonsOldStyleDatafileHeader) {
  APBR_REQUIRE_SHARED_DATA();
  const auto volume = renderer::openInputVolume(sharedData("nucleon/nucleon.nrrd").string(), {});
  const auto& d = volume->description();
  EXPECT_EQ(d.type, ScalarType::UInt8);
  EXPECT_EQ(d.grid.dims, (Index3{41, 41, 41}));
  EXPECT_EQ(d.grid.spacing, glm::dvec3(1.0));
  const auto out = asValues<std::uint8_t>(readStep(*volume, 0, 7));
  EXPECT_EQ(out, readFileBytes(sharedData("nucleon/nucleon.raw")));
}

TEST(NrrdReader, ReadsTheHeadsqSliceFilePattern) {
  APBR_REQUIRE_SHARED_DATA();
  const auto volume = renderer::openInputVolume(sharedData("headsq/quarter.nhdr").string(), {});
  const auto& d = volume->description();
  EXPECT_EQ(d.type, ScalarType::Int16);
  EXPECT_EQ(d.grid.dims, (Index3{64, 64, 93}));
  EXPECT_NEAR(d.grid.spacing.x, 3.2, 1e-12);
  EXPECT_NEAR(d.grid.spacing.y, 3.2, 1e-12);
  EXPECT_NEAR(d.grid.spacing.z, 1.5, 1e-12);
  const auto out = readStep(*volume, 0, 16);
  std::vector<std::uint8_t> expected;
  for (int k = 1; k <= 93; ++k) {
    const auto slice = readFileBytes(sharedData("headsq/quarter." + std::to_string(k)));
    ASSERT_EQ(slice.size(), 64u * 64u * 2u);
    expected.insert(expected.end(), slice.begin(), slice.end());
  }
  ASSERT_EQ(out.size(), expected.size());
  EXPECT_EQ(std::memcmp(out.data(), expected.data(), expected.size()), 0);
}

TEST(NrrdReader, OceanFillValuesBecomeNaNAndTheRestIsTheFile) {
  APBR_REQUIRE_SHARED_DATA();
  const auto volume = renderer::openInputVolume(sharedData("ocean/ocean_temp_t03.nhdr").string(), {});
  EXPECT_EQ(volume->description().grid.dims, (Index3{180, 90, 19}));
  const auto out = asValues<float>(readStep(*volume, 0, 5));
  const auto bytes = readFileBytes(sharedData("ocean/ocean_temp_t03.raw"));
  std::vector<float> file(bytes.size() / 4);
  std::memcpy(file.data(), bytes.data(), bytes.size());
  ASSERT_EQ(out.size(), file.size());
  std::size_t missing = 0;
  for (std::size_t i = 0; i < file.size(); ++i) {
    if (file[i] == -1e34f) {
      ++missing;
      EXPECT_TRUE(std::isnan(out[i])) << i;
    } else {
      EXPECT_EQ(out[i], file[i]) << i;
    }
  }
  EXPECT_GT(missing, 0u);
  const auto notes = volume->readingNotes();
  ASSERT_EQ(notes.size(), 1u);
  EXPECT_NE(notes[0].find(std::to_string(missing) + " of " + std::to_string(file.size())), std::string::npos) << notes[0];
  EXPECT_NE(notes[0].find("-1e+34"), std::string::npos) << notes[0];
}

} // namespace
} // namespace apbr::test
