#include "io_test_util.hpp"

#include <algorithm>
#include <numeric>

namespace apbr::test {
namespace {

using renderer::RawLayout;

ReadOptions rawOptions(Index3 dims, const std::string& type, bool bigEndian = false, std::int64_t header = 0) {
  ReadOptions options;
  RawLayout raw;
  raw.dims = dims;
  raw.type = type;
  raw.bigEndian = bigEndian;
  raw.headerBytes = header;
  raw.spacing = {0.5, 1.0, 2.0};
  options.raw = raw;
  return options;
}

std::vector<std::int16_t> rampInt16(std::size_t n) {
  std::vector<std::int16_t> values(n);
  for (std::size_t i = 0; i < n; ++i) values[i] = static_cast<std::int16_t>(static_cast<int>(i * 37 % 65536) - 32768);
  return values;
}

TEST(RawReader, ReadsLittleEndianInt16WithSpacing) {
  TempDir dir;
  const auto values = rampInt16(5 * 4 * 7);
  writeValues(dir / "v.raw", values);
  const auto volume = renderer::openInputVolume((dir / "v.raw").string(), rawOptions({5, 4, 7}, "int16"));
  const auto& d = volume->description();
  EXPECT_EQ(d.type, ScalarType::Int16);
  EXPECT_EQ(d.grid.dims, (Index3{5, 4, 7}));
  EXPECT_EQ(d.grid.spacing, glm::dvec3(0.5, 1.0, 2.0));
  EXPECT_EQ(d.stepCount(), 1);
  EXPECT_EQ(asValues<std::int16_t>(readStep(*volume, 0)), values);
}

TEST(RawReader, SwapsBigEndianBytes) {
  TempDir dir;
  const auto values = rampInt16(6 * 3 * 4);
  std::vector<std::uint8_t> bytes;
  for (std::int16_t v : values) {
    const auto u = static_cast<std::uint16_t>(v);
    bytes.push_back(static_cast<std::uint8_t>(u >> 8));
    bytes.push_back(static_cast<std::uint8_t>(u & 0xff));
  }
  writeValues(dir / "v.raw", bytes);
  const auto volume = renderer::openInputVolume((dir / "v.raw").string(), rawOptions({6, 3, 4}, "short", true));
  EXPECT_EQ(asValues<std::int16_t>(readStep(*volume, 0)), values);
}

TEST(RawReader, SkipsTheHeaderBytes) {
  TempDir dir;
  std::vector<std::uint8_t> bytes(100, 0xee);
  for (int i = 0; i < 4 * 4 * 4; ++i) bytes.push_back(static_cast<std::uint8_t>(i));
  writeValues(dir / "v.raw", bytes);
  const auto volume = renderer::openInputVolume((dir / "v.raw").string(), rawOptions({4, 4, 4}, "uint8", false, 100));
  const auto out = asValues<std::uint8_t>(readStep(*volume, 0));
  EXPECT_EQ(out, std::vector<std::uint8_t>(bytes.begin() + 100, bytes.end()));
}

TEST(RawReader, ConvertsInt32AndFloat64ToFloat32AndSaysSo) {
  TempDir dir;
  std::vector<std::int32_t> ints(3 * 3 * 3);
  std::iota(ints.begin(), ints.end(), -13);
  writeValues(dir / "i.raw", ints);
  const auto a = renderer::openInputVolume((dir / "i.raw").string(), rawOptions({3, 3, 3}, "int32"));
  EXPECT_EQ(a->description().type, ScalarType::Float32);
  EXPECT_EQ(a->description().inputType, "int32");
  ASSERT_FALSE(a->description().notes.empty());
  EXPECT_NE(a->description().notes[0].find("int32 voxels converted to float32"), std::string::npos);
  const auto af = asValues<float>(readStep(*a, 0));
  for (std::size_t i = 0; i < ints.size(); ++i) EXPECT_EQ(af[i], static_cast<float>(ints[i]));

  std::vector<double> doubles(3 * 3 * 3);
  for (std::size_t i = 0; i < doubles.size(); ++i) doubles[i] = 0.25 * static_cast<double>(i) - 1.0;
  writeValues(dir / "d.raw", doubles);
  const auto b = renderer::openInputVolume((dir / "d.raw").string(), rawOptions({3, 3, 3}, "float64"));
  const auto bf = asValues<float>(readStep(*b, 0));
  for (std::size_t i = 0; i < doubles.size(); ++i) EXPECT_EQ(bf[i], static_cast<float>(doubles[i]));
}

TEST(RawReader, FileSizeMismatchIsADataErrorWithBothSizes) {
  TempDir dir;
  writeValues(dir / "v.raw", std::vector<std::uint16_t>(10 * 10 * 10));
  expectError<DataError>([&] { renderer::openInputVolume((dir / "v.raw").string(), rawOptions({10, 10, 11}, "uint16")); },
                         {"v.raw", "2000 bytes", "2200 bytes"});
  // Truncated by one byte.
  writeValues(dir / "t.raw", std::vector<std::uint8_t>(10 * 10 * 10 - 1));
  expectError<DataError>([&] { renderer::openInputVolume((dir / "t.raw").string(), rawOptions({10, 10, 10}, "uint8")); },
                         {"t.raw", "999 bytes", "1000 bytes"});
}

TEST(RawReader, UnknownTypeIsARequestError) {
  TempDir dir;
  writeValues(dir / "v.raw", std::vector<std::uint8_t>(8));
  expectError<RequestError>([&] { renderer::openInputVolume((dir / "v.raw").string(), rawOptions({2, 2, 2}, "float16")); },
                            {"float16", "unknown"});
}

TEST(RawReader, HeaderlessFileWithoutLayoutIsADataError) {
  TempDir dir;
  writeValues(dir / "v.raw", std::vector<std::uint8_t>(8));
  expectError<DataError>([&] { renderer::openInputVolume((dir / "v.raw").string(), {}); }, {"v.raw", "--raw-dims"});
  expectError<DataError>([&] { renderer::openInputVolume((dir / "absent.raw").string(), {}); }, {"absent.raw", "no such file"});
}

TEST(RawReader, NaNInfinityAndFillValuesBecomeMissing) {
  TempDir dir;
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const float inf = std::numeric_limits<float>::infinity();
  std::vector<float> values{1.5f, nan, -1e34f, 2.5f, inf, -inf, 9.96921e36f, -7.0f};
  writeValues(dir / "f.raw", values);
  const auto volume = renderer::openInputVolume((dir / "f.raw").string(), rawOptions({2, 2, 2}, "float32"));
  const auto out = asValues<float>(readStep(*volume, 0, 1));
  const std::vector<float> expected{1.5f, nan, nan, 2.5f, nan, nan, nan, -7.0f};
  for (std::size_t i = 0; i < out.size(); ++i) EXPECT_TRUE(sameFloat(out[i], expected[i])) << i << ": " << out[i];
  const auto notes = volume->readingNotes();
  ASSERT_EQ(notes.size(), 1u);
  EXPECT_NE(notes[0].find("5 of 8 voxels"), std::string::npos) << notes[0];
  EXPECT_NE(notes[0].find("fill value"), std::string::npos) << notes[0];
  EXPECT_NE(notes[0].find("1 were NaN"), std::string::npos) << notes[0];
}

TEST(RawReader, ExplicitMissingValueBecomesNaNInFloatData) {
  TempDir dir;
  writeValues(dir / "f.raw", std::vector<float>{-999.0f, 1.0f, 2.0f, -999.0f});
  ReadOptions options = rawOptions({2, 2, 1}, "float32");
  options.missingValue = -999.0;
  const auto volume = renderer::openInputVolume((dir / "f.raw").string(), options);
  const auto out = asValues<float>(readStep(*volume, 0));
  EXPECT_TRUE(std::isnan(out[0]) && std::isnan(out[3]));
  EXPECT_EQ(out[1], 1.0f);
  EXPECT_FALSE(volume->description().missingValue.has_value()); // float fields use NaN
}

TEST(RawReader, MissingValueOfIntegerDataIsRecordedNotReplaced) {
  TempDir dir;
  writeValues(dir / "u.raw", std::vector<std::uint8_t>{0, 7, 0, 9});
  ReadOptions options = rawOptions({2, 2, 1}, "uint8");
  options.missingValue = 0;
  const auto volume = renderer::openInputVolume((dir / "u.raw").string(), options);
  EXPECT_EQ(volume->description().missingValue, 0.0);
  EXPECT_EQ(asValues<std::uint8_t>(readStep(*volume, 0)), (std::vector<std::uint8_t>{0, 7, 0, 9}));
  const auto notes = volume->readingNotes();
  ASSERT_EQ(notes.size(), 1u);
  EXPECT_NE(notes[0].find("2 of 4 voxels hold the missing value 0"), std::string::npos) << notes[0];
}

TEST(RawReader, ReadsTheWalnutWithTheLayoutOfItsVvd) {
  APBR_REQUIRE_SHARED_DATA();
  // walnut.vvd: <RawData format="uint16" x="128" y="96" z="114">, spacing 0.015625; Voreen writes
  // little-endian, and its VolumeMinMax (max 0.34372473 of 65535) confirms the byte order.
  const auto path = sharedData("walnut/walnut.raw");
  ReadOptions options;
  options.raw = RawLayout{{128, 96, 114}, "uint16", glm::dvec3(0.015625), false, 0};
  const auto volume = renderer::openInputVolume(path.string(), options);
  EXPECT_EQ(volume->description().grid.spacing, glm::dvec3(0.015625));
  const auto out = asValues<std::uint16_t>(readStep(*volume, 0, 64));
  const auto file = readFileBytes(path);
  ASSERT_EQ(out.size() * 2, file.size());
  EXPECT_EQ(std::memcmp(out.data(), file.data(), file.size()), 0);
  const auto max = *std::max_element(out.begin(), out.end());
  EXPECT_NEAR(max, 0.34372473 * 65535.0, 1.0);
}

TEST(RawReader, GzipCompressedRawIsReadAndATruncatedOneFails) {
  TempDir dir;
  std::vector<std::uint16_t> values(20 * 20 * 20);
  for (std::size_t i = 0; i < values.size(); ++i) values[i] = static_cast<std::uint16_t>(i * 7);
  const auto packed = gzipBytes(values.data(), values.size() * 2);
  writeValues(dir / "v.raw.gz", packed);
  const auto volume = renderer::openInputVolume((dir / "v.raw.gz").string(), rawOptions({20, 20, 20}, "uint16"));
  EXPECT_EQ(asValues<std::uint16_t>(readStep(*volume, 0)), values);
  writeValues(dir / "t.raw.gz", std::vector<std::uint8_t>(packed.begin(), packed.begin() + static_cast<long>(packed.size() / 2)));
  const auto truncated = renderer::openInputVolume((dir / "t.raw.gz").string(), rawOptions({20, 20, 20}, "uint16"));
  expectError<DataError>([&] { readStep(*truncated, 0); }, {"t.raw.gz"});
}

} // namespace
} // namespace apbr::test
