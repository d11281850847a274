// HDF5 datasets (C API): (z, y, x) or (t, z, y, x) in C order, read by hyperslab one slab at a
// time, so chunked and compressed datasets stream as well as contiguous ones.
#include "io/volume_base.hpp"

#include "apbr/renderer/errors.hpp"

#include <hdf5.h>

#include <array>
#include <cmath>

namespace apbr::renderer::io {

namespace {

// Owns one HDF5 identifier and closes it with the matching H5?close.
class Hdf5Handle {
public:
  using Closer = herr_t (*)(hid_t);
  Hdf5Handle() = default;
  Hdf5Handle(hid_t id, Closer closer) : id_(id), closer_(closer) {}
  ~Hdf5Handle() { reset(); }
  Hdf5Handle(Hdf5Handle&& other) noexcept : id_(other.id_), closer_(other.closer_) { other.id_ = H5I_INVALID_HID; }
  Hdf5Handle& operator=(Hdf5Handle&& other) noexcept {
    if (this != &other) {
      reset();
      id_ = other.id_;
      closer_ = other.closer_;
      other.id_ = H5I_INVALID_HID;
    }
    return *this;
  }
  Hdf5Handle(const Hdf5Handle&) = delete;
  Hdf5Handle& operator=(const Hdf5Handle&) = delete;

  hid_t get() const { return id_; }
  bool valid() const { return id_ >= 0; }

private:
  void reset() {
    if (id_ >= 0 && closer_) closer_(id_);
    id_ = H5I_INVALID_HID;
  }
  hid_t id_ = H5I_INVALID_HID;
  Closer closer_ = nullptr;
};

// HDF5 prints its error stack to stderr by default; our DataError says what failed instead.
// H5E_BEGIN_TRY/H5E_END_TRY save and restore the library's setting around each call.
template <typename Call> auto quietly(Call call) {
  decltype(call()) result{};
  H5E_BEGIN_TRY { result = call(); }
  H5E_END_TRY;
  return result;
}

std::optional<InputType> inputTypeOf(hid_t type) {
  const H5T_class_t typeClass = H5Tget_class(type);
  const std::size_t size = H5Tget_size(type);
  if (typeClass == H5T_INTEGER) {
    const bool isSigned = H5Tget_sign(type) == H5T_SGN_2;
    switch (size) {
    case 1: return isSigned ? InputType::Int8 : InputType::UInt8;
    case 2: return isSigned ? InputType::Int16 : InputType::UInt16;
    case 4: return isSigned ? InputType::Int32 : InputType::UInt32;
    case 8: return isSigned ? InputType::Int64 : InputType::UInt64;
    default: return std::nullopt;
    }
  }
  if (typeClass == H5T_FLOAT) {
    if (size == 4) return InputType::Float32;
    if (size == 8) return InputType::Float64;
  }
  return std::nullopt;
}

hid_t nativeType(InputType type) {
  switch (type) {
  case InputType::Int8: return H5T_NATIVE_INT8;
  case InputType::UInt8: return H5T_NATIVE_UINT8;
  case InputType::Int16: return H5T_NATIVE_INT16;
  case InputType::UInt16: return H5T_NATIVE_UINT16;
  case InputType::Int32: return H5T_NATIVE_INT32;
  case InputType::UInt32: return H5T_NATIVE_UINT32;
  case InputType::Int64: return H5T_NATIVE_INT64;
  case InputType::UInt64: return H5T_NATIVE_UINT64;
  case InputType::Float32: return H5T_NATIVE_FLOAT;
  case InputType::Float64: return H5T_NATIVE_DOUBLE;
  }
  return H5T_NATIVE_UINT8;
}

struct DatasetSearch {
  std::vector<std::string> volumes; // datasets of rank 3 or 4
};

herr_t collectVolumes(hid_t group, const char* name, const H5L_info_t* info, void* data) {
  if (info->type != H5L_TYPE_HARD) return 0;
  Hdf5Handle dataset(quietly([&] { return H5Dopen2(group, name, H5P_DEFAULT); }), H5Dclose);
  if (!dataset.valid()) return 0; // a group
  Hdf5Handle space(H5Dget_space(dataset.get()), H5Sclose);
  const int rank = H5Sget_simple_extent_ndims(space.get());
  if (rank == 3 || rank == 4) static_cast<DatasetSearch*>(data)->volumes.push_back(std::string("/") + name);
  return 0;
}

// Spacing from the dataset's "element_size_um" (Fiji, ilastik) or "spacing" attribute, listed in
// the dataset's axis order (z, y, x), as element_size_um is.
std::optional<glm::dvec3> spacingAttribute(hid_t dataset, std::string& used) {
  for (const char* name : {"element_size_um", "spacing"}) {
    if (quietly([&] { return H5Aexists(dataset, name); }) <= 0) continue;
    Hdf5Handle attribute(quietly([&] { return H5Aopen(dataset, name, H5P_DEFAULT); }), H5Aclose);
    if (!attribute.valid()) continue;
    Hdf5Handle space(H5Aget_space(attribute.get()), H5Sclose);
    const hssize_t count = H5Sget_simple_extent_npoints(space.get());
    if (count != 3) continue;
    std::array<double, 3> values{};
    if (quietly([&] { return H5Aread(attribute.get(), H5T_NATIVE_DOUBLE, values.data()); }) < 0) continue;
    used = name;
    return glm::dvec3(values[2], values[1], values[0]);
  }
  return std::nullopt;
}

class Hdf5Volume;

class Hdf5SlabReader final : public SlabReader {
public:
  Hdf5SlabReader(Hdf5Volume& volume, std::int64_t step) : volume_(volume), step_(step) {}
  ScalarType type() const override;
  Index3 dims() const override;
  void readSlab(std::int64_t z0, std::int64_t count, std::span<std::byte> out) override;

private:
  Hdf5Volume& volume_;
  std::int64_t step_;
  std::vector<std::byte> staging_;
};

class Hdf5Volume final : public VolumeBase {
public:
  Hdf5Volume(std::filesystem::path path, std::string dataset, int rank, VolumeDescription description,
             VoxelDecoder decoder)
      : path_(std::move(path)), datasetName_(std::move(dataset)), rank_(rank), description_(std::move(description)),
        decoder_(decoder) {}

