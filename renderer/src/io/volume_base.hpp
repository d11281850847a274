#pragma once
// The pieces behind openInputVolume: one reader per format, the stream-backed volume most of them
// share, the axis resampler and the series of files.
#include "apbr/renderer/importers.hpp"

#include "io/byte_stream.hpp"
#include "io/voxel_decoder.hpp"

#include <glm/glm.hpp>

#include <filesystem>
#include <functional>
#include <memory>
#include <string>
#include <vector>

namespace apbr::renderer::io {

/// An input volume that counts the missing voxels it decoded.
class VolumeBase : public InputVolume {
public:
  std::vector<std::string> readingNotes() const override;
  virtual MissingCounts missingCounts() const = 0;
};

/// Voxels in a byte stream: steps one after another, each step z-slices of y-rows, x fastest.
struct StreamVolumeLayout {
  VolumeDescription description;
  VoxelDecoder decoder;
  /// A new stream positioned at step 0's first voxel.
  std::function<std::unique_ptr<ByteStream>()> open;
};
std::unique_ptr<VolumeBase> makeStreamVolume(StreamVolumeLayout layout);

std::unique_ptr<VolumeBase> openRawVolume(const std::filesystem::path& path, const RawLayout& layout,
                                          const ReadOptions& options);
std::unique_ptr<VolumeBase> openNrrdVolume(const std::filesystem::path& path, const ReadOptions& options);
std::unique_ptr<VolumeBase> openNiftiVolume(const std::filesystem::path& path, const ReadOptions& options);
/// `dataset` empty: the file's only 3-D or 4-D dataset.
std::unique_ptr<VolumeBase> openHdf5Volume(const std::filesystem::path& path, const std::string& dataset,
                                           const ReadOptions& options);

/// Applies options.axisPositions (resample or reject non-uniform axes); returns `volume` itself
/// when no positions are given.
std::unique_ptr<VolumeBase> applyAxisPositions(std::unique_ptr<VolumeBase> volume, const ReadOptions& options);
/// Several volumes as consecutive steps; they must agree on grid and type.
std::unique_ptr<VolumeBase> makeSeries(std::vector<std::unique_ptr<VolumeBase>> parts);

/// A grid from an index-to-world affine (columns: one index step along x, y, z; `origin`: the
/// world position of voxel 0): spacing = column lengths, transform = the remaining rotation (or
/// general linear part), origin in the transform's frame. DataError (naming `source`) if an axis
/// has zero or non-finite length.
GridGeometry gridFromAffine(const Index3& dims, const glm::dmat3& axes, const glm::dvec3& origin,
                            const std::string& source);

/// The decoder and description fields every reader fills the same way: output type (float32 when
/// the input type has no stored equivalent or is scaled), missing value, conversion notes.
void chooseOutput(VolumeDescription& description, VoxelDecoder& decoder, const ReadOptions& options);

/// Spacings equal within 1e-6 relative on every axis: the tolerance for fields and steps that
/// must share a grid (headers store spacings in float or with few digits).
bool sameSpacing(const glm::dvec3& a, const glm::dvec3& b);
/// Index-to-world placements equal within 1e-6 of the largest coefficient.
bool samePlacement(const GridGeometry& a, const GridGeometry& b);
/// A number as a note shows it (shortest form, 6 significant digits).
std::string formatNumber(double value);

/// Voxels of all steps; DataError (naming `source`) on a non-positive or overflowing size.
std::int64_t checkedVoxelCount(const Index3& dims, std::int64_t steps, std::size_t bytesPerVoxel,
                               const std::string& source);

} // namespace apbr::renderer::io
