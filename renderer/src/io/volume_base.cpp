#include "io/volume_base.hpp"

#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <cmath>
#include <limits>
#include <sstream>

namespace apbr::renderer::io {

namespace {

class StreamVolume;

class StreamSlabReader final : public SlabReader {
public:
  StreamSlabReader(StreamVolume& volume, std::int64_t step) : volume_(volume), step_(step) {}
  ScalarType type() const override;
  Index3 dims() const override;
  void readSlab(std::int64_t z0, std::int64_t count, std::span<std::byte> out) override;

private:
  StreamVolume& volume_;
  std::int64_t step_;
  std::vector<std::byte> staging_; // one slab in the file's type, when it differs in size
};

class StreamVolume final : public VolumeBase {
public:
  explicit StreamVolume(StreamVolumeLayout layout) : layout_(std::move(layout)) {
    const Index3& d = layout_.description.grid.dims;
    sliceVoxels_ = d[0] * d[1];
    stepBytes_ = sliceVoxels_ * d[2] * static_cast<std::int64_t>(inputTypeBytes(layout_.decoder.input));
  }

  const VolumeDescription& description() const override { return layout_.description; }
  MissingCounts missingCounts() const override { return counts_; }

  std::unique_ptr<SlabReader> openStep(std::int64_t step) override {
    APBR_CHECK(step >= 0 && step < layout_.description.stepCount(), "step out of range");
    return std::make_unique<StreamSlabReader>(*this, step);
  }

  const VoxelDecoder& decoder() const { return layout_.decoder; }
  std::int64_t sliceVoxels() const { return sliceVoxels_; }

  void readSlab(std::int64_t step, std::int64_t z0, std::int64_t count, std::span<std::byte> out,
                std::vector<std::byte>& staging) {
    const Index3& d = layout_.description.grid.dims;
    APBR_CHECK(z0 >= 0 && count >= 0 && z0 + count <= d[2], "slab outside the grid");
    const std::int64_t voxels = sliceVoxels_ * count;
    APBR_CHECK(out.size() == static_cast<std::size_t>(voxels) * bytesPerVoxel(layout_.decoder.output),
               "slab buffer has the wrong size");
    const auto inBytes = static_cast<std::size_t>(voxels) * inputTypeBytes(layout_.decoder.input);
    std::span<std::byte> raw = out;
    if (!layout_.decoder.sameSize()) {
      staging.resize(inBytes);
      raw = staging;
    }
    const std::int64_t offset = step * stepBytes_ + z0 * sliceVoxels_ *
                                                        static_cast<std::int64_t>(inputTypeBytes(layout_.decoder.input));
    seek(offset);
    stream_->read(raw);
    position_ += static_cast<std::int64_t>(inBytes);
    layout_.decoder.decode(raw, out, counts_);
    if (position_ == stepBytes_ * layout_.description.stepCount()) {
      stream_->finish();
      // Closed once everything is read: a series of thousands of files must not hold them all open.
      stream_.reset();
      position_ = 0;
    }
  }

private:
  void seek(std::int64_t offset) {
    // Steps and slabs normally come in order; going back means decompressing from the start.
    if (!stream_ || offset < position_) {
      stream_ = layout_.open();
      position_ = 0;
    }
    if (offset > position_) {
      stream_->skip(offset - position_);
      position_ = offset;
    }
  }

  StreamVolumeLayout layout_;
  std::int64_t sliceVoxels_ = 0;
  std::int64_t stepBytes_ = 0;
  std::unique_ptr<ByteStream> stream_;
  std::int64_t position_ = 0; // bytes from step 0's first voxel
  MissingCounts counts_;
};

ScalarType StreamSlabReader::type() const { return volume_.description().type; }
Index3 StreamSlabReader::dims() const { return volume_.description().grid.dims; }
void StreamSlabReader::readSlab(std::int64_t z0, std::int64_t count, std::span<std::byte> out) {
  volume_.readSlab(step_, z0, count, out, staging_);
}

} // namespace

std::string formatNumber(double value) {
  std::ostringstream text;
  text << value;
  return text.str();
}

bool sameSpacing(const glm::dvec3& a, const glm::dvec3& b) {
  for (int i = 0; i < 3; ++i)
    if (std::abs(a[i] - b[i]) > 1e-6 * std::max(std::abs(a[i]), std::abs(b[i]))) return false;
  return true;
}

bool samePlacement(const GridGeometry& a, const GridGeometry& b) {
  const glm::dmat4 ma = a.worldFromIndex(), mb = b.worldFromIndex();
  double scale = 1.0;
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 3; ++r) scale = std::max(scale, std::abs(ma[c][r]));
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 3; ++r)
      if (std::abs(ma[c][r] - mb[c][r]) > 1e-6 * scale) return false;
  return true;
}

