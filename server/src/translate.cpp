#include "apbr/server/translate.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/presets.hpp"

#include <nlohmann/json.hpp>

#include <variant>

namespace apbr::server {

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
  camera.fovYDegrees = c.fovYDegrees;
  camera.orthoHeight = c.orthoHeight;
  camera.nearPlane = c.nearPlane;
  camera.farPlane = c.farPlane;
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
  camera.fovYDegrees = c.fovYDegrees;
  camera.orthoHeight = c.orthoHeight;
  camera.nearPlane = c.nearPlane;
  camera.farPlane = c.farPlane;
  return camera;
}

} // namespace apbr::server
