#include "apbr/renderer/memory_dataset.hpp"

#include "apbr/renderer/errors.hpp"
#include "store/value_range.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>
#include <limits>
#include <utility>

namespace apbr::renderer {

namespace {

template <typename T> void storeInteger(std::byte* p, double value, const FieldInfo& field) {
  const double rounded = std::round(value); // check after rounding: 255.6 does not fit uint8
  if (!std::isfinite(rounded) || rounded < static_cast<double>(std::numeric_limits<T>::lowest()) ||
      rounded > static_cast<double>(std::numeric_limits<T>::max()))
    throw RequestError("value " + std::to_string(value) + " does not fit field '" + field.name + "' (" +
                       std::string(scalarTypeName(field.type)) + ")");
  const T v = static_cast<T>(rounded);
  std::memcpy(p, &v, sizeof(T));
}

void checkIndex(const DatasetInfo& info, std::size_t field, std::int64_t step) {
  if (field >= info.fields.size())
    throw RequestError("field index " + std::to_string(field) + " out of range (dataset has " +
                       std::to_string(info.fields.size()) + " fields)");
  if (step < 0 || step >= info.stepCount())
    throw RequestError("step " + std::to_string(step) + " out of range (dataset has " + std::to_string(info.stepCount()) +
                       " steps)");
}

void checkBrick(const DatasetInfo& info, const Index3& brick) {
  const Index3 counts = info.brickGrid().counts();
  for (int a = 0; a < 3; ++a)
    if (brick[a] < 0 || brick[a] >= counts[a])
      throw RequestError("brick (" + std::to_string(brick[0]) + ", " + std::to_string(brick[1]) + ", " +
                         std::to_string(brick[2]) + ") outside the brick grid");
}

/// Copies z-slices out of a MemoryDataset step.
class MemorySlabReader final : public SlabReader {
public:
  MemorySlabReader(ScalarType type, Index3 dims, std::span<const std::byte> voxels)
      : type_(type), dims_(dims), voxels_(voxels) {}
  ScalarType type() const override { return type_; }
  Index3 dims() const override { return dims_; }
  void readSlab(std::int64_t z0, std::int64_t count, std::span<std::byte> out) override {
    if (z0 < 0 || count < 0 || z0 + count > dims_[2])
      throw RequestError("slab [" + std::to_string(z0) + ", " + std::to_string(z0 + count) + ") outside 0.." +
                         std::to_string(dims_[2]));
    const std::size_t slice = static_cast<std::size_t>(dims_[0] * dims_[1]) * bytesPerVoxel(type_);
    APBR_CHECK(out.size() == slice * static_cast<std::size_t>(count), "slab buffer size must match the slab");
    if (count > 0) std::memcpy(out.data(), voxels_.data() + slice * static_cast<std::size_t>(z0), out.size());
  }

private:
  ScalarType type_;
  Index3 dims_;
  std::span<const std::byte> voxels_;
};

} // namespace

MemoryDataset::MemoryDataset(DatasetInfo info) : info_(std::move(info)) {
  for (int a = 0; a < 3; ++a)
    if (info_.grid.dims[a] < 1) throw RequestError("grid dimensions must be positive");
  if (info_.brickSize < 1) throw RequestError("brick size must be positive");
  if (info_.timeValues.empty()) throw RequestError("a dataset needs at least one time step");
  data_.reserve(info_.fields.size() * static_cast<std::size_t>(info_.stepCount()));
  for (const FieldInfo& f : info_.fields)
    for (std::int64_t s = 0; s < info_.stepCount(); ++s)
      data_.emplace_back(static_cast<std::size_t>(info_.grid.voxelCount()) * bytesPerVoxel(f.type));
}

std::size_t MemoryDataset::offset(const Index3& voxel) const {
  const Index3& d = info_.grid.dims;
  for (int a = 0; a < 3; ++a)
    if (voxel[a] < 0 || voxel[a] >= d[a])
      throw RequestError("voxel (" + std::to_string(voxel[0]) + ", " + std::to_string(voxel[1]) + ", " +
                         std::to_string(voxel[2]) + ") outside the grid");
  return static_cast<std::size_t>((voxel[2] * d[1] + voxel[1]) * d[0] + voxel[0]);
}

std::span<std::byte> MemoryDataset::voxels(std::size_t field, std::int64_t step) {
  checkIndex(info_, field, step);
  return data_[field * static_cast<std::size_t>(info_.stepCount()) + static_cast<std::size_t>(step)];
}

std::span<const std::byte> MemoryDataset::voxels(std::size_t field, std::int64_t step) const {
  checkIndex(info_, field, step);
  return data_[field * static_cast<std::size_t>(info_.stepCount()) + static_cast<std::size_t>(step)];
}

void MemoryDataset::set(std::size_t field, std::int64_t step, const Index3& voxel, double value) {
  std::byte* const base = voxels(field, step).data(); // validates field and step first
  const FieldInfo& f = info_.fields[field];
  std::byte* const p = base + offset(voxel) * bytesPerVoxel(f.type);
  switch (f.type) {
  case ScalarType::UInt8: storeInteger<std::uint8_t>(p, value, f); return;
  case ScalarType::UInt16: storeInteger<std::uint16_t>(p, value, f); return;
  case ScalarType::Int16: storeInteger<std::int16_t>(p, value, f); return;
  case ScalarType::Float32: {
    const float v = static_cast<float>(value);
    std::memcpy(p, &v, sizeof v);
    return;
  }
  }
}

double MemoryDataset::get(std::size_t field, std::int64_t step, const Index3& voxel) const {
  const std::byte* const base = voxels(field, step).data(); // validates field and step first
  const std::byte* const p = base + offset(voxel) * bytesPerVoxel(info_.fields[field].type);
  return decodeVoxel(info_.fields[field].type, p);
}

BrickData MemoryDataset::readBrick(std::size_t field, std::int64_t step, const Index3& brick) const {
  const std::span<const std::byte> src = voxels(field, step);
  checkBrick(info_, brick);
  const BrickGrid grid = info_.brickGrid();
  const Index3 begin = grid.voxelBegin(brick);
  const Index3 end = grid.voxelEnd(brick);
  const Index3& d = info_.grid.dims;
  const std::size_t bpv = bytesPerVoxel(info_.fields[field].type);
  BrickData out(info_.fields[field].type, info_.brickSize); // zero-filled: the padding
  const std::size_t row = static_cast<std::size_t>(end[0] - begin[0]) * bpv;
  for (std::int64_t z = begin[2]; z < end[2]; ++z)
    for (std::int64_t y = begin[1]; y < end[1]; ++y) {
      const std::size_t from = static_cast<std::size_t>((z * d[1] + y) * d[0] + begin[0]) * bpv;
      const std::size_t to = out.linear(0, y - begin[1], z - begin[2]) * bpv;
      std::memcpy(out.data() + to, src.data() + from, row);
    }
  return out;
}

BrickRange MemoryDataset::brickRange(std::size_t field, std::int64_t step, const Index3& brick) const {
  const std::span<const std::byte> src = voxels(field, step);
  checkBrick(info_, brick);
  const BrickGrid grid = info_.brickGrid();
  const Index3 begin = grid.voxelBegin(brick);
  const Index3 end = grid.voxelEnd(brick);
  const Index3& d = info_.grid.dims;
  const FieldInfo& f = info_.fields[field];
  const std::size_t bpv = bytesPerVoxel(f.type);
  store::ValueRange range;
  for (std::int64_t z = begin[2]; z < end[2]; ++z)
    for (std::int64_t y = begin[1]; y < end[1]; ++y) {
      const std::size_t from = static_cast<std::size_t>((z * d[1] + y) * d[0] + begin[0]) * bpv;
      store::accumulateRange(f.type, src.data() + from, static_cast<std::size_t>(end[0] - begin[0]), f.missingValue, range);
    }
  return range.toBrickRange();
}

void MemoryDataset::updateValueRanges() {
  for (std::size_t field = 0; field < info_.fields.size(); ++field) {
    FieldInfo& f = info_.fields[field];
    store::ValueRange range;
    for (std::int64_t step = 0; step < info_.stepCount(); ++step) {
      const std::span<const std::byte> v = std::as_const(*this).voxels(field, step);
      store::accumulateRange(f.type, v.data(), v.size() / bytesPerVoxel(f.type), f.missingValue, range);
    }
    // A field with no valid voxel at all gets [0, 0]: the metadata holds finite numbers only.
    f.valueMin = range.empty() ? 0.0 : range.min;
    f.valueMax = range.empty() ? 0.0 : range.max;
  }
}

std::unique_ptr<SlabReader> MemoryDataset::slabReader(std::size_t field, std::int64_t step) const {
  const std::span<const std::byte> v = voxels(field, step); // validates field before it is used below
  return std::make_unique<MemorySlabReader>(info_.fields[field].type, info_.grid.dims, v);
}

} // namespace apbr::renderer
