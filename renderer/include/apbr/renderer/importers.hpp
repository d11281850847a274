#pragma once
// Input files (raw, NRRD, NIfTI-1, HDF5, lists of files as time steps) and the import behind
// `apbr convert` (DESIGN.md 4). Readers stream: a step is read slab by slab in increasing z, so a
// step larger than RAM can be converted.
#include "apbr/renderer/dataset.hpp"
#include "apbr/renderer/volume_input.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <glm/glm.hpp>

#include <array>
#include <cstdint>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace apbr::renderer {

/// What to do with an axis whose sample positions are not evenly spaced.
enum class NonUniformAxis : std::uint8_t {
  Resample, // linear interpolation onto a uniform axis (a sample next to a missing one is missing)
  Reject,   // DataError naming the axis
};

/// The layout of a headerless raw file. The file's size must be exactly headerBytes plus the
/// voxels' bytes.
struct RawLayout {
  Index3 dims{0, 0, 0};
  /// Element type: uint8, int8, uint16, int16, uint32, int32, uint64, int64, float32, float64 (and
  /// NRRD's spellings: uchar, short, float, double, ...). Unknown names are a RequestError.
  std::string type;
  glm::dvec3 spacing{1.0};
  bool bigEndian = false;
  std::int64_t headerBytes = 0;
};

/// What the reader needs beyond the file itself.
struct ReadOptions {
  std::optional<RawLayout> raw; // used for inputs that are not NRRD, NIfTI or HDF5
  NonUniformAxis nonUniform = NonUniformAxis::Resample;
  /// A value (as stored in the file) that marks missing voxels. Float outputs store NaN instead;
  /// integer outputs keep the value and record it in FieldInfo::missingValue. NaN, infinities and
  /// the conventional fill values (+-1e34 as Ferret writes, netCDF's default 9.96921e36) are
  /// always missing in float inputs.
  std::optional<double> missingValue;
  /// Sample positions along x, y, z for inputs whose header cannot express a non-uniform axis
  /// (NRRD, raw): e.g. the ocean's 19 depths. Empty: the header's uniform spacing. Positions
  /// must increase; evenly spaced ones just set spacing and origin on that axis.
  std::array<std::vector<double>, 3> axisPositions;
};

/// One input's grid and contents, known from its header (no voxel has been read).
struct VolumeDescription {
  std::string source; // the input as given
  GridGeometry grid;
  ScalarType type = ScalarType::UInt8; // what the step readers deliver
  std::string inputType;               // the element type in the file ("int32", "float64", ...)
  std::vector<double> timeValues{0.0}; // one per step
  std::int64_t fileBytes = 0;          // bytes of the input's files on disk
  std::int64_t voxelBytes = 0;         // bytes of all steps' voxels in the input's type, uncompressed
  std::optional<double> missingValue;  // integer outputs: the value marking missing voxels
  std::vector<std::string> notes;      // conversions, resampling, units, placement decisions

  std::int64_t stepCount() const { return static_cast<std::int64_t>(timeValues.size()); }
};

/// An opened input: a description and a reader per step.
class InputVolume {
public:
  virtual ~InputVolume() = default;
  virtual const VolumeDescription& description() const = 0;
  /// A reader of one step that refers to this input, which must outlive it. Opening steps in
  /// increasing order is cheapest: a compressed stream is then decompressed once.
  virtual std::unique_ptr<SlabReader> openStep(std::int64_t step) = 0;
  /// What reading found so far (missing voxels made NaN, ...): ask after the steps were read.
  virtual std::vector<std::string> readingNotes() const = 0;
};

/// Opens one input: FILE.nrrd|.nhdr, FILE.nii|.nii.gz|.hdr, FILE.h5:/path/to/dataset (or just
/// FILE.h5 when it holds one 3-D/4-D dataset), or a raw file with options.raw. The format comes
/// from the file's magic bytes, then its extension. Throws DataError for a bad or unreadable file,
/// RequestError for unusable options.
std::unique_ptr<InputVolume> openInputVolume(const std::string& input, const ReadOptions& options);
/// Several inputs as one series of steps, in order: each must have the same grid and element
/// type (else DataError naming the file that differs). One input is openInputVolume's result.
std::unique_ptr<InputVolume> openInputSeries(const std::vector<std::string>& inputs, const ReadOptions& options);

/// One field of an import: its name (empty: the inputs' common file stem, ch2.nii.gz -> ch2,
/// ocean_temp_t00.nhdr ... ocean_temp_t11.nhdr -> ocean_temp) and its inputs as steps.
struct FieldInput {
  std::string name;
  std::vector<std::string> inputs;
};

/// Everything `apbr convert` asks for.
struct ImportRequest {
  std::filesystem::path out; // the store to create; must not exist
  std::vector<FieldInput> fields;
  std::optional<RawLayout> raw;
  std::vector<std::string> meshes; // OBJ, PLY, STL files stored with the dataset
  std::int64_t brickSize = 64;
  StoreWriteOptions write;
  NonUniformAxis nonUniform = NonUniformAxis::Resample;
  std::optional<double> missingValue;
  std::array<std::vector<double>, 3> axisPositions; // as ReadOptions::axisPositions
  std::string name; // dataset name; empty: the store's file name without extension
};

/// What an import did. `notes` are one line each, for the user to read.
struct ImportReport {
  DatasetInfo info;             // as committed (value ranges from the data written)
  std::int64_t inputBytes = 0;  // bytes of the input files on disk (volumes and meshes)
  std::int64_t voxelBytes = 0;  // uncompressed voxel bytes read, in the inputs' types
  double seconds = 0.0;         // wall time of the whole import
  std::vector<std::string> notes;
};

/// Reads every input, checks that all fields share one grid (dims, and spacing within 1e-6
/// relative; DataError naming both otherwise) and one step count, and writes a new store with
/// ZarrStoreWriter. Meshes get colour (0.9, 0.8, 0.7) and opacity 0.4. On any error nothing is
/// left at `request.out`.
ImportReport importDataset(const ImportRequest& request);

} // namespace apbr::renderer