  const VolumeDescription& description() const override { return description_; }
  MissingCounts missingCounts() const override { return counts_; }
  std::unique_ptr<SlabReader> openStep(std::int64_t step) override {
    APBR_CHECK(step >= 0 && step < description_.stepCount(), "step out of range");
    return std::make_unique<Hdf5SlabReader>(*this, step);
  }

  void readSlab(std::int64_t step, std::int64_t z0, std::int64_t count, std::span<std::byte> out,
                std::vector<std::byte>& staging) {
    const Index3& d = description_.grid.dims;
    APBR_CHECK(z0 >= 0 && count >= 0 && z0 + count <= d[2], "slab outside the grid");
    const auto voxels = static_cast<std::size_t>(d[0] * d[1] * count);
    APBR_CHECK(out.size() == voxels * bytesPerVoxel(decoder_.output), "slab buffer has the wrong size");
    if (count == 0) return;
    std::span<std::byte> raw = out;
    if (!decoder_.sameSize()) {
      staging.resize(voxels * inputTypeBytes(decoder_.input));
      raw = staging;
    }
    std::array<hsize_t, 4> start{}, size{};
    const int offset = rank_ == 4 ? 1 : 0;
    if (rank_ == 4) {
      start[0] = static_cast<hsize_t>(step);
      size[0] = 1;
    }
    start[offset] = static_cast<hsize_t>(z0);
    size[offset] = static_cast<hsize_t>(count);
    size[offset + 1] = static_cast<hsize_t>(d[1]);
    size[offset + 2] = static_cast<hsize_t>(d[0]);
    // The file is open only while it is read, so a series of many files holds one at a time.
    if (!dataset_.valid()) {
      file_ = Hdf5Handle(quietly([&] { return H5Fopen(path_.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT); }), H5Fclose);
      if (file_.valid())
        dataset_ = Hdf5Handle(quietly([&] { return H5Dopen2(file_.get(), datasetName_.c_str(), H5P_DEFAULT); }), H5Dclose);
      if (!dataset_.valid()) throw DataError(description_.source + ": cannot open the dataset again to read it");
    }
    Hdf5Handle fileSpace(H5Dget_space(dataset_.get()), H5Sclose);
    const hsize_t memorySize = voxels;
    Hdf5Handle memorySpace(H5Screate_simple(1, &memorySize, nullptr), H5Sclose);
    const bool ok =
        fileSpace.valid() && memorySpace.valid() &&
        quietly([&] { return H5Sselect_hyperslab(fileSpace.get(), H5S_SELECT_SET, start.data(), nullptr, size.data(), nullptr); }) >= 0 &&
        quietly([&] {
          return H5Dread(dataset_.get(), nativeType(decoder_.input), memorySpace.get(), fileSpace.get(), H5P_DEFAULT, raw.data());
        }) >= 0;
    if (!ok)
      throw DataError(description_.source + ": cannot read slices " + std::to_string(z0) + " to " +
                      std::to_string(z0 + count - 1) + (rank_ == 4 ? " of step " + std::to_string(step) : std::string()) +
                      " (corrupt, truncated, or compressed with a filter this HDF5 library lacks)");
    decoder_.decode(raw, out, counts_);
    if (step == description_.stepCount() - 1 && z0 + count == d[2]) {
      dataset_ = Hdf5Handle();
      file_ = Hdf5Handle();
    }
  }

private:
  std::filesystem::path path_;
  std::string datasetName_;
  Hdf5Handle file_; // declared before the dataset: closed after it
  Hdf5Handle dataset_;
  int rank_;
  VolumeDescription description_;
  VoxelDecoder decoder_;
  MissingCounts counts_;
};

ScalarType Hdf5SlabReader::type() const { return volume_.description().type; }
Index3 Hdf5SlabReader::dims() const { return volume_.description().grid.dims; }
void Hdf5SlabReader::readSlab(std::int64_t z0, std::int64_t count, std::span<std::byte> out) {
  volume_.readSlab(step_, z0, count, out, staging_);
}

} // namespace

std::unique_ptr<VolumeBase> openHdf5Volume(const std::filesystem::path& path, const std::string& datasetName,
                                           const ReadOptions& options) {
  const std::string fileName = displayName(path);
  const std::int64_t bytes = fileSize(path);
  if (quietly([&] { return H5Fis_hdf5(path.c_str()); }) <= 0) throw DataError(fileName + ": not an HDF5 file");
  Hdf5Handle file(quietly([&] { return H5Fopen(path.c_str(), H5F_ACC_RDONLY, H5P_DEFAULT); }), H5Fclose);
  if (!file.valid()) throw DataError(fileName + ": cannot open the HDF5 file (corrupt or truncated)");

  std::string name = datasetName;
  if (name.empty()) {
    DatasetSearch search;
    quietly([&] { return H5Lvisit(file.get(), H5_INDEX_NAME, H5_ITER_INC, collectVolumes, &search); });
    if (search.volumes.size() != 1) {
      std::string list;
      for (const auto& v : search.volumes) list += (list.empty() ? "" : ", ") + v;
      throw DataError(fileName + ": " +
                      (search.volumes.empty() ? std::string("holds no 3-D or 4-D dataset")
                                              : "holds several 3-D/4-D datasets (" + list + "); name one as " + fileName +
                                                    ":/path"));
    }
    name = search.volumes[0];
  }
  const std::string source = fileName + ":" + name;
  Hdf5Handle dataset(quietly([&] { return H5Dopen2(file.get(), name.c_str(), H5P_DEFAULT); }), H5Dclose);
  if (!dataset.valid()) throw DataError(fileName + ": no dataset '" + name + "'");
  Hdf5Handle space(H5Dget_space(dataset.get()), H5Sclose);
  const int rank = H5Sget_simple_extent_ndims(space.get());
  if (rank != 3 && rank != 4)
    throw DataError(source + ": the dataset has " + std::to_string(rank) + " dimensions; 3 (z, y, x) or 4 (t, z, y, x) expected");
  std::array<hsize_t, 4> extent{};
  H5Sget_simple_extent_dims(space.get(), extent.data(), nullptr);
  const int o = rank == 4 ? 1 : 0;
  const Index3 dims{static_cast<std::int64_t>(extent[o + 2]), static_cast<std::int64_t>(extent[o + 1]),
                    static_cast<std::int64_t>(extent[o])};
  const std::int64_t steps = rank == 4 ? static_cast<std::int64_t>(extent[0]) : 1;

  Hdf5Handle type(H5Dget_type(dataset.get()), H5Tclose);
  const auto inputType = inputTypeOf(type.get());
  if (!inputType)
    throw DataError(source + ": the element type is not supported (integers of 8 to 64 bits, 32- or 64-bit floats)");

  VolumeDescription description;
  description.source = source;
  description.fileBytes = bytes;
  description.voxelBytes = checkedVoxelCount(dims, steps, inputTypeBytes(*inputType), source) *
                           static_cast<std::int64_t>(inputTypeBytes(*inputType));
  std::string attribute;
  glm::dvec3 spacing(1.0);
  if (const auto s = spacingAttribute(dataset.get(), attribute)) {
    spacing = *s;
    description.notes.push_back(source + ": spacing from its '" + attribute + "' attribute (z, y, x order)");
  } else {
    description.notes.push_back(source + ": no 'spacing' or 'element_size_um' attribute; unit spacing assumed");
  }
  glm::dmat3 axes(1.0);
  for (int a = 0; a < 3; ++a) axes[a][a] = spacing[a];
  description.grid = gridFromAffine(dims, axes, glm::dvec3(0.0), source);
  description.timeValues.resize(static_cast<std::size_t>(steps));
  for (std::int64_t t = 0; t < steps; ++t) description.timeValues[static_cast<std::size_t>(t)] = static_cast<double>(t);
  if (rank == 4) description.notes.push_back(source + ": the first of 4 dimensions (" + std::to_string(steps) + ") read as time steps");

  VoxelDecoder decoder;
  decoder.input = *inputType;
  decoder.swapBytes = false; // HDF5 converts to the native memory type
  chooseOutput(description, decoder, options);
  return std::make_unique<Hdf5Volume>(path, name, rank, std::move(description), decoder);
}

} // namespace apbr::renderer::io
