// NIfTI-1 (.nii, .nii.gz, .hdr/.img): niftilib reads the header only; the voxels are streamed
// slab by slab with our own zlib stream, because nifti_image_read(..., 1) would load every step.
#include "io/volume_base.hpp"

#include "apbr/renderer/errors.hpp"

#include <nifti1_io.h>

#include <cmath>
#include <sstream>

namespace apbr::renderer::io {

namespace {

struct NiftiImageFree {
  void operator()(nifti_image* image) const { nifti_image_free(image); }
};
using NiftiImagePtr = std::unique_ptr<nifti_image, NiftiImageFree>;

std::optional<InputType> niftiType(int datatype) {
  switch (datatype) {
  case DT_INT8: return InputType::Int8;
  case DT_UINT8: return InputType::UInt8;
  case DT_INT16: return InputType::Int16;
  case DT_UINT16: return InputType::UInt16;
  case DT_INT32: return InputType::Int32;
  case DT_UINT32: return InputType::UInt32;
  case DT_INT64: return InputType::Int64;
  case DT_UINT64: return InputType::UInt64;
  case DT_FLOAT32: return InputType::Float32;
  case DT_FLOAT64: return InputType::Float64;
  default: return std::nullopt;
  }
}

// The qform's index-to-world affine in double precision (NIfTI-1 header comments, method 2).
// niftilib's qto_xyz is computed in float; recomputing keeps the placement exact to the header.
void qformAffine(const nifti_image& image, glm::dmat3& axes, glm::dvec3& origin) {
  double b = image.quatern_b, c = image.quatern_c, d = image.quatern_d;
  double a = 1.0 - (b * b + c * c + d * d);
  if (a < 1e-7) { // b, c, d describe a 180 degree rotation; renormalise as niftilib does
    a = 1.0 / std::sqrt(b * b + c * c + d * d);
    b *= a;
    c *= a;
    d *= a;
    a = 0.0;
  } else {
    a = std::sqrt(a);
  }
  const double zoom[3] = {image.dx > 0 ? image.dx : 1.0, image.dy > 0 ? image.dy : 1.0,
                          (image.dz > 0 ? image.dz : 1.0) * (image.qfac < 0 ? -1.0 : 1.0)};
  const double r[3][3] = {{a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)},
                          {2 * (b * c + a * d), a * a + c * c - b * b - d * d, 2 * (c * d - a * b)},
                          {2 * (b * d - a * c), 2 * (c * d + a * b), a * a + d * d - c * c - b * b}};
  for (int col = 0; col < 3; ++col)
    for (int row = 0; row < 3; ++row) axes[col][row] = r[row][col] * zoom[col];
  origin = glm::dvec3(image.qoffset_x, image.qoffset_y, image.qoffset_z);
}

std::string timeUnitName(int units) {
  switch (units) {
  case NIFTI_UNITS_SEC: return "s";
  case NIFTI_UNITS_MSEC: return "ms";
  case NIFTI_UNITS_USEC: return "us";
  case NIFTI_UNITS_HZ: return "Hz";
  case NIFTI_UNITS_PPM: return "ppm";
  case NIFTI_UNITS_RADS: return "rad/s";
  default: return "unknown units";
  }
}

bool endsWith(const std::string& text, const std::string& suffix) {
  return text.size() >= suffix.size() && text.compare(text.size() - suffix.size(), suffix.size(), suffix) == 0;
}

} // namespace

