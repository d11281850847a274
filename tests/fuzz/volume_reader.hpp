#pragma once
// The body shared by the NRRD and NIfTI targets: open the file as `apbr convert` does, and read
// the first step of a small volume, so the header's claims meet the decoder.
#include "fuzz_support.hpp"

#include "apbr/renderer/errors.hpp"

#include "apbr/renderer/importers.hpp"

#include <vector>

namespace apbr::fuzz {

/// Volumes up to this many voxels are read; bigger ones (a header may claim anything) are only
/// described, which keeps each input fast.
inline constexpr std::int64_t maxVoxelsRead = std::int64_t{1} << 16;

inline void openAndReadVolume(const std::filesystem::path& file) {
  using namespace apbr::renderer;
  try {
    auto volume = openInputVolume(file.string(), ReadOptions{});
    const VolumeDescription& description = volume->description();
    if (description.stepCount() < 1) fail("a volume with no steps was accepted");
    const auto& dims = description.grid.dims;
    if (dims[0] < 1 || dims[1] < 1 || dims[2] < 1) fail("a volume with an empty axis was accepted");
    if (description.grid.voxelCount() > maxVoxelsRead) return;
    auto reader = volume->openStep(0);
    std::vector<std::byte> voxels(static_cast<std::size_t>(description.grid.voxelCount()) *
                                  bytesPerVoxel(reader->type()));
    reader->readSlab(0, dims[2], voxels);
    (void)volume->readingNotes();
  } catch (const DataError&) {
  } catch (const RequestError&) {
  }
}

} // namespace apbr::fuzz
