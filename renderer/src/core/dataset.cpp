#include "apbr/renderer/dataset.hpp"

#include "apbr/renderer/errors.hpp"

#include <glm/gtc/matrix_transform.hpp>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <limits>

namespace apbr::renderer {

glm::dmat4 GridGeometry::worldFromIndex() const {
  return transform * glm::translate(glm::dmat4(1.0), origin) * glm::scale(glm::dmat4(1.0), spacing);
}

double GridGeometry::cellVolume() const { return std::abs(glm::determinant(glm::dmat3(worldFromIndex()))); }

glm::dvec3 GridGeometry::indexBoxMax() const {
  if (boxEnd) return *boxEnd;
  return glm::dvec3(static_cast<double>(dims[0]), static_cast<double>(dims[1]), static_cast<double>(dims[2])) - 0.5;
}

double GridGeometry::smallestWorldSpacing() const {
  const glm::dmat3 j(worldFromIndex());
  return std::min({glm::length(j[0]), glm::length(j[1]), glm::length(j[2])});
}

void GridGeometry::worldBounds(glm::dvec3& lo, glm::dvec3& hi) const {
  const glm::dmat4 m = worldFromIndex();
  const glm::dvec3 a = indexBoxMin(), b = indexBoxMax();
  lo = glm::dvec3(std::numeric_limits<double>::infinity());
  hi = -lo;
  for (int corner = 0; corner < 8; ++corner) {
    const glm::dvec3 p((corner & 1) ? b.x : a.x, (corner & 2) ? b.y : a.y, (corner & 4) ? b.z : a.z);
    const glm::dvec3 w = glm::dvec3(m * glm::dvec4(p, 1.0));
    lo = glm::min(lo, w);
    hi = glm::max(hi, w);
  }
}

Index3 BrickGrid::counts() const {
  Index3 c{};
  for (int a = 0; a < 3; ++a) c[a] = (dims[a] + brickSize - 1) / brickSize;
  return c;
}

std::int64_t BrickGrid::count() const {
  const Index3 c = counts();
  return c[0] * c[1] * c[2];
}

std::int64_t BrickGrid::linear(const Index3& brick) const {
  const Index3 c = counts();
  return (brick[2] * c[1] + brick[1]) * c[0] + brick[0];
}

Index3 BrickGrid::fromLinear(std::int64_t index) const {
  const Index3 c = counts();
  return {index % c[0], (index / c[0]) % c[1], index / (c[0] * c[1])};
}

Index3 BrickGrid::voxelBegin(const Index3& brick) const {
  return {brick[0] * brickSize, brick[1] * brickSize, brick[2] * brickSize};
}

Index3 BrickGrid::voxelEnd(const Index3& brick) const {
  Index3 e{};
  for (int a = 0; a < 3; ++a) e[a] = std::min((brick[a] + 1) * brickSize, dims[a]);
  return e;
}

std::size_t DatasetInfo::fieldIndex(const std::string& fieldName) const {
  std::string known;
  for (std::size_t i = 0; i < fields.size(); ++i) {
    if (fields[i].name == fieldName) return i;
    known += (i ? ", " : "") + fields[i].name;
  }
  throw RequestError("no field '" + fieldName + "' in dataset '" + name + "' (fields: " + known + ")");
}

namespace {

template <typename Vec> nlohmann::json vecToJson(const Vec& v, int n) {
  nlohmann::json a = nlohmann::json::array();
  for (int i = 0; i < n; ++i) a.push_back(v[i]);
  return a;
}

const nlohmann::json& member(const nlohmann::json& j, const char* key, const char* where) {
  if (!j.is_object() || !j.contains(key)) throw DataError(std::string(where) + ": missing '" + key + "'");
  return j.at(key);
}

double finiteNumber(const nlohmann::json& j, const std::string& what) {
  if (!j.is_number()) throw DataError(what + " is not a number");
  double v = j.get<double>();
  if (!std::isfinite(v)) throw DataError(what + " is not finite");
  return v;
}

glm::dvec3 vec3FromJson(const nlohmann::json& j, const std::string& what) {
  if (!j.is_array() || j.size() != 3) throw DataError(what + " must be an array of 3 numbers");
  return {finiteNumber(j[0], what), finiteNumber(j[1], what), finiteNumber(j[2], what)};
}

} // namespace

void to_json(nlohmann::json& j, const GridGeometry& g) {
  nlohmann::json t = nlohmann::json::array();
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 4; ++r) t.push_back(g.transform[c][r]); // column-major, as GLM stores it
  j = {{"dims", {g.dims[0], g.dims[1], g.dims[2]}},
       {"spacing", vecToJson(g.spacing, 3)},
       {"origin", vecToJson(g.origin, 3)},
       {"transform", t}};
}

