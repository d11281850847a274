#include "store/store_layout.hpp"

#include <cmath>
#include <set>

namespace apbr::renderer::store {

bool isSafeName(const std::string& name) {
  if (name.empty() || name.size() > 255 || name.front() == '.') return false;
  for (char c : name)
    if (c == '/' || c == '\\' || c == '\0') return false;
  return true;
}

namespace {

bool representable(ScalarType type, double value) {
  if (std::floor(value) != value) return false;
  switch (type) {
  case ScalarType::UInt8: return value >= 0 && value <= 255;
  case ScalarType::UInt16: return value >= 0 && value <= 65535;
  case ScalarType::Int16: return value >= -32768 && value <= 32767;
  case ScalarType::Float32: return false;
  }
  return false;
}

} // namespace

std::string datasetInfoProblem(const DatasetInfo& info) {
  if (info.fields.empty()) return "the dataset has no fields";
  if (info.timeValues.empty()) return "the dataset has no time steps";
  if (info.stepCount() > maxSteps) return "the dataset has more than " + std::to_string(maxSteps) + " time steps";
  if (info.brickSize < 1 || info.brickSize > 1024) return "brick size " + std::to_string(info.brickSize) + " is not in [1, 1024]";
  for (int a = 0; a < 3; ++a)
    if (info.grid.dims[a] < 1 || info.grid.dims[a] > maxAxisVoxels)
      return "grid dimension " + std::to_string(info.grid.dims[a]) + " is not in [1, " + std::to_string(maxAxisVoxels) + "]";
  // In double: with tiny bricks the brick count of a huge grid overflows int64.
  const Index3 counts = info.brickGrid().counts();
  const double bricks = static_cast<double>(counts[0]) * static_cast<double>(counts[1]) * static_cast<double>(counts[2]);
  if (bricks * static_cast<double>(info.stepCount()) * 8.0 > static_cast<double>(maxBrickRangeBytes))
    return "the dataset has too many bricks (" + std::to_string(counts[0]) + " x " + std::to_string(counts[1]) + " x " +
           std::to_string(counts[2]) + " a step); use larger bricks";
  std::set<std::string> names;
  for (const FieldInfo& f : info.fields) {
    if (!isSafeName(f.name)) return "field name '" + f.name + "' cannot be a directory name (empty, '/', or leading '.')";
    if (f.name == brickRangeGroup || f.name == meshGroup) return "field name '" + f.name + "' is reserved by the store layout";
    if (!names.insert(f.name).second) return "field name '" + f.name + "' appears twice";
    if (f.missingValue && f.type == ScalarType::Float32)
      return "field '" + f.name + "' is float32 and so marks missing voxels with NaN, not a missing_value";
    if (f.missingValue && !representable(f.type, *f.missingValue))
      return "field '" + f.name + "' has a missing_value its type cannot hold";
  }
  std::set<std::string> meshNames;
  for (const MeshInfo& m : info.meshes) {
    if (!isSafeName(m.name)) return "mesh name '" + m.name + "' cannot be a directory name (empty, '/', or leading '.')";
    if (!meshNames.insert(m.name).second) return "mesh name '" + m.name + "' appears twice";
  }
  return {};
}

} // namespace apbr::renderer::store
