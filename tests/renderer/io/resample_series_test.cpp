// Non-uniform axes (resample or reject) and lists of files as time steps.
#include "io_test_util.hpp"

#include <sys/resource.h>

namespace apbr::test {
namespace {

using renderer::NonUniformAxis;
using renderer::RawLayout;

constexpr float kNaN = std::numeric_limits<float>::quiet_NaN();

ReadOptions floatRaw(Index3 dims, const std::string& type = "float32") {
  ReadOptions options;
  options.raw = RawLayout{dims, type, glm::dvec3(1.0), false, 0};
  return options;
}

void expectFloats(const std::vector<float>& actual, const std::vector<float>& expected) {
  ASSERT_EQ(actual.size(), expected.size());
  for (std::size_t i = 0; i < actual.size(); ++i)
    EXPECT_TRUE(sameFloat(actual[i], expected[i])) << "voxel " << i << ": " << actual[i] << " vs " << expected[i];
}

TEST(Resample, NonUniformZIsInterpolatedAndMissingSpreadsToItsNeighbours) {
  TempDir dir;
  // Two columns (x = 0, 1) over four slices at z = 0, 1, 3, 4.
  writeValues(dir / "v.raw", std::vector<float>{0, 5, 10, kNaN, 30, 7, 40, 8});
  ReadOptions options = floatRaw({2, 1, 4});
  options.axisPositions[2] = {0, 1, 3, 4};
  const auto volume = renderer::openInputVolume((dir / "v.raw").string(), options);
  const auto& d = volume->description();
  EXPECT_EQ(d.grid.dims, (Index3{2, 1, 5}));
  EXPECT_EQ(d.grid.spacing.z, 1.0);
  EXPECT_EQ(d.grid.origin.z, 0.0);
  // z = 2 lies between 10 / NaN (z = 1) and 30 / 7 (z = 3).
  expectFloats(asValues<float>(readStep(*volume, 0, 2)), {0, 5, 10, kNaN, 20, kNaN, 30, 7, 40, 8});
  bool noted = false;
  for (const auto& note : d.notes) noted = noted || note.find("axis z is non-uniform") != std::string::npos;
  EXPECT_TRUE(noted);
}

TEST(Resample, NonUniformXOfIntegersGivesFloat32AndTheMissingValueBecomesNaN) {
  TempDir dir;
  writeValues(dir / "u.raw", std::vector<std::uint8_t>{10, 20, 40, 255, 50, 60});
  ReadOptions options = floatRaw({3, 2, 1}, "uint8");
  options.missingValue = 255;
  options.axisPositions[0] = {0, 2, 3};
  const auto volume = renderer::openInputVolume((dir / "u.raw").string(), options);
  EXPECT_EQ(volume->description().type, ScalarType::Float32);
  EXPECT_FALSE(volume->description().missingValue.has_value());
  EXPECT_EQ(volume->description().grid.dims, (Index3{4, 2, 1}));
  expectFloats(asValues<float>(readStep(*volume, 0)), {10, 15, 20, 40, kNaN, kNaN, 50, 60});
}

TEST(Resample, EvenlySpacedPositionsOnlySetSpacingAndOrigin) {
  TempDir dir;
  const std::vector<std::uint8_t> values{1, 2, 3, 4, 5, 6, 7, 8};
  writeValues(dir / "u.raw", values);
  ReadOptions options = floatRaw({2, 1, 4}, "uint8");
  options.axisPositions[2] = {10, 12, 14, 16};
  const auto volume = renderer::openInputVolume((dir / "u.raw").string(), options);
  const auto& d = volume->description();
  EXPECT_EQ(d.type, ScalarType::UInt8);
  EXPECT_EQ(d.grid.dims, (Index3{2, 1, 4}));
  EXPECT_EQ(d.grid.spacing.z, 2.0);
  EXPECT_EQ(d.grid.origin.z, 10.0);
  EXPECT_EQ(asValues<std::uint8_t>(readStep(*volume, 0)), values);
}

TEST(Resample, OneTinyGapDoesNotExplodeTheGrid) {
  TempDir dir;
  writeValues(dir / "v.raw", std::vector<float>{1, 2, 3});
  ReadOptions options = floatRaw({1, 1, 3});
  options.axisPositions[2] = {0, 0.001, 100};
  const auto volume = renderer::openInputVolume((dir / "v.raw").string(), options);
  EXPECT_EQ(volume->description().grid.dims[2], 24); // 8x the 3 input samples
  const auto out = asValues<float>(readStep(*volume, 0, 5));
  EXPECT_EQ(out.front(), 1.0f);
  EXPECT_EQ(out.back(), 3.0f);
  EXPECT_NE(volume->description().notes.back().find("capped"), std::string::npos) << volume->description().notes.back();
}

TEST(Resample, RejectIsADataErrorNamingTheAxis) {
  TempDir dir;
  writeValues(dir / "v.raw", std::vector<float>(8));
  ReadOptions options = floatRaw({2, 1, 4});
  options.axisPositions[2] = {0, 1, 3, 4};
  options.nonUniform = NonUniformAxis::Reject;
  expectError<DataError>([&] { renderer::openInputVolume((dir / "v.raw").string(), options); },
                         {"v.raw", "axis z is non-uniform", "reject"});
}

TEST(Resample, PositionsThatDoNotFitTheAxisAreRequestErrors) {
  TempDir dir;
  writeValues(dir / "v.raw", std::vector<float>(8));
  ReadOptions options = floatRaw({2, 1, 4});
  options.axisPositions[2] = {0, 1, 3};
  expectError<RequestError>([&] { renderer::openInputVolume((dir / "v.raw").string(), options); }, {"3 given", "4 samples"});
  options.axisPositions[2] = {0, 1, 1, 4};
  expectError<RequestError>([&] { renderer::openInputVolume((dir / "v.raw").string(), options); }, {"must increase"});
}

const std::vector<double> kOceanDepths{0, 10, 20, 30, 50, 75, 100, 125, 150, 200, 250, 300, 400, 500, 600, 700, 800, 900, 1000};

TEST(Resample, OceanDepthAxisIsResampledTo10MetreSteps) {
  APBR_REQUIRE_SHARED_DATA();
  ReadOptions options;
  options.axisPositions[2] = kOceanDepths;
  const auto path = sharedData("ocean/ocean_temp_t00.nhdr");
  const auto volume = renderer::openInputVolume(path.string(), options);
  const auto& d = volume->description();
  EXPECT_EQ(d.grid.dims, (Index3{180, 90, 101}));
  EXPECT_DOUBLE_EQ(d.grid.spacing.z, 10.0);
  const auto out = asValues<float>(readStep(*volume, 0, 16));
  const auto original = asValues<float>(readStep(*renderer::openInputVolume(path.string(), {}), 0));
  const std::size_t slice = 180 * 90;
  auto in = [&](std::size_t k, std::size_t i) { return original[k * slice + i]; };
  std::size_t checked = 0;
  for (std::size_t i = 0; i < slice; i += 7) {
    // Depth 200 m is input slice 9 and output slice 20; 40 m lies halfway between 30 and 50 m.
    EXPECT_TRUE(sameFloat(out[20 * slice + i], in(9, i)));
    const float a = in(3, i), b = in(4, i);
    const float expected = std::isnan(a) || std::isnan(b) ? kNaN : a + 0.5f * (b - a);
    EXPECT_NEAR(std::isnan(expected) ? 0.0f : out[4 * slice + i], std::isnan(expected) ? 0.0f : expected, 1e-5f);
    EXPECT_EQ(std::isnan(out[4 * slice + i]), std::isnan(expected));
    ++checked;
  }
  EXPECT_GT(checked, 1000u);
}

TEST(Series, FilesBecomeStepsInOrder) {
  TempDir dir;
  std::vector<std::string> inputs;
  for (int t = 0; t < 3; ++t) {
    const std::string stem = numbered("s", t, "");
    const std::string name = stem + ".nhdr";
    writeValues(dir / (stem + ".raw"), std::vector<std::uint8_t>(2 * 2 * 2, static_cast<std::uint8_t>(t * 10)));
    const std::string header = "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: " + stem + ".raw\n";
    writeText(dir / name, header);
    inputs.push_back((dir / name).string());
  }
  const auto series = renderer::openInputSeries(inputs, {});
  EXPECT_EQ(series->description().timeValues, (std::vector<double>{0, 1, 2}));
  EXPECT_EQ(series->description().fileBytes, 3 * 8 + 3 * static_cast<std::int64_t>(std::filesystem::file_size(inputs[0])));
  for (std::int64_t t = 0; t < 3; ++t)
    EXPECT_EQ(asValues<std::uint8_t>(readStep(*series, t)), std::vector<std::uint8_t>(8, static_cast<std::uint8_t>(t * 10)));
}

TEST(Series, AFileWithAnotherGridOrTypeIsADataErrorNamingIt) {
  TempDir dir;
  writeValues(dir / "a.raw", std::vector<std::uint8_t>(8));
  writeText(dir / "a.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: a.raw\n");
  writeText(dir / "b.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 4 1\nencoding: raw\ndata file: a.raw\n");
  writeText(dir / "c.nhdr", "NRRD0004\ntype: int8\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: a.raw\n");
  const std::string a = (dir / "a.nhdr").string();
  expectError<DataError>([&] { renderer::openInputSeries({a, a, (dir / "b.nhdr").string()}, {}); }, {"b.nhdr", "2x4x1", "a.nhdr"});
  expectError<DataError>([&] { renderer::openInputSeries({a, (dir / "c.nhdr").string()}, {}); }, {"c.nhdr", "float32", "uint8"});
}

// Lowers the open-file limit for one test and restores it.
class OpenFileLimit {
public:
  explicit OpenFileLimit(rlim_t limit) {
    getrlimit(RLIMIT_NOFILE, &saved_);
    rlimit lowered = saved_;
    lowered.rlim_cur = std::min(limit, saved_.rlim_cur);
    setrlimit(RLIMIT_NOFILE, &lowered);
  }
  ~OpenFileLimit() { setrlimit(RLIMIT_NOFILE, &saved_); }
  OpenFileLimit(const OpenFileLimit&) = delete;
  OpenFileLimit& operator=(const OpenFileLimit&) = delete;

private:
  rlimit saved_{};
};

TEST(Series, ManyFilesAreNotAllHeldOpen) {
  TempDir dir;
  std::vector<std::string> inputs;
  for (int t = 0; t < 300; ++t) {
    inputs.push_back((dir / numbered("t", t, ".raw")).string());
    writeValues(inputs.back(), std::vector<std::uint16_t>(4 * 3 * 2, static_cast<std::uint16_t>(t)));
  }
  ReadOptions options;
  options.raw = RawLayout{{4, 3, 2}, "uint16", glm::dvec3(1.0), false, 0};
  const OpenFileLimit limit(100);
  const auto series = renderer::openInputSeries(inputs, options);
  ASSERT_EQ(series->description().stepCount(), 300);
  for (std::int64_t t = 0; t < 300; ++t)
    ASSERT_EQ(asValues<std::uint16_t>(readStep(*series, t)), std::vector<std::uint16_t>(24, static_cast<std::uint16_t>(t)));
}

TEST(Series, OceanMonthsAreTwelveSteps) {
  APBR_REQUIRE_SHARED_DATA();
  std::vector<std::string> inputs;
  for (int t = 0; t < 12; ++t) {
    char name[64];
    std::snprintf(name, sizeof name, "ocean/ocean_temp_t%02d.nhdr", t);
    inputs.push_back(sharedData(name).string());
  }
  const auto series = renderer::openInputSeries(inputs, {});
  ASSERT_EQ(series->description().stepCount(), 12);
  const auto july = asValues<float>(readStep(*series, 6, 19));
  const auto alone = asValues<float>(readStep(*renderer::openInputVolume(inputs[6], {}), 0, 19));
  expectFloats(july, alone);
}

} // namespace
} // namespace apbr::test
