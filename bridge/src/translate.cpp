#include "apbr/bridge/translate.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/presets.hpp"
#include "apbr/renderer/zarr_store.hpp" // levelGrid (inline: no store code is linked)

#include <array>
#include <nlohmann/json.hpp>
#include <variant>

namespace apbr::bridge {

namespace {

/// The camera fields the protocol and the renderer spell alike.
template <typename From, typename To> void copyLens(const From& from, To& to) {
  to.fovYDegrees = from.fovYDegrees;
  to.orthoHeight = from.orthoHeight;
  to.nearPlane = from.nearPlane;
  to.farPlane = from.farPlane;
}

} // namespace

protocol::TransferFunction toProtocol(const std::string& field, const renderer::TransferFunction& tf) {
  protocol::TransferFunctionPoints points;
  points.dtRef = tf.dtRef();
  points.domain = protocol::TransferFunctionDomain::Data;
  for (const auto& p : tf.colourPoints()) points.colour.push_back({p.value, {p.colour.r, p.colour.g, p.colour.b}});
  for (const auto& p : tf.opacityPoints()) points.opacity.push_back({p.value, p.alpha});
  return {field, points};
}

renderer::TransferFunction toRenderer(const protocol::TransferFunction& message, const renderer::FieldInfo& field,
                                      double defaultDtRef) {
  nlohmann::json j;
  if (const auto* preset = std::get_if<protocol::TransferFunctionPreset>(&message.definition)) {
    const auto text = renderer::transferFunctionPresetJson(preset->name);
    if (!text) throw renderer::RequestError("transfer_function.preset: no preset named '" + preset->name + "'");
    j = nlohmann::json::parse(*text);
  } else {
    const auto& points = std::get<protocol::TransferFunctionPoints>(message.definition);
    if (points.dtRef) j["dt_ref"] = *points.dtRef;
    j["domain"] = std::string(protocol::wireName(points.domain));
    j["colour"] = nlohmann::json::array();
    for (const auto& p : points.colour) j["colour"].push_back({p.value, p.colour[0], p.colour[1], p.colour[2]});
    j["opacity"] = nlohmann::json::array();
    for (const auto& p : points.opacity) j["opacity"].push_back({p.value, p.alpha});
  }
  return renderer::transferFunctionFromJson(j, field.valueMin, field.valueMax, defaultDtRef);
}

renderer::Camera toRenderer(const protocol::Camera& c) {
  renderer::Camera camera;
  camera.eye = {c.eye[0], c.eye[1], c.eye[2]};
  camera.target = {c.target[0], c.target[1], c.target[2]};
  camera.up = {c.up[0], c.up[1], c.up[2]};
  camera.projection = c.projection == protocol::Projection::Orthographic ? renderer::Projection::Orthographic
                                                                         : renderer::Projection::Perspective;
  copyLens(c, camera);
  camera.validate(); // RequestError -> bad_value (README 5.4)
  return camera;
}

protocol::Camera toProtocol(const renderer::Camera& c) {
  protocol::Camera camera;
  camera.eye = {c.eye.x, c.eye.y, c.eye.z};
  camera.target = {c.target.x, c.target.y, c.target.z};
  camera.up = {c.up.x, c.up.y, c.up.z};
  camera.projection = c.projection == renderer::Projection::Orthographic ? protocol::Projection::Orthographic
                                                                         : protocol::Projection::Perspective;
  copyLens(c, camera);
  return camera;
}

protocol::FieldType toProtocol(renderer::ScalarType type) {
  switch (type) {
  case renderer::ScalarType::UInt8:
    return protocol::FieldType::UInt8;
  case renderer::ScalarType::UInt16:
    return protocol::FieldType::UInt16;
  case renderer::ScalarType::Int16:
    return protocol::FieldType::Int16;
  case renderer::ScalarType::Float32:
    return protocol::FieldType::Float32;
  }
  return protocol::FieldType::Float32;
}

protocol::DatasetDescription describe(const std::string& name, const renderer::DatasetInfo& info, int levels) {
  protocol::DatasetDescription d;
  d.name = name;
  d.description = info.description;
  d.dims = {info.grid.dims[0], info.grid.dims[1], info.grid.dims[2]};
  d.spacing = {info.grid.spacing.x, info.grid.spacing.y, info.grid.spacing.z};
  glm::dvec3 lo, hi;
  info.grid.worldBounds(lo, hi);
  d.boundsMin = {lo.x, lo.y, lo.z};
  d.boundsMax = {hi.x, hi.y, hi.z};
  for (const auto& field : info.fields)
    d.fields.push_back(
        {field.name, toProtocol(field.type), std::array<double, 2>{field.valueMin, field.valueMax}, field.units});
  d.steps = info.stepCount();
  d.timeValues = info.timeValues;
  for (const auto& mesh : info.meshes)
    d.meshes.push_back({mesh.name, {mesh.colour.r, mesh.colour.g, mesh.colour.b}, mesh.opacity});
  for (int level = 0; level < levels; ++level) {
    const auto grid = renderer::levelGrid(info.grid, level);
    d.levels.push_back({{grid.dims[0], grid.dims[1], grid.dims[2]}, {grid.spacing.x, grid.spacing.y, grid.spacing.z}});
  }
  return d;
}

protocol::Histogram toProtocol(const std::string& field, std::int64_t step, const renderer::FieldHistogram& histogram) {
  protocol::Histogram message;
  message.field = field;
  message.step = step;
  message.bins = histogram.bins;
  message.range = histogram.range;
  return message;
}

} // namespace apbr::bridge