std::unique_ptr<VolumeBase> openNiftiVolume(const std::filesystem::path& path, const ReadOptions& options) {
  const std::string source = displayName(path);
  const std::int64_t headerFileBytes = fileSize(path);
  NiftiImagePtr image(nifti_image_read(path.c_str(), 0));
  if (!image) throw DataError(source + ": not a readable NIfTI-1 file (niftilib could not read its header)");
  const nifti_image& nim = *image;

  const auto type = niftiType(nim.datatype);
  if (!type)
    throw DataError(source + ": NIfTI datatype " + std::to_string(nim.datatype) + " (" + nifti_datatype_string(nim.datatype) +
                    ") is not supported (integers, float32, float64)");
  if (nim.nu > 1 || nim.nv > 1 || nim.nw > 1)
    throw DataError(source + ": " + std::to_string(nim.ndim) +
                    "-D image (dims 5 to 7 > 1: vectors or tensors per voxel); only 3-D and 4-D volumes are supported");
  const Index3 dims{std::max(nim.nx, 1), std::max(nim.ny, 1), std::max(nim.nz, 1)};
  const std::int64_t steps = std::max(nim.nt, 1);

  StreamVolumeLayout layout;
  VolumeDescription& d = layout.description;
  d.source = source;

  glm::dmat3 axes(1.0);
  glm::dvec3 origin(0.0);
  if (nim.sform_code > 0) {
    for (int col = 0; col < 3; ++col)
      for (int row = 0; row < 3; ++row) axes[col][row] = nim.sto_xyz.m[row][col];
    origin = glm::dvec3(nim.sto_xyz.m[0][3], nim.sto_xyz.m[1][3], nim.sto_xyz.m[2][3]);
  } else if (nim.qform_code > 0) {
    qformAffine(nim, axes, origin);
    d.notes.push_back(source + ": placed by its qform (no sform)");
  } else {
    // NIfTI method 1 (ANALYZE 7.5): scaling only, no world placement.
    axes = glm::dmat3(1.0);
    axes[0][0] = nim.dx > 0 ? nim.dx : 1.0;
    axes[1][1] = nim.dy > 0 ? nim.dy : 1.0;
    axes[2][2] = nim.dz > 0 ? nim.dz : 1.0;
    d.notes.push_back(source + ": no sform or qform; spacing from pixdim, origin at 0");
  }
  d.grid = gridFromAffine(dims, axes, origin, source);

  d.timeValues.assign(static_cast<std::size_t>(steps), 0.0);
  if (steps > 1) {
    const double dt = nim.dt > 0 && std::isfinite(nim.dt) ? nim.dt : 1.0;
    const double t0 = std::isfinite(nim.toffset) ? nim.toffset : 0.0;
    for (std::int64_t t = 0; t < steps; ++t) d.timeValues[static_cast<std::size_t>(t)] = t0 + static_cast<double>(t) * dt;
    std::ostringstream note;
    note << source << ": " << steps << " volumes in the 4th dimension become time steps " << t0 << ", " << t0 + dt
         << ", ... (" << timeUnitName(nim.time_units) << (nim.dt > 0 ? ", pixdim[4] and toffset)" : "; pixdim[4] is not set, so 1 per step)");
    d.notes.push_back(note.str());
  }

  layout.decoder.input = *type;
  layout.decoder.swapBytes = nim.byteorder != nifti_short_order();
  // NIfTI-1: a zero (or non-finite) slope means the data are not scaled.
  if (std::isfinite(nim.scl_slope) && nim.scl_slope != 0.0f) {
    layout.decoder.slope = nim.scl_slope;
    layout.decoder.intercept = std::isfinite(nim.scl_inter) ? nim.scl_inter : 0.0;
  }
  chooseOutput(d, layout.decoder, options);

  const std::int64_t voxels = checkedVoxelCount(dims, steps, inputTypeBytes(*type), source);
  d.voxelBytes = voxels * static_cast<std::int64_t>(inputTypeBytes(*type));
  const std::filesystem::path dataPath = nim.iname ? std::filesystem::path(nim.iname) : path;
  const std::int64_t offset = nim.iname_offset;
  d.fileBytes = headerFileBytes;
  if (std::filesystem::absolute(dataPath) != std::filesystem::absolute(path)) d.fileBytes += fileSize(dataPath);
  const bool gzip = endsWith(dataPath.string(), ".gz") || isGzipFile(dataPath);
  if (!gzip) {
    const std::int64_t size = fileSize(dataPath);
    if (size < offset + d.voxelBytes)
      throw DataError(displayName(dataPath) + ": truncated: holds " + std::to_string(size) + " bytes, the header needs " +
                      std::to_string(offset + d.voxelBytes));
  }
  layout.open = [dataPath, offset, gzip]() { return gzip ? openGzipStream(dataPath, offset) : openRawStream(dataPath, offset); };
  return makeStreamVolume(std::move(layout));
}

} // namespace apbr::renderer::io
