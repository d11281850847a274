// Headerless raw files, laid out as the caller says (apbr convert --raw-*).
#include "io/volume_base.hpp"

#include "apbr/renderer/errors.hpp"

#include <bit>
#include <cmath>

namespace apbr::renderer::io {

std::unique_ptr<VolumeBase> openRawVolume(const std::filesystem::path& path, const RawLayout& raw,
                                          const ReadOptions& options) {
  const std::string source = displayName(path);
  const auto type = parseInputType(raw.type);
  if (!type)
    throw RequestError("raw type '" + raw.type +
                       "' is unknown (uint8, int8, uint16, int16, uint32, int32, uint64, int64, float32, float64)");
  for (int a = 0; a < 3; ++a) {
    if (raw.dims[a] <= 0) throw RequestError("raw dims must be positive (got " + std::to_string(raw.dims[a]) + ")");
    if (!(raw.spacing[a] > 0.0) || !std::isfinite(raw.spacing[a])) throw RequestError("raw spacing must be positive");
  }
  if (raw.headerBytes < 0) throw RequestError("raw header bytes must not be negative");

  const std::int64_t voxels = checkedVoxelCount(raw.dims, 1, inputTypeBytes(*type), source);
  const std::int64_t dataBytes = voxels * static_cast<std::int64_t>(inputTypeBytes(*type));
  const std::int64_t expected = raw.headerBytes + dataBytes;
  const std::int64_t actual = fileSize(path);
  // A gzip-compressed raw file can only be checked while it is read.
  const bool gzip = isGzipFile(path);
  if (!gzip && actual != expected)
    throw DataError(source + ": the file has " + std::to_string(actual) + " bytes, but " + std::to_string(raw.dims[0]) +
                    "x" + std::to_string(raw.dims[1]) + "x" + std::to_string(raw.dims[2]) + " " + raw.type + " voxels" +
                    (raw.headerBytes ? " after a " + std::to_string(raw.headerBytes) + "-byte header" : std::string()) +
                    " need exactly " + std::to_string(expected) + " bytes");

  StreamVolumeLayout layout;
  VolumeDescription& d = layout.description;
  d.source = source;
  d.grid.dims = raw.dims;
  d.grid.spacing = raw.spacing;
  d.fileBytes = actual;
  d.voxelBytes = dataBytes;
  layout.decoder.input = *type;
  layout.decoder.swapBytes = inputTypeBytes(*type) > 1 && raw.bigEndian != (std::endian::native == std::endian::big);
  chooseOutput(d, layout.decoder, options);
  const std::int64_t skip = raw.headerBytes;
  layout.open = [path, skip, gzip]() { return gzip ? openGzipStream(path, skip) : openRawStream(path, skip); };
  return makeStreamVolume(std::move(layout));
}

} // namespace apbr::renderer::io