std::vector<std::string> VolumeBase::readingNotes() const {
  const VolumeDescription& d = description();
  const MissingCounts counts = missingCounts();
  std::vector<std::string> notes;
  if (counts.voxels == 0) return notes;
  if (d.type != ScalarType::Float32) {
    if (d.missingValue && counts.missingValue > 0)
      notes.push_back(d.source + ": " + std::to_string(counts.missingValue) + " of " + std::to_string(counts.voxels) +
                      " voxels hold the missing value " + formatNumber(*d.missingValue) +
                      " (kept, and recorded as the field's missing value)");
    return notes;
  }
  if (counts.missing() == 0) return notes;
  std::string what;
  auto add = [&what](std::int64_t n, const std::string& text) {
    if (n == 0) return;
    what += (what.empty() ? "" : ", ") + std::to_string(n) + " " + text;
  };
  add(counts.fillValue, "held the fill value " + formatNumber(counts.firstFill) + " (Ferret/netCDF convention)");
  add(counts.missingValue, "held the missing value " + formatNumber(counts.givenMissing));
  add(counts.notANumber, "were NaN");
  add(counts.infinite, "were infinite or beyond float32's range");
  const double percent = 100.0 * static_cast<double>(counts.missing()) / static_cast<double>(counts.voxels);
  std::ostringstream text;
  text.precision(3);
  text << d.source << ": " << counts.missing() << " of " << counts.voxels << " voxels (" << percent
       << "%) are missing and stored as NaN: " << what;
  notes.push_back(text.str());
  return notes;
}

std::unique_ptr<VolumeBase> makeStreamVolume(StreamVolumeLayout layout) {
  return std::make_unique<StreamVolume>(std::move(layout));
}

GridGeometry gridFromAffine(const Index3& dims, const glm::dmat3& axes, const glm::dvec3& origin,
                            const std::string& source) {
  GridGeometry grid;
  grid.dims = dims;
  glm::dmat3 rotation(1.0);
  for (int c = 0; c < 3; ++c) {
    const double length = glm::length(axes[c]);
    if (!(length > 0.0) || !std::isfinite(length))
      throw DataError(source + ": axis " + std::string(1, "xyz"[c]) + " has zero or non-finite spacing");
    grid.spacing[c] = length;
    rotation[c] = axes[c] / length;
  }
  for (int c = 0; c < 3; ++c)
    for (int r = 0; r < 3; ++r)
      if (!std::isfinite(origin[r]) || !std::isfinite(rotation[c][r]))
        throw DataError(source + ": the grid placement is not finite");
  bool identity = true;
  for (int c = 0; c < 3; ++c)
    for (int r = 0; r < 3; ++r) identity = identity && std::abs(rotation[c][r] - (c == r ? 1.0 : 0.0)) < 1e-12;
  if (identity) {
    // Exact, so an axis-aligned file gets an identity transform and its origin unchanged.
    grid.origin = origin;
    return grid;
  }
  if (std::abs(glm::determinant(rotation)) < 1e-9)
    throw DataError(source + ": the grid axes are degenerate (two axes point the same way)");
  grid.transform = glm::dmat4(rotation);
  grid.origin = glm::inverse(rotation) * origin;
  return grid;
}

void chooseOutput(VolumeDescription& description, VoxelDecoder& decoder, const ReadOptions& options) {
  decoder.output = VoxelDecoder::outputFor(decoder.input, decoder.slope, decoder.intercept);
  decoder.missingValue = options.missingValue;
  description.type = decoder.output;
  description.inputType = std::string(inputTypeName(decoder.input));
  const bool scaled = decoder.slope != 1.0 || decoder.intercept != 0.0;
  if (scaled)
    description.notes.push_back(description.source + ": " + description.inputType + " voxels scaled by " +
                                formatNumber(decoder.slope) + " and offset by " + formatNumber(decoder.intercept) +
                                " into float32 (the header's scl_slope/scl_inter)");
  else if (decoder.output == ScalarType::Float32 && decoder.input != InputType::Float32)
    description.notes.push_back(description.source + ": " + description.inputType +
                                " voxels converted to float32 (the store keeps uint8, uint16, int16 and float32)");
  if (options.missingValue && decoder.output != ScalarType::Float32) {
    const double v = *options.missingValue;
    const bool fits = std::trunc(v) == v && v >= (decoder.output == ScalarType::Int16 ? -32768.0 : 0.0) &&
                      v <= (decoder.output == ScalarType::UInt8 ? 255.0 : decoder.output == ScalarType::Int16 ? 32767.0 : 65535.0);
    if (fits) description.missingValue = v;
    else
      description.notes.push_back(description.source + ": the missing value " + formatNumber(v) + " cannot occur in " +
                                  std::string(scalarTypeName(decoder.output)) + " data; ignored");
  }
}

std::int64_t checkedVoxelCount(const Index3& dims, std::int64_t steps, std::size_t bytesPerVoxel,
                               const std::string& source) {
  std::int64_t count = steps;
  if (steps <= 0) throw DataError(source + ": no time steps");
  for (int a = 0; a < 3; ++a) {
    if (dims[a] <= 0) throw DataError(source + ": size " + std::to_string(dims[a]) + " along " + std::string(1, "xyz"[a]) + " is not positive");
    if (count > std::numeric_limits<std::int64_t>::max() / dims[a] / static_cast<std::int64_t>(bytesPerVoxel))
      throw DataError(source + ": the grid is too large to address");
    count *= dims[a];
  }
  return count;
}

} // namespace apbr::renderer::io
