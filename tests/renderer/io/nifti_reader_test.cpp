// NIfTI-1 against nibabel as the independent reader: voxels, affine, time values.
#include "io_test_util.hpp"

#include <sstream>

namespace apbr::test {
namespace {

// What nibabel says about a file: its affine, shape, and (step `step` of) the voxels with scaling
// applied, in x-fastest order, converted to `dtype`.
struct Nibabel {
  glm::dmat4 affine{1.0};
  std::vector<std::int64_t> shape;
  std::vector<std::uint8_t> voxels;
};

Nibabel nibabel(const TempDir& dir, const std::filesystem::path& file, const std::string& dtype, int step = -1) {
  std::ostringstream script;
  script << "import nibabel as nib, numpy as np\n"
         << "img = nib.load(r'" << file.string() << "')\n"
         << "a = np.asanyarray(img.dataobj)\n"
         << (step >= 0 ? "a = a[..., " + std::to_string(step) + "]\n" : "")
         << "a.astype('" << dtype << "').ravel(order='F').tofile(r'" << (dir / "voxels.bin").string() << "')\n"
         << "print(' '.join(repr(float(v)) for v in img.affine.ravel()))\n"
         << "print(' '.join(str(s) for s in img.shape))\n";
  const std::string output = runPython(dir, script.str());
  std::istringstream lines(output);
  Nibabel result;
  std::string line;
  std::getline(lines, line);
  std::istringstream affine(line);
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) affine >> result.affine[c][r];
  std::getline(lines, line);
  std::istringstream shape(line);
  for (std::int64_t s; shape >> s;) result.shape.push_back(s);
  result.voxels = readFileBytes(dir / "voxels.bin");
  return result;
}

void expectAffine(const renderer::GridGeometry& grid, const glm::dmat4& expected, double tolerance) {
  const glm::dmat4 actual = grid.worldFromIndex();
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 4; ++r) EXPECT_NEAR(actual[c][r], expected[c][r], tolerance) << "column " << c << " row " << r;
}

void expectSameBytes(const std::vector<std::byte>& actual, const std::vector<std::uint8_t>& expected) {
  ASSERT_EQ(actual.size(), expected.size());
  EXPECT_EQ(std::memcmp(actual.data(), expected.data(), expected.size()), 0);
}

TEST(NiftiReader, Ch2MatchesNibabelVoxelForVoxelAndItsSformWithin1e9) {
  APBR_REQUIRE_SHARED_DATA();
  TempDir dir;
  const auto path = sharedData("brain/ch2.nii.gz");
  const Nibabel expected = nibabel(dir, path, "uint8");
  const auto volume = renderer::openInputVolume(path.string(), {});
  const auto& d = volume->description();
  EXPECT_EQ(d.type, ScalarType::UInt8);
  EXPECT_EQ(d.grid.dims, (Index3{181, 217, 181}));
  EXPECT_EQ(d.grid.spacing, glm::dvec3(1.0));
  expectAffine(d.grid, expected.affine, 1e-9);
  expectSameBytes(readStep(*volume, 0, 64), expected.voxels);
}

TEST(NiftiReader, AalSharesCh2sGrid) {
  APBR_REQUIRE_SHARED_DATA();
  TempDir dir;
  const auto path = sharedData("brain/aal.nii.gz");
  const Nibabel expected = nibabel(dir, path, "uint8");
  const auto volume = renderer::openInputVolume(path.string(), {});
  expectAffine(volume->description().grid, expected.affine, 1e-9);
  expectSameBytes(readStep(*volume, 0, 64), expected.voxels);
}

TEST(NiftiReader, MacaqueT1IsUint8AndItsAtlasInt16) {
  APBR_REQUIRE_SHARED_DATA();
  TempDir dir;
  const auto t1 = sharedData("macaque/inia19-t1-brain.nii.gz");
  const auto atlas = sharedData("macaque/inia19-NeuroMaps.nii.gz");
  const auto a = renderer::openInputVolume(t1.string(), {});
  const auto b = renderer::openInputVolume(atlas.string(), {});
  EXPECT_EQ(a->description().type, ScalarType::UInt8);
  EXPECT_EQ(b->description().type, ScalarType::Int16);
  EXPECT_EQ(a->description().grid.dims, (Index3{168, 206, 128}));
  EXPECT_EQ(b->description().grid.spacing, glm::dvec3(0.5));
  const Nibabel ea = nibabel(dir, t1, "uint8");
  expectAffine(a->description().grid, ea.affine, 1e-9);
  expectSameBytes(readStep(*a, 0, 64), ea.voxels);
  const Nibabel eb = nibabel(dir, atlas, "int16");
  expectAffine(b->description().grid, eb.affine, 1e-9);
  expectSameBytes(readStep(*b, 0, 64), eb.voxels);
}

TEST(NiftiReader, AslFourthDimensionIs25TimeSteps) {
  APBR_REQUIRE_SHARED_DATA();
  TempDir dir;
  const auto path = sharedData("asl/mpld_asl.nii.gz");
  const auto volume = renderer::openInputVolume(path.string(), {});
  const auto& d = volume->description();
  EXPECT_EQ(d.type, ScalarType::Float32);
  EXPECT_EQ(d.grid.dims, (Index3{64, 64, 24}));
  ASSERT_EQ(d.stepCount(), 25);
  EXPECT_NEAR(d.timeValues[1] - d.timeValues[0], 4.1, 1e-6); // pixdim[4], seconds
  EXPECT_EQ(d.timeValues[0], 0.0);
  for (int step : {0, 1, 24}) {
    const Nibabel expected = nibabel(dir, path, "float32", step);
    if (step == 0) expectAffine(d.grid, expected.affine, 1e-9); // x axis flipped: a reflection
    expectSameBytes(readStep(*volume, step, 5), expected.voxels);
  }
}

