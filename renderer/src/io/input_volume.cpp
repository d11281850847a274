// Choosing a reader for an input, and lists of inputs as time steps.
#include "io/volume_base.hpp"

#include "apbr/renderer/errors.hpp"

#include <algorithm>
#include <cmath>
#include <cstring>

namespace apbr::renderer::io {

namespace {

std::string lowerExtension(const std::filesystem::path& path) {
  std::string name = path.filename().string();
  std::transform(name.begin(), name.end(), name.begin(), [](unsigned char c) { return std::tolower(c); });
  for (const char* ext : {".nii.gz", ".raw.gz"})
    if (name.size() > std::strlen(ext) && name.compare(name.size() - std::strlen(ext), std::string::npos, ext) == 0) return ext;
  std::string ext = path.extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return std::tolower(c); });
  return ext;
}

bool startsWith(const std::vector<std::byte>& bytes, std::string_view magic) {
  return bytes.size() >= magic.size() && std::memcmp(bytes.data(), magic.data(), magic.size()) == 0;
}

// A NIfTI-1 or ANALYZE header starts with sizeof_hdr = 348 in either byte order.
bool looksLikeNifti(const std::vector<std::byte>& head) {
  if (head.size() < 348) return false;
  const auto b = [&](std::size_t i) { return std::to_integer<unsigned>(head[i]); };
  const bool little = b(0) == 0x5c && b(1) == 0x01 && b(2) == 0 && b(3) == 0;
  const bool big = b(0) == 0 && b(1) == 0 && b(2) == 0x01 && b(3) == 0x5c;
  return little || big;
}

enum class Format { Nrrd, Nifti, Hdf5, Raw };

Format detectFormat(const std::filesystem::path& path, const ReadOptions& options) {
  const auto head = fileHead(path, 348);
  const std::string ext = lowerExtension(path);
  if (startsWith(head, "NRRD") || ext == ".nrrd" || ext == ".nhdr") return Format::Nrrd;
  if (startsWith(head, "\x89HDF\r\n\x1a\n") || ext == ".h5" || ext == ".hdf5" || ext == ".he5" || ext == ".hdf")
    return Format::Hdf5;
  if (ext == ".nii" || ext == ".nii.gz" || ext == ".hdr") return Format::Nifti;
  if (options.raw) return Format::Raw;
  const bool gzip = head.size() >= 2 && std::to_integer<unsigned>(head[0]) == 0x1f && std::to_integer<unsigned>(head[1]) == 0x8b;
  if (looksLikeNifti(gzip ? gzipHead(path, 348) : head)) return Format::Nifti;
  throw DataError(displayName(path) + ": unknown format (not NRRD, NIfTI-1 or HDF5 by its content or extension); for "
                                      "headerless data give the raw layout (--raw-dims, --raw-type)");
}

std::unique_ptr<VolumeBase> openBase(const std::string& input, const ReadOptions& options) {
  if (input.empty()) throw RequestError("an input file name is empty");
  std::filesystem::path path(input);
  std::string dataset;
  std::error_code error;
  if (!std::filesystem::exists(path, error)) {
    // FILE.h5:/path/in/file names a dataset inside an HDF5 file.
    const auto split = input.find(":/");
    if (split != std::string::npos && std::filesystem::exists(input.substr(0, split), error)) {
      path = input.substr(0, split);
      dataset = input.substr(split + 1);
      return openHdf5Volume(path, dataset, options);
    }
    throw DataError(input + ": no such file");
  }
  switch (detectFormat(path, options)) {
  case Format::Nrrd: return openNrrdVolume(path, options);
  case Format::Nifti: return openNiftiVolume(path, options);
  case Format::Hdf5: return openHdf5Volume(path, dataset, options);
  case Format::Raw: return openRawVolume(path, *options.raw, options);
  }
  throwInvariant("known format", __FILE__, __LINE__, "unhandled format");
}

std::string gridText(const VolumeDescription& d) {
  const auto& g = d.grid;
  return std::to_string(g.dims[0]) + "x" + std::to_string(g.dims[1]) + "x" + std::to_string(g.dims[2]) + " " +
         std::string(scalarTypeName(d.type));
}

std::string stripSource(const std::string& note, const std::string& source) {
  const std::string prefix = source + ": ";
  return note.rfind(prefix, 0) == 0 ? note.substr(prefix.size()) : note;
}

