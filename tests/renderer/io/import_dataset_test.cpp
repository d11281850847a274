// importDataset end to end: real datasets into stores, checked through ZarrStore (and once
// through python3-zarr against nibabel), and bad inputs that must leave no store behind.
#include "io_test_util.hpp"

#include "apbr/renderer/zarr_store.hpp"

#include <cstdio>
#include <sstream>

namespace apbr::test {
namespace {

using renderer::FieldInput;
using renderer::ImportReport;
using renderer::ZarrStore;

std::vector<std::string> oceanInputs() {
  std::vector<std::string> inputs;
  for (int t = 0; t < 12; ++t) {
    char name[64];
    std::snprintf(name, sizeof name, "ocean/ocean_temp_t%02d.nhdr", t);
    inputs.push_back(sharedData(name).string());
  }
  return inputs;
}

const std::vector<double> kOceanDepths{0, 10, 20, 30, 50, 75, 100, 125, 150, 200, 250, 300, 400, 500, 600, 700, 800, 900, 1000};

bool hasNote(const ImportReport& report, const std::string& text) {
  for (const auto& note : report.notes)
    if (note.find(text) != std::string::npos) return true;
  return false;
}

std::string allNotes(const ImportReport& report) {
  std::string text;
  for (const auto& note : report.notes) text += note + "\n";
  return text;
}

void printThroughput(const std::string& what, const ImportReport& report) {
  std::printf("[ throughput ] %s: %.2f MB on disk, %.2f MB of voxels in %.3f s: %.1f MB/s on disk, %.1f MB/s of voxels\n",
              what.c_str(), static_cast<double>(report.inputBytes) / 1e6, static_cast<double>(report.voxelBytes) / 1e6,
              report.seconds, static_cast<double>(report.inputBytes) / 1e6 / report.seconds,
              static_cast<double>(report.voxelBytes) / 1e6 / report.seconds);
  for (const auto& note : report.notes) std::printf("[ note       ] %s\n", note.c_str());
}

// Voxel (x, y, z) of a field's step, read through the store's bricks.
double storeValue(const ZarrStore& store, std::size_t field, std::int64_t step, const Index3& voxel) {
  const std::int64_t b = store.info().brickSize;
  const auto brick = store.readBrick(field, step, {voxel[0] / b, voxel[1] / b, voxel[2] / b});
  return brick.value(voxel[0] % b, voxel[1] % b, voxel[2] % b);
}

TEST(ImportDataset, BrainCh2AndAalBecomeOneStoreWithTheSurface) {
  APBR_REQUIRE_SHARED_DATA();
  TempDir dir;
  ImportRequest request;
  request.out = dir / "brain.zarr";
  request.fields = {FieldInput{"", {sharedData("brain/ch2.nii.gz").string()}},
                    FieldInput{"", {sharedData("brain/aal.nii.gz").string()}}};
  request.meshes = {sharedData("brain/simplify_brain.obj").string()};
  const ImportReport report = renderer::importDataset(request);
  printThroughput("brain ch2 + aal + mesh", report);
  const auto& info = report.info;
  EXPECT_EQ(info.name, "brain");
  ASSERT_EQ(info.fields.size(), 2u);
  EXPECT_EQ(info.fields[0].name, "ch2");
  EXPECT_EQ(info.fields[1].name, "aal");
  EXPECT_EQ(info.fields[1].type, ScalarType::UInt8);
  EXPECT_EQ(info.fields[1].valueMin, 0.0);
  EXPECT_EQ(info.fields[1].valueMax, 116.0); // AAL labels 0-116
  EXPECT_EQ(info.grid.dims, (Index3{181, 217, 181}));
  const glm::dvec4 corner = info.grid.worldFromIndex() * glm::dvec4(0, 0, 0, 1);
  EXPECT_EQ(glm::dvec3(corner), glm::dvec3(-90, -125, -71));
  ASSERT_EQ(info.meshes.size(), 1u);
  EXPECT_EQ(info.meshes[0].name, "simplify_brain");
  EXPECT_FLOAT_EQ(info.meshes[0].opacity, 0.4f);
  EXPECT_GT(report.inputBytes, 3'500'000);
  EXPECT_EQ(report.voxelBytes, 2 * 181 * 217 * 181);

  // Every voxel of both fields against nibabel.
  const ZarrStore store(request.out);
  EXPECT_EQ(store.readMesh(0).triangles.size(), 9064u);
  for (std::size_t f = 0; f < 2; ++f) {
    const auto expected = readFileBytes([&] {
      runPython(dir, "import nibabel as nib, numpy as np\n"
                     "np.asanyarray(nib.load(r'" + request.fields[f].inputs[0] + "').dataobj).astype(np.uint8)"
                     ".ravel(order='F').tofile(r'" + (dir / "ref.bin").string() + "')\n");
      return dir / "ref.bin";
    }());
    ASSERT_EQ(expected.size(), 181u * 217u * 181u);
    const auto counts = info.brickGrid().counts();
    std::size_t mismatches = 0;
    for (std::int64_t bz = 0; bz < counts[2]; ++bz)
      for (std::int64_t by = 0; by < counts[1]; ++by)
        for (std::int64_t bx = 0; bx < counts[0]; ++bx) {
          const auto brick = store.readBrick(f, 0, {bx, by, bz});
          const auto begin = info.brickGrid().voxelBegin({bx, by, bz});
          const auto end = info.brickGrid().voxelEnd({bx, by, bz});
          for (std::int64_t z = begin[2]; z < end[2]; ++z)
            for (std::int64_t y = begin[1]; y < end[1]; ++y)
              for (std::int64_t x = begin[0]; x < end[0]; ++x) {
                const double v = brick.value(x - begin[0], y - begin[1], z - begin[2]);
                mismatches += v != expected[static_cast<std::size_t>((z * 217 + y) * 181 + x)];
              }
        }
    EXPECT_EQ(mismatches, 0u) << "field " << f;
  }
}

TEST(ImportDataset, BrainStoreReadsInPythonZarrAsNibabelReadsTheInput) {
  APBR_REQUIRE_SHARED_DATA();
  TempDir dir;
  ImportRequest request;
  request.out = dir / "ch2.zarr";
  request.fields = {FieldInput{"t1", {sharedData("brain/ch2.nii.gz").string()}}};
  request.write.compressor = renderer::Compressor::BloscZstd;
  request.brickSize = 48;
  renderer::importDataset(request);
  const std::string output = runPython(
      dir, "import zarr, nibabel as nib, numpy as np\n"
           "z = zarr.open(r'" + request.out.string() + "', mode='r')\n"
           "a = z['t1/0'][0]\n" // level 0 of the field's multiscales image
           "b = np.asanyarray(nib.load(r'" + sharedData("brain/ch2.nii.gz").string() + "').dataobj).transpose(2, 1, 0)\n"
           "print('equal' if a.shape == b.shape and (a == b).all() else 'different %s %s' % (a.shape, b.shape))\n");
  EXPECT_NE(output.find("equal"), std::string::npos) << output;
}

TEST(ImportDataset, OceanYearIsMaskedAndItsDepthAxisResampled) {
  APBR_REQUIRE_SHARED_DATA();
  TempDir dir;
  ImportRequest request;
  request.out = dir / "ocean.zarr";
  request.fields = {FieldInput{"", oceanInputs()}};
  request.axisPositions[2] = kOceanDepths;
  request.missingValue = -1e34;
  const ImportReport report = renderer::importDataset(request);
  printThroughput("ocean 12 months", report);
  const auto& info = report.info;
  ASSERT_EQ(info.fields.size(), 1u);
  EXPECT_EQ(info.fields[0].name, "ocean_temp");
  EXPECT_EQ(info.fields[0].type, ScalarType::Float32);
  EXPECT_EQ(info.stepCount(), 12);
  EXPECT_EQ(info.grid.dims, (Index3{180, 90, 101}));
  EXPECT_DOUBLE_EQ(info.grid.spacing.z, 10.0);
  // Sea temperatures, not -1e34.
  EXPECT_GT(info.fields[0].valueMin, -5.0);
  EXPECT_LT(info.fields[0].valueMax, 40.0);
  EXPECT_TRUE(hasNote(report, "axis z is non-uniform")) << allNotes(report);
  EXPECT_TRUE(hasNote(report, "missing and stored as NaN")) << allNotes(report);

  // Depth 100 m is input slice 6 and output slice 10: the store holds the file's values there.
  const ZarrStore store(request.out);
  for (std::int64_t step : {0, 7, 11}) {
    const auto bytes = readFileBytes(oceanInputs()[static_cast<std::size_t>(step)].substr(0, oceanInputs()[0].size() - 5) + ".raw");
    std::vector<float> file(bytes.size() / 4);
    std::memcpy(file.data(), bytes.data(), bytes.size());
    std::size_t nan = 0, checked = 0;
    for (std::int64_t y = 0; y < 90; y += 3)
      for (std::int64_t x = 0; x < 180; x += 3) {
        const float expected = file[static_cast<std::size_t>((6 * 90 + y) * 180 + x)];
        const double actual = storeValue(store, 0, step, {x, y, 10});
        if (expected == -1e34f) {
          EXPECT_TRUE(std::isnan(actual)) << x << " " << y;
          ++nan;
        } else {
          EXPECT_EQ(actual, expected) << x << " " << y;
        }
        ++checked;
      }
    EXPECT_GT(nan, 0u);
    EXPECT_LT(nan, checked);
  }
  // No brick range holds the fill value.
  const auto counts = info.brickGrid().counts();
  for (std::int64_t bz = 0; bz < counts[2]; ++bz)
    for (std::int64_t bx = 0; bx < counts[0]; ++bx) {
      const auto range = store.brickRange(0, 3, {bx, 0, bz});
      if (!range.allMissing()) {
        EXPECT_GT(range.min, -100.0f);
      }
    }
}

TEST(ImportDataset, OceanFillValueIsMaskedEvenWithoutAMissingValueOption) {
  APBR_REQUIRE_SHARED_DATA();
  TempDir dir;
  ImportRequest request;
  request.out = dir / "o.zarr";
  request.fields = {FieldInput{"temperature", {oceanInputs()[0]}}};
  const ImportReport report = renderer::importDataset(request);
  EXPECT_GT(report.info.fields[0].valueMin, -5.0);
  EXPECT_TRUE(hasNote(report, "fill value -1e+34")) << allNotes(report);
  EXPECT_EQ(report.info.grid.dims[2], 19); // no positions given: the 19 levels as they are
}

TEST(ImportDataset, OceanRejectedNonUniformAxisLeavesNoStore) {
  APBR_REQUIRE_SHARED_DATA();
  TempDir dir;
  ImportRequest request;
  request.out = dir / "ocean.zarr";
  request.fields = {FieldInput{"", oceanInputs()}};
  request.axisPositions[2] = kOceanDepths;
  request.nonUniform = renderer::NonUniformAxis::Reject;
  expectError<DataError>([&] { renderer::importDataset(request); }, {"axis z is non-uniform"});
  EXPECT_TRUE(listing(dir.path()).empty());
}

TEST(ImportDataset, OtherRealDatasetsConvert) {
  APBR_REQUIRE_SHARED_DATA();
  TempDir dir;
  struct Case {
    std::string name;
    std::vector<FieldInput> fields;
    std::optional<renderer::RawLayout> raw;
    Index3 dims;
    std::vector<ScalarType> types;
    std::int64_t steps;
  };
  const std::vector<Case> cases{
      {"headsq", {{"", {sharedData("headsq/quarter.nhdr").string()}}}, std::nullopt, {64, 64, 93}, {ScalarType::Int16}, 1},
      {"nucleon", {{"", {sharedData("nucleon/nucleon.nrrd").string()}}}, std::nullopt, {41, 41, 41}, {ScalarType::UInt8}, 1},
      {"walnut",
       {{"", {sharedData("walnut/walnut.raw").string()}}},
       renderer::RawLayout{{128, 96, 114}, "uint16", glm::dvec3(0.015625), false, 0},
       {128, 96, 114},
       {ScalarType::UInt16},
       1},
      {"macaque",
       {{"t1", {sharedData("macaque/inia19-t1-brain.nii.gz").string()}},
        {"atlas", {sharedData("macaque/inia19-NeuroMaps.nii.gz").string()}}},
       std::nullopt,
       {168, 206, 128},
       {ScalarType::UInt8, ScalarType::Int16},
       1},
      {"asl", {{"", {sharedData("asl/mpld_asl.nii.gz").string()}}}, std::nullopt, {64, 64, 24}, {ScalarType::Float32}, 25},
  };
  for (const auto& c : cases) {
    SCOPED_TRACE(c.name);
    ImportRequest request;
    request.out = dir / (c.name + ".zarr");
    request.fields = c.fields;
    request.raw = c.raw;
    const ImportReport report = renderer::importDataset(request);
    printThroughput(c.name, report);
    EXPECT_EQ(report.info.grid.dims, c.dims);
    ASSERT_EQ(report.info.fields.size(), c.types.size());
    for (std::size_t f = 0; f < c.types.size(); ++f) EXPECT_EQ(report.info.fields[f].type, c.types[f]);
    EXPECT_EQ(report.info.stepCount(), c.steps);
    EXPECT_TRUE(std::filesystem::is_directory(request.out));
  }
  // Spot checks against the inputs' own bytes.
  const ZarrStore headsq(dir / "headsq.zarr");
  EXPECT_EQ(headsq.info().fields[0].name, "quarter");
  EXPECT_NEAR(headsq.info().grid.spacing.z, 1.5, 1e-12);
  const auto slice = readFileBytes(sharedData("headsq/quarter.50"));
  std::int16_t expected;
  std::memcpy(&expected, slice.data() + 2 * (31 * 64 + 17), 2);
  EXPECT_EQ(storeValue(headsq, 0, 0, {17, 31, 49}), expected);
  const ZarrStore macaque(dir / "macaque.zarr");
  EXPECT_GT(macaque.info().fields[1].valueMax, 255.0); // 16-bit labels
  const ZarrStore asl(dir / "asl.zarr");
  EXPECT_NEAR(asl.info().timeValues[24], 24 * 4.1, 1e-4);
}

TEST(ImportDataset, FieldsOnDifferentGridsAreADataErrorNamingBoth) {
  APBR_REQUIRE_SHARED_DATA();
  TempDir dir;
  ImportRequest request;
  request.out = dir / "mixed.zarr";
  request.fields = {FieldInput{"", {sharedData("brain/ch2.nii.gz").string()}},
                    FieldInput{"", {sharedData("macaque/inia19-t1-brain.nii.gz").string()}}};
  expectError<DataError>([&] { renderer::importDataset(request); },
                         {"ch2", "inia19-t1-brain", "181x217x181", "168x206x128"});
  EXPECT_TRUE(listing(dir.path()).empty());
}

// Bad inputs: each a DataError with a clear message, and nothing at all left in the folder.
class ImportFailure : public ::testing::Test {
protected:
  void expectFailure(ImportRequest request, const std::vector<std::string>& message) {
    request.out = out_.path() / "out.zarr";
    expectError<DataError>([&] { renderer::importDataset(request); }, message);
    EXPECT_TRUE(listing(out_.path()).empty()) << listing(out_.path()).front();
  }
  TempDir in_;
  TempDir out_;
};

TEST_F(ImportFailure, RawDimsThatDoNotMatchTheFileSize) {
  writeValues(in_ / "v.raw", std::vector<std::uint8_t>(1000));
  ImportRequest request;
  request.fields = {FieldInput{"", {(in_ / "v.raw").string()}}};
  request.raw = renderer::RawLayout{{10, 10, 11}, "uint8", glm::dvec3(1.0), false, 0};
  expectFailure(request, {"v.raw", "1000 bytes", "1100 bytes"});
}

TEST_F(ImportFailure, UnknownTypeInAHeader) {
  writeValues(in_ / "v.raw", std::vector<std::uint8_t>(8));
  writeText(in_ / "v.nhdr", "NRRD0004\ntype: quaternion\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: v.raw\n");
  ImportRequest request;
  request.fields = {FieldInput{"", {(in_ / "v.nhdr").string()}}};
  expectFailure(request, {"v.nhdr", "type 'quaternion'"});
}

TEST_F(ImportFailure, TruncatedGzipFoundWhileWriting) {
  // The header is fine; the data end early: the store writer has started and must clean up.
  std::vector<std::uint16_t> values(40 * 40 * 40);
  for (std::size_t i = 0; i < values.size(); ++i) values[i] = static_cast<std::uint16_t>(i * 40503u);
  auto packed = gzipBytes(values.data(), values.size() * 2);
  packed.resize(packed.size() * 3 / 4);
  writeValues(in_ / "v.raw.gz", packed);
  writeText(in_ / "v.nhdr", "NRRD0004\ntype: uint16\ndimension: 3\nsizes: 40 40 40\nendian: little\nencoding: gzip\n"
                            "data file: v.raw.gz\n");
  ImportRequest request;
  request.fields = {FieldInput{"", {(in_ / "v.nhdr").string()}}};
  request.brickSize = 16;
  expectFailure(request, {"v.raw.gz"});
}

TEST_F(ImportFailure, TruncatedNiftiGzip) {
  APBR_REQUIRE_SHARED_DATA();
  auto bytes = readFileBytes(sharedData("brain/ch2.nii.gz"));
  bytes.resize(bytes.size() * 2 / 3);
  writeValues(in_ / "ch2.nii.gz", bytes);
  ImportRequest request;
  request.fields = {FieldInput{"", {(in_ / "ch2.nii.gz").string()}}};
  expectFailure(request, {"ch2.nii.gz", "gzip"});
}

TEST_F(ImportFailure, CorruptGzipInTheSecondStep) {
  std::vector<std::uint8_t> values(30 * 30 * 30);
  for (std::size_t i = 0; i < values.size(); ++i) values[i] = static_cast<std::uint8_t>((i * i) >> 5);
  const auto good = gzipBytes(values.data(), values.size());
  auto bad = good;
  for (std::size_t i = bad.size() / 2; i < bad.size() / 2 + 8; ++i) bad[i] ^= 0xff;
  writeValues(in_ / "a.gz", good);
  writeValues(in_ / "b.gz", bad);
  for (const char* name : {"a", "b"})
    writeText(in_ / (std::string(name) + ".nhdr"), std::string("NRRD0004\ntype: uchar\ndimension: 3\nsizes: 30 30 30\n"
                                                               "encoding: gzip\ndata file: ") + name + ".gz\n");
  ImportRequest request;
  request.fields = {FieldInput{"f", {(in_ / "a.nhdr").string(), (in_ / "b.nhdr").string()}}};
  expectFailure(request, {"b.gz"});
}

TEST_F(ImportFailure, MissingFileOfASliceList) {
  for (int k = 1; k <= 5; ++k)
    if (k != 4) writeValues(in_ / ("s." + std::to_string(k)), std::vector<std::uint8_t>(9));
  writeText(in_ / "s.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 3 3 5\nencoding: raw\ndata file: s.%d 1 5 1\n");
  ImportRequest request;
  request.fields = {FieldInput{"", {(in_ / "s.nhdr").string()}}};
  expectFailure(request, {"s.nhdr", "s.4", "no such file"});
}

TEST_F(ImportFailure, DifferentGridsWithinOneFieldsSteps) {
  writeValues(in_ / "a.raw", std::vector<std::uint8_t>(8));
  writeText(in_ / "a.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: a.raw\n");
  writeText(in_ / "b.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 4 2 1\nencoding: raw\ndata file: a.raw\n");
  ImportRequest request;
  request.fields = {FieldInput{"", {(in_ / "a.nhdr").string(), (in_ / "b.nhdr").string()}}};
  expectFailure(request, {"b.nhdr", "differs"});
}

TEST_F(ImportFailure, FieldsWithDifferentSpacings) {
  writeValues(in_ / "a.raw", std::vector<std::uint8_t>(8));
  writeText(in_ / "a.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nspacings: 1 1 1\nencoding: raw\ndata file: a.raw\n");
  writeText(in_ / "b.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nspacings: 1 1 1.01\nencoding: raw\ndata file: a.raw\n");
  ImportRequest request;
  request.fields = {FieldInput{"", {(in_ / "a.nhdr").string()}}, FieldInput{"", {(in_ / "b.nhdr").string()}}};
  expectFailure(request, {"field 'b'", "field 'a'", "spacings"});
}

TEST_F(ImportFailure, MeshWithoutTriangles) {
  writeValues(in_ / "v.raw", std::vector<std::uint8_t>(8));
  writeText(in_ / "m.obj", "v 0 0 0\n");
  ImportRequest request;
  request.fields = {FieldInput{"", {(in_ / "v.raw").string()}}};
  request.raw = renderer::RawLayout{{2, 2, 2}, "uint8", glm::dvec3(1.0), false, 0};
  request.meshes = {(in_ / "m.obj").string()};
  expectFailure(request, {"m.obj"});
}

TEST(ImportDataset, NaNInAFloatRawFileIsMissingNotACrash) {
  TempDir dir;
  std::vector<float> values(20 * 20 * 20, 1.0f);
  for (std::size_t i = 0; i < values.size(); i += 3) values[i] = std::numeric_limits<float>::quiet_NaN();
  values[5] = 42.0f;
  writeValues(dir / "f.raw", values);
  ImportRequest request;
  request.out = dir / "f.zarr";
  request.fields = {FieldInput{"", {(dir / "f.raw").string()}}};
  request.raw = renderer::RawLayout{{20, 20, 20}, "float32", glm::dvec3(1.0), false, 0};
  request.brickSize = 8;
  const ImportReport report = renderer::importDataset(request);
  EXPECT_EQ(report.info.fields[0].valueMin, 1.0);
  EXPECT_EQ(report.info.fields[0].valueMax, 42.0);
  EXPECT_TRUE(hasNote(report, "2667 of 8000 voxels")) << allNotes(report);
  const ZarrStore store(request.out);
  EXPECT_TRUE(std::isnan(storeValue(store, 0, 0, {0, 0, 0})));
  EXPECT_EQ(storeValue(store, 0, 0, {5, 0, 0}), 42.0);
}

TEST(ImportDataset, RequestProblemsAreRequestErrors) {
  TempDir dir;
  writeValues(dir / "a.raw", std::vector<std::uint8_t>(8));
  writeText(dir / "a.nhdr", "NRRD0004\ntype: uchar\ndimension: 3\nsizes: 2 2 2\nencoding: raw\ndata file: a.raw\n");
  ImportRequest request;
  request.out = dir / "s.zarr";
  request.fields = {FieldInput{"", {(dir / "a.nhdr").string()}}, FieldInput{"", {(dir / "a.nhdr").string()}}};
  expectError<RequestError>([&] { renderer::importDataset(request); }, {"two fields are named 'a'"});
  request.fields.pop_back();
  std::filesystem::create_directory(request.out);
  expectError<RequestError>([&] { renderer::importDataset(request); }, {"already exists"});
  request.out = dir / "t.zarr";
  request.fields = {};
  expectError<RequestError>([&] { renderer::importDataset(request); }, {"no input"});
}

} // namespace
} // namespace apbr::test
