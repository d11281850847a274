#include "wire_types.hpp"

#include <string>

namespace apbr::protocol::detail {

namespace {

/// MissingField for the first of `keys` that is absent (the all-fields forms in `opened`).
void requireAll(const Object& object, std::span<const std::string_view> keys) {
  for (const auto key : keys) (void)object.at(key);
}

/// MissingField unless one of `keys` is present (the partial updates `time` and `render`).
void requireOne(const Object& object, std::span<const std::string_view> keys) {
  std::string names;
  for (const auto key : keys) {
    if (object.has(key)) return;
    names += (names.empty() ? "" : ", ") + std::string(key);
  }
  throw ProtocolError(ErrorCode::MissingField, object.path() + ": needs at least one of " + names);
}

Json vec3Json(const Vec3& v, std::string_view what) {
  return Json::array({finiteNumber(v[0], what), finiteNumber(v[1], what), finiteNumber(v[2], what)});
}

} // namespace

RequestId readRequestId(const Value& value, std::int64_t maxStringLength) {
  if (value.json().is_string()) return value.string(1, maxStringLength);
  if (value.json().is_number()) return value.integer(-kMaxSafeInteger, kMaxSafeInteger);
  value.fail(ErrorCode::BadValue, "not an integer or a string");
}

Json writeRequestId(const RequestId& id) {
  if (!id) return Json(nullptr);
  if (const auto* number = std::get_if<std::int64_t>(&*id)) return Json(*number);
  return Json(std::get<std::string>(*id));
}

RequestId readReplyId(const Value& value) {
  if (value.isNull()) return std::nullopt;
  return readRequestId(value, Limits{}.maxStringLength);
}

Viewport readViewport(const Value& value) {
  const Object object = value.object();
  object.checkKeys({"width", "height"});
  return {object.at("width").integer(1, kMaxImageSide), object.at("height").integer(1, kMaxImageSide)};
}

Json writeViewport(const Viewport& viewport) {
  Json out = Json::object();
  out["width"] = viewport.width;
  out["height"] = viewport.height;
  return out;
}

Camera readCamera(const Object& object, std::span<const std::string_view> envelope, bool allRequired) {
  static constexpr std::array<std::string_view, 8> kKeys{"eye",       "target",       "up",   "projection",
                                                         "fov_y_deg", "ortho_height", "near", "far"};
  object.checkKeys(kKeys, envelope);
  if (allRequired) requireAll(object, kKeys);
  Camera camera;
  camera.eye = object.at("eye").vec3(kCoordinateRange);
  camera.target = object.at("target").vec3(kCoordinateRange);
  if (const auto up = object.find("up")) camera.up = up->vec3(kCoordinateRange);
  if (const auto projection = object.find("projection")) camera.projection = projection->enumeration(kProjections);
  if (const auto fov = object.find("fov_y_deg")) camera.fovYDegrees = fov->number({0.0, 180.0, true, true});
  if (const auto height = object.find("ortho_height")) camera.orthoHeight = height->number(kPositiveLength);
  if (const auto nearPlane = object.find("near")) camera.nearPlane = nearPlane->number(kPositiveLength);
  if (const auto farPlane = object.find("far")) camera.farPlane = farPlane->number(kPositiveLength);
  return camera;
}

void writeCamera(const Camera& camera, Json& out) {
  out["eye"] = vec3Json(camera.eye, "camera.eye");
  out["target"] = vec3Json(camera.target, "camera.target");
  out["up"] = vec3Json(camera.up, "camera.up");
  out["projection"] = nameOf(kProjections, camera.projection);
  out["fov_y_deg"] = finiteNumber(camera.fovYDegrees, "camera.fov_y_deg");
  out["ortho_height"] = finiteNumber(camera.orthoHeight, "camera.ortho_height");
  out["near"] = finiteNumber(camera.nearPlane, "camera.near");
  out["far"] = finiteNumber(camera.farPlane, "camera.far");
}

Time readTime(const Object& object, std::span<const std::string_view> envelope, bool allRequired) {
  static constexpr std::array<std::string_view, 4> kKeys{"step", "play", "rate", "loop"};
  object.checkKeys(kKeys, envelope);
  if (allRequired) requireAll(object, kKeys);
  else requireOne(object, kKeys);
  Time time;
  if (const auto step = object.find("step")) time.step = step->integer(0, kMaxSteps - 1);
  if (const auto play = object.find("play")) time.play = play->boolean();
  if (const auto rate = object.find("rate")) time.rate = rate->number({0.0, kMaxRate, true, false});
  if (const auto loop = object.find("loop")) time.loop = loop->boolean();
  return time;
}

void writeTime(const Time& time, Json& out) {
  if (time.step) out["step"] = *time.step;
  if (time.play) out["play"] = *time.play;
  if (time.rate) out["rate"] = finiteNumber(*time.rate, "time.rate");
  if (time.loop) out["loop"] = *time.loop;
}

Time asUpdate(const Playback& state) { return {state.step, state.play, state.rate, state.loop}; }

Playback readPlayback(const Object& object) {
  Playback state;
  apply(readTime(object, {}, true), state);
  return state;
}

TransferFunction readTransferFunction(const Object& object, std::span<const std::string_view> envelope,
                                      const Limits& limits) {
  if (object.has("color"))
    throw ProtocolError(ErrorCode::UnknownField, object.path() + ".color: unknown field (the key is spelled 'colour')");
  object.checkKeys({"field", "preset", "dt_ref", "domain", "colour", "opacity"}, envelope);
  TransferFunction tf;
  tf.field = object.at("field").string(1, limits.maxStringLength);
  if (const auto preset = object.find("preset")) {
    for (const auto key : {"dt_ref", "domain", "colour", "opacity"})
      if (object.has(key))
        throw ProtocolError(ErrorCode::BadValue, object.path() + "." + key + ": not allowed with 'preset'");
    tf.definition = TransferFunctionPreset{preset->string(1, limits.maxStringLength)};
    return tf;
  }
  if (!object.has("colour"))
    throw ProtocolError(ErrorCode::MissingField, object.path() + ".colour: required (or give 'preset')");
  TransferFunctionPoints points;
  if (const auto dtRef = object.find("dt_ref")) points.dtRef = dtRef->number(kPositiveLength);
  if (const auto domain = object.find("domain")) points.domain = domain->enumeration(kDomains);
  const NumberRange valueRange = points.domain == TransferFunctionDomain::Normalized ? kUnitRange : kAnyFinite;

  const Array colour = object.at("colour").array(1, limits.maxTransferFunctionPoints, "points");
  points.colour.reserve(colour.size());
  for (std::size_t i = 0; i < colour.size(); ++i) {
    const Array point = colour.at(i).tuple(4, "numbers [value, r, g, b]");
    points.colour.push_back({point.at(0).number(valueRange),
                             {point.at(1).number(kUnitRange), point.at(2).number(kUnitRange), point.at(3).number(kUnitRange)}});
  }
  const Array opacity = object.at("opacity").array(1, limits.maxTransferFunctionPoints, "points");
  points.opacity.reserve(opacity.size());
  for (std::size_t i = 0; i < opacity.size(); ++i) {
    const Array point = opacity.at(i).tuple(2, "numbers [value, alpha]");
    points.opacity.push_back({point.at(0).number(valueRange), point.at(1).number(kUnitRange)});
  }
  tf.definition = std::move(points);
  return tf;
}

void writeTransferFunction(const TransferFunction& tf, Json& out) {
  out["field"] = tf.field;
  if (const auto* preset = std::get_if<TransferFunctionPreset>(&tf.definition)) {
    out["preset"] = preset->name;
    return;
  }
  const auto& points = std::get<TransferFunctionPoints>(tf.definition);
  if (points.dtRef) out["dt_ref"] = finiteNumber(*points.dtRef, "transfer_function.dt_ref");
  out["domain"] = nameOf(kDomains, points.domain);
  Json colour = Json::array();
  for (const auto& p : points.colour)
    colour.push_back(Json::array({finiteNumber(p.value, "transfer_function.colour"),
                                  finiteNumber(p.colour[0], "transfer_function.colour"),
                                  finiteNumber(p.colour[1], "transfer_function.colour"),
                                  finiteNumber(p.colour[2], "transfer_function.colour")}));
  out["colour"] = std::move(colour);
  Json opacity = Json::array();
  for (const auto& p : points.opacity)
    opacity.push_back(Json::array({finiteNumber(p.value, "transfer_function.opacity"),
                                   finiteNumber(p.alpha, "transfer_function.opacity")}));
  out["opacity"] = std::move(opacity);
}

namespace {

TargetQuality readTargetQuality(const Value& value) {
  const Object object = value.object();
  object.checkKeys({"ensembles", "psnr_db"});
  const auto ensembles = object.find("ensembles");
  const auto psnr = object.find("psnr_db");
  if (ensembles && psnr)
    throw ProtocolError(ErrorCode::BadValue, object.path() + ": give either 'ensembles' or 'psnr_db', not both");
  if (ensembles) return EnsembleTarget{ensembles->integer(1, kMaxEnsembles)};
  if (psnr) return PsnrTarget{psnr->number({0.0, 100.0, true, false})};
  throw ProtocolError(ErrorCode::MissingField, object.path() + ": needs 'ensembles' or 'psnr_db'");
}

Json writeTargetQuality(const TargetQuality& target) {
  Json out = Json::object();
  if (const auto* ensembles = std::get_if<EnsembleTarget>(&target)) out["ensembles"] = ensembles->ensembles;
  else out["psnr_db"] = finiteNumber(std::get<PsnrTarget>(target).decibels, "render.target_quality.psnr_db");
  return out;
}

} // namespace

Render readRender(const Object& object, std::span<const std::string_view> envelope, bool allRequired) {
  static constexpr std::array<std::string_view, 9> kKeys{"mode", "lr", "ensembles", "estimator", "target_quality",
                                                         "codec", "jpeg_quality_moving", "jpeg_quality_still",
                                                         "resolution_scale_moving"};
  object.checkKeys(kKeys, envelope);
  if (allRequired) requireAll(object, kKeys);
  else requireOne(object, kKeys);
  Render render;
  if (const auto v = object.find("mode")) render.mode = v->enumeration(kRenderModes);
  if (const auto v = object.find("lr")) render.lr = v->integer(1, kMaxEnsembles);
  if (const auto v = object.find("ensembles")) render.ensembles = v->integer(1, kMaxEnsembles);
  if (const auto v = object.find("estimator")) render.estimator = v->enumeration(kEstimators);
  if (const auto v = object.find("target_quality")) render.targetQuality = readTargetQuality(*v);
  if (const auto v = object.find("codec")) render.codec = v->enumeration(kCodecs);
  if (const auto v = object.find("jpeg_quality_moving")) render.jpegQualityMoving = v->integer(1, 100);
  if (const auto v = object.find("jpeg_quality_still")) render.jpegQualityStill = v->integer(1, 100);
  if (const auto v = object.find("resolution_scale_moving")) render.resolutionScaleMoving = v->number({0.1, 1.0});
  return render;
}

void writeRender(const Render& render, Json& out) {
  if (render.mode) out["mode"] = nameOf(kRenderModes, *render.mode);
  if (render.lr) out["lr"] = *render.lr;
  if (render.ensembles) out["ensembles"] = *render.ensembles;
  if (render.estimator) out["estimator"] = nameOf(kEstimators, *render.estimator);
  if (render.targetQuality) out["target_quality"] = writeTargetQuality(*render.targetQuality);
  if (render.codec) out["codec"] = nameOf(kCodecs, *render.codec);
  if (render.jpegQualityMoving) out["jpeg_quality_moving"] = *render.jpegQualityMoving;
  if (render.jpegQualityStill) out["jpeg_quality_still"] = *render.jpegQualityStill;
  if (render.resolutionScaleMoving)
    out["resolution_scale_moving"] = finiteNumber(*render.resolutionScaleMoving, "render.resolution_scale_moving");
}

Render asUpdate(const RenderSettings& s) {
  return {s.mode, s.lr, s.ensembles, s.estimator, s.targetQuality, s.codec, s.jpegQualityMoving, s.jpegQualityStill,
          s.resolutionScaleMoving};
}

RenderSettings readRenderSettings(const Object& object) {
  RenderSettings settings;
  apply(readRender(object, {}, true), settings);
  return settings;
}

} // namespace apbr::protocol::detail
