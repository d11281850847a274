// HDF5 inputs, written here with the HDF5 C API (python3-h5py is not installed).
#include "io_test_util.hpp"

#if __has_include(<hdf5.h>)
#include <hdf5.h>
#else
#include <hdf5/serial/hdf5.h> // Debian's serial HDF5; the io library's include path is private
#endif

#include <array>

namespace apbr::test {
namespace {

// Writes `values` (C order: slowest dimension first) as a dataset at `name`, creating groups on
// the way; `chunks` non-empty makes it chunked and deflate-compressed.
template <typename T>
void writeDataset(hid_t file, const std::string& name, hid_t fileType, hid_t memoryType, const std::vector<hsize_t>& shape,
                  const std::vector<T>& values, const std::vector<hsize_t>& chunks = {}) {
  const hid_t space = H5Screate_simple(static_cast<int>(shape.size()), shape.data(), nullptr);
  const hid_t links = H5Pcreate(H5P_LINK_CREATE);
  H5Pset_create_intermediate_group(links, 1);
  const hid_t create = H5Pcreate(H5P_DATASET_CREATE);
  if (!chunks.empty()) {
    H5Pset_chunk(create, static_cast<int>(chunks.size()), chunks.data());
    H5Pset_deflate(create, 4);
  }
  const hid_t dataset = H5Dcreate2(file, name.c_str(), fileType, space, links, create, H5P_DEFAULT);
  ASSERT_GE(dataset, 0);
  ASSERT_GE(H5Dwrite(dataset, memoryType, H5S_ALL, H5S_ALL, H5P_DEFAULT, values.data()), 0);
  H5Dclose(dataset);
  H5Pclose(create);
  H5Pclose(links);
  H5Sclose(space);
}

void writeAttribute(hid_t file, const std::string& dataset, const std::string& name, const std::vector<double>& values) {
  const hid_t d = H5Dopen2(file, dataset.c_str(), H5P_DEFAULT);
  const hsize_t n = values.size();
  const hid_t space = H5Screate_simple(1, &n, nullptr);
  const hid_t a = H5Acreate2(d, name.c_str(), H5T_IEEE_F32LE, space, H5P_DEFAULT, H5P_DEFAULT);
  H5Awrite(a, H5T_NATIVE_DOUBLE, values.data());
  H5Aclose(a);
  H5Sclose(space);
  H5Dclose(d);
}

struct Hdf5File {
  explicit Hdf5File(const std::filesystem::path& path) : id(H5Fcreate(path.c_str(), H5F_ACC_TRUNC, H5P_DEFAULT, H5P_DEFAULT)) {}
  ~Hdf5File() { H5Fclose(id); }
  Hdf5File(const Hdf5File&) = delete;
  Hdf5File& operator=(const Hdf5File&) = delete;
  hid_t id;
};

TEST(Hdf5Reader, Reads3DUint16WithElementSizeUm) {
  TempDir dir;
  std::vector<std::uint16_t> values(5 * 4 * 3);
  for (std::size_t i = 0; i < values.size(); ++i) values[i] = static_cast<std::uint16_t>(1000 + 3 * i);
  {
    Hdf5File file(dir / "v.h5");
    writeDataset(file.id, "/volumes/raw", H5T_STD_U16BE, H5T_NATIVE_UINT16, {5, 4, 3}, values);
    writeAttribute(file.id, "/volumes/raw", "element_size_um", {2.0, 0.5, 0.25}); // z, y, x
  }
  const auto volume = renderer::openInputVolume((dir / "v.h5").string() + ":/volumes/raw", {});
  const auto& d = volume->description();
  EXPECT_EQ(d.type, ScalarType::UInt16);
  EXPECT_EQ(d.grid.dims, (Index3{3, 4, 5}));
  EXPECT_EQ(d.grid.spacing, glm::dvec3(0.25, 0.5, 2.0));
  EXPECT_EQ(asValues<std::uint16_t>(readStep(*volume, 0, 2)), values); // C order (z, y, x) is x fastest
}

TEST(Hdf5Reader, Reads4DChunkedCompressedFloatAsSteps) {
  TempDir dir;
  std::vector<float> values(3 * 6 * 5 * 4);
  for (std::size_t i = 0; i < values.size(); ++i)
    values[i] = i % 17 == 0 ? std::numeric_limits<float>::quiet_NaN() : 0.25f * static_cast<float>(i);
  {
    Hdf5File file(dir / "t.h5");
    writeDataset(file.id, "/temperature", H5T_IEEE_F32LE, H5T_NATIVE_FLOAT, {3, 6, 5, 4}, values, {1, 2, 5, 4});
    writeAttribute(file.id, "/temperature", "spacing", {3.0, 2.0, 1.0});
  }
  const auto volume = renderer::openInputVolume((dir / "t.h5").string() + ":/temperature", {});
  const auto& d = volume->description();
  EXPECT_EQ(d.grid.dims, (Index3{4, 5, 6}));
  EXPECT_EQ(d.grid.spacing, glm::dvec3(1.0, 2.0, 3.0));
  ASSERT_EQ(d.stepCount(), 3);
  for (std::int64_t t = 0; t < 3; ++t) {
    const auto out = asValues<float>(readStep(*volume, t, 4));
    for (std::size_t i = 0; i < out.size(); ++i)
      ASSERT_TRUE(sameFloat(out[i], values[static_cast<std::size_t>(t) * 120 + i])) << t << " " << i;
  }
  const auto notes = volume->readingNotes();
  ASSERT_EQ(notes.size(), 1u);
  EXPECT_NE(notes[0].find("were NaN"), std::string::npos) << notes[0];
}

TEST(Hdf5Reader, BigEndianFloat64IsConvertedToFloat32) {
  TempDir dir;
  std::vector<double> values(2 * 3 * 4);
  for (std::size_t i = 0; i < values.size(); ++i) values[i] = -1.5 + 0.125 * static_cast<double>(i);
  {
    Hdf5File file(dir / "d.h5");
    writeDataset(file.id, "/d", H5T_IEEE_F64BE, H5T_NATIVE_DOUBLE, {2, 3, 4}, values);
  }
  const auto volume = renderer::openInputVolume((dir / "d.h5").string(), {}); // the only 3-D dataset
  EXPECT_EQ(volume->description().type, ScalarType::Float32);
  EXPECT_EQ(volume->description().inputType, "float64");
  const auto out = asValues<float>(readStep(*volume, 0));
  for (std::size_t i = 0; i < out.size(); ++i) EXPECT_EQ(out[i], static_cast<float>(values[i]));
}

TEST(Hdf5Reader, FileWithSeveralVolumesNeedsADatasetPath) {
  TempDir dir;
  {
    Hdf5File file(dir / "m.h5");
    writeDataset(file.id, "/a", H5T_STD_U8LE, H5T_NATIVE_UINT8, {2, 2, 2}, std::vector<std::uint8_t>(8));
    writeDataset(file.id, "/group/b", H5T_STD_U8LE, H5T_NATIVE_UINT8, {2, 2, 2}, std::vector<std::uint8_t>(8));
    writeDataset(file.id, "/line", H5T_STD_U8LE, H5T_NATIVE_UINT8, {8}, std::vector<std::uint8_t>(8));
  }
  const std::string path = (dir / "m.h5").string();
  expectError<DataError>([&] { renderer::openInputVolume(path, {}); }, {"m.h5", "several", "/a", "/group/b"});
  expectError<DataError>([&] { renderer::openInputVolume(path + ":/nope", {}); }, {"m.h5", "no dataset '/nope'"});
  expectError<DataError>([&] { renderer::openInputVolume(path + ":/line", {}); }, {"m.h5:/line", "1 dimensions"});
  EXPECT_EQ(renderer::openInputVolume(path + ":/group/b", {})->description().grid.dims, (Index3{2, 2, 2}));
}

TEST(Hdf5Reader, NotAnHdf5FileIsADataError) {
  TempDir dir;
  writeText(dir / "fake.h5", "this is not HDF5 at all, just some text long enough");
  expectError<DataError>([&] { renderer::openInputVolume((dir / "fake.h5").string(), {}); }, {"fake.h5", "not an HDF5 file"});
}

} // namespace
} // namespace apbr::test