void from_json(const nlohmann::json& j, GridGeometry& g) {
  const auto& dims = member(j, "dims", "grid");
  if (!dims.is_array() || dims.size() != 3) throw DataError("grid dims must be an array of 3 integers");
  for (int a = 0; a < 3; ++a) {
    if (!dims[a].is_number_integer() || dims[a].get<std::int64_t>() < 1)
      throw DataError("grid dims must be positive integers");
    g.dims[a] = dims[a].get<std::int64_t>();
  }
  g.spacing = vec3FromJson(member(j, "spacing", "grid"), "grid spacing");
  for (int a = 0; a < 3; ++a)
    if (!(g.spacing[a] > 0.0)) throw DataError("grid spacing must be positive");
  g.origin = vec3FromJson(member(j, "origin", "grid"), "grid origin");
  g.transform = glm::dmat4(1.0);
  if (j.contains("transform")) {
    const auto& t = j.at("transform");
    if (!t.is_array() || t.size() != 16) throw DataError("grid transform must be 16 numbers (column-major)");
    for (int c = 0; c < 4; ++c)
      for (int r = 0; r < 4; ++r) g.transform[c][r] = finiteNumber(t[c * 4 + r], "grid transform");
  }
}

void to_json(nlohmann::json& j, const FieldInfo& f) {
  j = {{"name", f.name}, {"type", std::string(scalarTypeName(f.type))}, {"value_range", {f.valueMin, f.valueMax}}};
  if (f.missingValue) j["missing_value"] = *f.missingValue;
  if (!f.units.empty()) j["units"] = f.units;
}

void from_json(const nlohmann::json& j, FieldInfo& f) {
  const auto& name = member(j, "name", "field");
  if (!name.is_string() || name.get<std::string>().empty()) throw DataError("field name must be a non-empty string");
  f.name = name.get<std::string>();
  const auto& type = member(j, "type", "field");
  if (!type.is_string()) throw DataError("field type must be a string");
  f.type = parseScalarTypeName(type.get<std::string>());
  const auto& range = member(j, "value_range", "field");
  if (!range.is_array() || range.size() != 2) throw DataError("field value_range must be [min, max]");
  f.valueMin = finiteNumber(range[0], "field value_range");
  f.valueMax = finiteNumber(range[1], "field value_range");
  f.missingValue.reset();
  if (j.contains("missing_value")) f.missingValue = finiteNumber(j.at("missing_value"), "field missing_value");
  f.units = j.contains("units") && j.at("units").is_string() ? j.at("units").get<std::string>() : "";
}

void to_json(nlohmann::json& j, const MeshInfo& m) {
  j = {{"name", m.name}, {"colour", vecToJson(m.colour, 3)}, {"opacity", m.opacity}};
}

void from_json(const nlohmann::json& j, MeshInfo& m) {
  const auto& name = member(j, "name", "mesh");
  if (!name.is_string() || name.get<std::string>().empty()) throw DataError("mesh name must be a non-empty string");
  m.name = name.get<std::string>();
  m.colour = glm::vec3(vec3FromJson(member(j, "colour", "mesh"), "mesh colour"));
  m.opacity = static_cast<float>(finiteNumber(member(j, "opacity", "mesh"), "mesh opacity"));
  if (m.opacity < 0.0f || m.opacity > 1.0f) throw DataError("mesh opacity must be in [0, 1]");
}

void to_json(nlohmann::json& j, const DatasetInfo& d) {
  j = {{"format", "apbr-dataset"}, {"version", 1},          {"name", d.name},
       {"description", d.description}, {"grid", d.grid},     {"fields", d.fields},
       {"time_values", d.timeValues}, {"brick_size", d.brickSize}, {"meshes", d.meshes}};
}

void from_json(const nlohmann::json& j, DatasetInfo& d) {
  if (!j.is_object()) throw DataError("dataset metadata is not a JSON object");
  if (j.value("format", "") != "apbr-dataset") throw DataError("dataset metadata: 'format' is not 'apbr-dataset'");
  if (!j.contains("version") || !j.at("version").is_number_integer() || j.at("version").get<int>() != 1)
    throw DataError("dataset metadata: unsupported version (this build reads version 1)");
  d.name = j.value("name", "");
  d.description = j.value("description", "");
  d.grid = member(j, "grid", "dataset").get<GridGeometry>();
  const auto& fields = member(j, "fields", "dataset");
  if (!fields.is_array() || fields.empty()) throw DataError("dataset has no fields");
  d.fields = fields.get<std::vector<FieldInfo>>();
  const auto& times = member(j, "time_values", "dataset");
  if (!times.is_array() || times.empty()) throw DataError("dataset has no time steps");
  d.timeValues.clear();
  for (const auto& t : times) d.timeValues.push_back(finiteNumber(t, "time value"));
  const auto& brick = member(j, "brick_size", "dataset");
  if (!brick.is_number_integer() || brick.get<std::int64_t>() < 1 || brick.get<std::int64_t>() > 256)
    throw DataError("dataset brick_size must be an integer in [1, 256] (larger bricks would let a store force huge allocations per read)");
  d.brickSize = brick.get<std::int64_t>();
  d.meshes = j.contains("meshes") ? j.at("meshes").get<std::vector<MeshInfo>>() : std::vector<MeshInfo>{};
}

} // namespace apbr::renderer
