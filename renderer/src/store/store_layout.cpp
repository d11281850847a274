#include "store/store_layout.hpp"

#include <nlohmann/json.hpp>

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

nlohmann::json multiscalesAttributes(const DatasetInfo& info, const std::string& field, int levels) {
  nlohmann::json axes = nlohmann::json::array({{{"name", "t"}, {"type", "time"}},
                                               {{"name", "z"}, {"type", "space"}},
                                               {{"name", "y"}, {"type", "space"}},
                                               {{"name", "x"}, {"type", "space"}}});
  nlohmann::json datasets = nlohmann::json::array();
  for (int level = 0; level < levels; ++level) {
    const GridGeometry g = levelGrid(info.grid, level);
    datasets.push_back({{"path", levelName(level)},
                        {"coordinateTransformations",
                         {{{"type", "scale"}, {"scale", {1.0, g.spacing.z, g.spacing.y, g.spacing.x}}},
                          {{"type", "translation"}, {"translation", {0.0, g.origin.z, g.origin.y, g.origin.x}}}}}});
  }
  nlohmann::json image = {{"version", ngffVersion}, {"name", field}, {"axes", axes}, {"datasets", datasets},
                          {"type", downsamplingType},
                          {"metadata",
                           {{"description", "2x2x2 box mean of the valid level-0 voxels; level l+1 halves level l "
                                            "per axis, rounding up"},
                            {"brick_range", std::string(brickRangeGroup) + "/" + field}}}};
  return {{"multiscales", nlohmann::json::array({image})}};
}

std::variant<int, std::string> multiscalesLevelCount(const nlohmann::json& attributes) {
  if (!attributes.is_object() || !attributes.contains("multiscales")) return std::string("no \"multiscales\" entry");
  const nlohmann::json& list = attributes.at("multiscales");
  if (!list.is_array() || list.size() != 1 || !list[0].is_object())
    return std::string("\"multiscales\" is not a list of one image");
  const nlohmann::json& image = list[0];
  if (image.value("version", "") != ngffVersion) return "multiscales version is not \"" + std::string(ngffVersion) + "\"";
  if (!image.contains("datasets") || !image.at("datasets").is_array() || image.at("datasets").empty())
    return std::string("multiscales has no datasets");
  const nlohmann::json& datasets = image.at("datasets");
  if (datasets.size() > static_cast<std::size_t>(maxLevels))
    return "multiscales has more than " + std::to_string(maxLevels) + " datasets";
  for (std::size_t level = 0; level < datasets.size(); ++level) {
    const nlohmann::json& d = datasets[level];
    if (!d.is_object() || !d.contains("path") || d.at("path") != levelName(static_cast<int>(level)))
      return "multiscales dataset " + std::to_string(level) + " is not at path \"" + levelName(static_cast<int>(level)) + "\"";
  }
  return static_cast<int>(datasets.size());
}

} // namespace apbr::renderer::store