// Synthetic NIfTI files written by nibabel.
std::filesystem::path writeNifti(const TempDir& dir, const std::string& name, const std::string& body) {
  const auto path = dir / name;
  runPython(dir, "import nibabel as nib, numpy as np\n"
                 "data = np.arange(5*4*3, dtype=np.float64).reshape((5, 4, 3), order='F')\n" +
                     body + "nib.save(img, r'" + path.string() + "')\n");
  return path;
}

TEST(NiftiReader, SlopeAndInterceptGiveFloat32) {
  TempDir dir;
  const auto path = writeNifti(dir, "s.nii", "img = nib.Nifti1Image(data.astype(np.int16), np.eye(4))\n"
                                             "img.header.set_slope_inter(0.5, -3.0)\n");
  const auto volume = renderer::openInputVolume(path.string(), {});
  EXPECT_EQ(volume->description().type, ScalarType::Float32);
  const auto out = asValues<float>(readStep(*volume, 0));
  for (std::size_t i = 0; i < out.size(); ++i) EXPECT_EQ(out[i], 0.5f * static_cast<float>(i) - 3.0f);
  ASSERT_FALSE(volume->description().notes.empty());
  EXPECT_NE(volume->description().notes.back().find("scaled by 0.5"), std::string::npos);
}

TEST(NiftiReader, Int32BigEndianIsSwappedAndConverted) {
  TempDir dir;
  const auto path = writeNifti(dir, "b.nii.gz", "hdr = nib.Nifti1Header(endianness='>')\n"
                                                "img = nib.Nifti1Image((data * 1000 - 7).astype('>i4'), np.eye(4), header=hdr)\n"
                                                "img.set_data_dtype('>i4')\n");
  const auto volume = renderer::openInputVolume(path.string(), {});
  EXPECT_EQ(volume->description().type, ScalarType::Float32);
  EXPECT_EQ(volume->description().inputType, "int32");
  const auto out = asValues<float>(readStep(*volume, 0));
  for (std::size_t i = 0; i < out.size(); ++i) EXPECT_EQ(out[i], static_cast<float>(1000 * static_cast<int>(i) - 7));
}

TEST(NiftiReader, QformOnlyPlacementMatchesNibabel) {
  TempDir dir;
  // A rotation about an oblique axis, spacings 0.8/1.2/2.5, and a negative determinant (qfac -1).
  const auto path = writeNifti(dir, "q.nii",
                               "c, s = np.cos(0.4), np.sin(0.4)\n"
                               "R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ np.array([[1, 0, 0], [0, np.cos(0.3), -np.sin(0.3)], [0, np.sin(0.3), np.cos(0.3)]])\n"
                               "A = np.eye(4); A[:3, :3] = R @ np.diag([0.8, 1.2, -2.5]); A[:3, 3] = [4, -5, 6]\n"
                               "img = nib.Nifti1Image(data.astype(np.uint8), None)\n"
                               "img.set_qform(A, code=1); img.set_sform(None, code=0)\n");
  const Nibabel expected = nibabel(dir, path, "uint8");
  const auto volume = renderer::openInputVolume(path.string(), {});
  // The quaternion is stored in float32, so both sides decode the same float parameters.
  expectAffine(volume->description().grid, expected.affine, 1e-9);
  EXPECT_NEAR(volume->description().grid.spacing.z, 2.5, 1e-6);
  expectSameBytes(readStep(*volume, 0), expected.voxels);
}

TEST(NiftiReader, TruncatedFilesAreDataErrors) {
  TempDir dir;
  const auto nii = writeNifti(dir, "t.nii", "img = nib.Nifti1Image(data.astype(np.float32), np.eye(4))\n");
  auto bytes = readFileBytes(nii);
  bytes.resize(bytes.size() - 10);
  writeValues(dir / "short.nii", bytes);
  expectError<DataError>([&] { renderer::openInputVolume((dir / "short.nii").string(), {}); }, {"short.nii", "truncated"});

  const auto gz = writeNifti(dir, "t.nii.gz", "img = nib.Nifti1Image(np.random.default_rng(1).random((40, 40, 40)).astype(np.float32), np.eye(4))\n");
  auto packed = readFileBytes(gz);
  packed.resize(packed.size() * 2 / 3);
  writeValues(dir / "short.nii.gz", packed);
  const auto volume = renderer::openInputVolume((dir / "short.nii.gz").string(), {});
  expectError<DataError>([&] { readStep(*volume, 0, 8); }, {"short.nii.gz"});
}

TEST(NiftiReader, UnsupportedDatatypesAndDimensionsAreDataErrors) {
  TempDir dir;
  const auto complex = writeNifti(dir, "c.nii", "img = nib.Nifti1Image(data.astype(np.complex64), np.eye(4))\n");
  expectError<DataError>([&] { renderer::openInputVolume(complex.string(), {}); }, {"c.nii", "datatype 32"});
  const auto vector = writeNifti(dir, "v.nii", "img = nib.Nifti1Image(np.zeros((3, 3, 3, 1, 3), np.float32), np.eye(4))\n");
  expectError<DataError>([&] { renderer::openInputVolume(vector.string(), {}); }, {"v.nii", "only 3-D and 4-D"});
}

} // namespace
} // namespace apbr::test