class SeriesVolume final : public VolumeBase {
public:
  explicit SeriesVolume(std::vector<std::unique_ptr<VolumeBase>> parts) : parts_(std::move(parts)) {
    const VolumeDescription& first = parts_.front()->description();
    description_ = first;
    // "dir/a_00.nhdr ... a_11.nhdr (12 inputs)": the folder once keeps notes readable.
    const std::filesystem::path firstPath(first.source), lastPath(parts_.back()->description().source);
    const std::string last = lastPath.parent_path() == firstPath.parent_path() ? lastPath.filename().string()
                                                                               : lastPath.string();
    description_.source = first.source + " ... " + last + " (" + std::to_string(parts_.size()) + " inputs)";
    description_.timeValues.clear();
    description_.fileBytes = 0;
    description_.voxelBytes = 0;
    description_.notes.clear();
    std::vector<std::string> seen;
    bool oneStepEach = true;
    bool placementDiffers = false;
    for (std::size_t p = 0; p < parts_.size(); ++p) {
      const VolumeDescription& d = parts_[p]->description();
      if (d.grid.dims != first.grid.dims || d.type != first.type)
        throw DataError(d.source + ": grid " + gridText(d) + " differs from " + first.source + "'s " + gridText(first) +
                        " (the inputs of one field are its time steps and must match)");
      if (!sameSpacing(d.grid.spacing, first.grid.spacing))
        throw DataError(d.source + ": spacing differs from " + first.source +
                        "'s (the inputs of one field are its time steps and must match)");
      placementDiffers = placementDiffers || !samePlacement(d.grid, first.grid);
      stepStart_.push_back(static_cast<std::int64_t>(description_.timeValues.size()));
      description_.timeValues.insert(description_.timeValues.end(), d.timeValues.begin(), d.timeValues.end());
      oneStepEach = oneStepEach && d.stepCount() == 1;
      description_.fileBytes += d.fileBytes;
      description_.voxelBytes += d.voxelBytes;
      // Each input repeats the same conversion notes; keep one of each.
      for (const auto& note : d.notes) {
        const std::string text = stripSource(note, d.source);
        if (std::find(seen.begin(), seen.end(), text) != seen.end()) continue;
        seen.push_back(text);
        description_.notes.push_back(description_.source + ": " + text);
      }
    }
    stepStart_.push_back(static_cast<std::int64_t>(description_.timeValues.size()));
    bool strictly = true;
    for (std::size_t i = 1; i < description_.timeValues.size(); ++i)
      strictly = strictly && description_.timeValues[i] > description_.timeValues[i - 1];
    if (oneStepEach || !strictly) { // concatenated 4-D inputs may restart their clocks
      for (std::size_t i = 0; i < description_.timeValues.size(); ++i) description_.timeValues[i] = static_cast<double>(i);
      description_.notes.push_back(description_.source + ": " + std::to_string(description_.timeValues.size()) +
                                   " time steps, numbered 0 to " + std::to_string(description_.timeValues.size() - 1) +
                                   " in input order");
    }
    if (placementDiffers)
      description_.notes.push_back(description_.source + ": the inputs' world placements differ; the first input's is used");
  }

  const VolumeDescription& description() const override { return description_; }
  std::unique_ptr<SlabReader> openStep(std::int64_t step) override {
    APBR_CHECK(step >= 0 && step < description_.stepCount(), "step out of range");
    const auto it = std::upper_bound(stepStart_.begin(), stepStart_.end(), step);
    const auto part = static_cast<std::size_t>(it - stepStart_.begin() - 1);
    return parts_[part]->openStep(step - stepStart_[part]);
  }
  MissingCounts missingCounts() const override {
    MissingCounts sum;
    for (const auto& p : parts_) sum += p->missingCounts();
    return sum;
  }

private:
  std::vector<std::unique_ptr<VolumeBase>> parts_;
  std::vector<std::int64_t> stepStart_; // first step of each part, then the total
  VolumeDescription description_;
};

} // namespace

std::unique_ptr<VolumeBase> makeSeries(std::vector<std::unique_ptr<VolumeBase>> parts) {
  APBR_CHECK(!parts.empty(), "a series needs at least one input");
  if (parts.size() == 1) return std::move(parts.front());
  return std::make_unique<SeriesVolume>(std::move(parts));
}

} // namespace apbr::renderer::io

namespace apbr::renderer {

std::unique_ptr<InputVolume> openInputVolume(const std::string& input, const ReadOptions& options) {
  return io::applyAxisPositions(io::openBase(input, options), options);
}

std::unique_ptr<InputVolume> openInputSeries(const std::vector<std::string>& inputs, const ReadOptions& options) {
  if (inputs.empty()) throw RequestError("no input files given");
  std::vector<std::unique_ptr<io::VolumeBase>> parts;
  for (const auto& input : inputs) parts.push_back(io::openBase(input, options));
  return io::applyAxisPositions(io::makeSeries(std::move(parts)), options);
}

} // namespace apbr::renderer
