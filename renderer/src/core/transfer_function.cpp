#include "apbr/renderer/transfer_function.hpp"

#include "apbr/renderer/errors.hpp"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cmath>
#include <string>

namespace apbr::renderer {

namespace {

std::string number(double v) {
  nlohmann::json j = v; // shortest round-trip spelling, unlike std::to_string's fixed 6 digits
  return j.dump();
}

bool inUnit(double v) { return v >= 0.0 && v <= 1.0; } // false for NaN

template <typename Point> void checkSorted(const std::vector<Point>& points, const char* list) {
  if (points.empty()) throw RequestError(std::string("transfer function: no ") + list + " points");
  if (points.size() > TransferFunction::kMaxPoints)
    throw RequestError(std::string("transfer function: ") + std::to_string(points.size()) + " " + list +
                       " points (at most " + std::to_string(TransferFunction::kMaxPoints) + ")");
  for (std::size_t i = 0; i < points.size(); ++i) {
    if (!std::isfinite(points[i].value))
      throw RequestError(std::string("transfer function: ") + list + " point " + std::to_string(i) +
                         " has a non-finite value");
    if (i > 0 && points[i].value < points[i - 1].value)
      throw RequestError(std::string("transfer function: ") + list + " points are not sorted by value (point " +
                         std::to_string(i) + " at " + number(points[i].value) + " follows " +
                         number(points[i - 1].value) + ")");
  }
}

/// Index i such that points[i].value <= v < points[i + 1].value, or -1 below the first point, or
/// size - 1 at or above the last. upper_bound makes a step (equal values) right-continuous.
template <typename Point> std::ptrdiff_t segmentOf(const std::vector<Point>& points, double v) {
  auto it = std::upper_bound(points.begin(), points.end(), v,
                             [](double x, const Point& p) { return x < p.value; });
  return (it - points.begin()) - 1;
}

} // namespace

TransferFunction::TransferFunction(std::vector<ColourPoint> colour, std::vector<OpacityPoint> opacity, double dtRef)
    : colour_(std::move(colour)), opacity_(std::move(opacity)), dtRef_(dtRef) {
  checkSorted(colour_, "colour");
  checkSorted(opacity_, "opacity");
  for (std::size_t i = 0; i < colour_.size(); ++i)
    for (int c = 0; c < 3; ++c)
      if (!inUnit(colour_[i].colour[c]))
        throw RequestError("transfer function: colour point " + std::to_string(i) + " has component " +
                           number(colour_[i].colour[c]) + " outside [0, 1]");
  for (std::size_t i = 0; i < opacity_.size(); ++i)
    if (!inUnit(opacity_[i].alpha))
      throw RequestError("transfer function: opacity point " + std::to_string(i) + " has alpha " +
                         number(opacity_[i].alpha) + " outside [0, 1]");
  if (!(std::isfinite(dtRef_) && dtRef_ > 0.0))
    throw RequestError("transfer function: dt_ref must be positive and finite (got " + number(dtRef_) + ")");
}

glm::dvec3 TransferFunction::colour(double value) const {
  if (std::isnan(value)) return colour_.front().colour;
  const std::ptrdiff_t i = segmentOf(colour_, value);
  if (i < 0) return colour_.front().colour;
  if (i + 1 >= static_cast<std::ptrdiff_t>(colour_.size())) return colour_.back().colour;
  const ColourPoint& p0 = colour_[static_cast<std::size_t>(i)];
  const ColourPoint& p1 = colour_[static_cast<std::size_t>(i) + 1];
  const double t = (value - p0.value) / (p1.value - p0.value); // p1.value > p0.value here
  return glm::clamp(p0.colour + t * (p1.colour - p0.colour), 0.0, 1.0);
}

double TransferFunction::alpha(double value) const {
  if (std::isnan(value)) return 0.0;
  const std::ptrdiff_t i = segmentOf(opacity_, value);
  if (i < 0) return opacity_.front().alpha;
  if (i + 1 >= static_cast<std::ptrdiff_t>(opacity_.size())) return opacity_.back().alpha;
  const OpacityPoint& p0 = opacity_[static_cast<std::size_t>(i)];
  const OpacityPoint& p1 = opacity_[static_cast<std::size_t>(i) + 1];
  const double t = (value - p0.value) / (p1.value - p0.value);
  // Written as p0 + t * (p1 - p0) so that two zero end points give exactly 0 (the empty-space
  // test relies on it); the clamp removes a last-bit overshoot.
  return std::clamp(p0.alpha + t * (p1.alpha - p0.alpha), 0.0, 1.0);
}

double TransferFunction::correctOpacity(double alpha, double ratio) {
  APBR_CHECK(ratio >= 0.0, "opacity correction needs a non-negative step ratio");
  if (alpha <= 0.0 || ratio == 0.0) return 0.0;
  if (alpha >= 1.0) return 1.0;
  // 1 - (1 - a)^r = 1 - exp(r ln(1 - a)); log1p and expm1 keep the digits that the direct form
  // loses for small a or small r (Goldberg 1991, "What every computer scientist should know").
  return std::clamp(-std::expm1(std::log1p(-alpha) * ratio), 0.0, 1.0);
}

double TransferFunction::extinctionOf(double alpha, double dtRef) {
  if (!(alpha > 0.0)) return 0.0;
  return -std::log1p(-std::min(alpha, kMaxAlpha)) / dtRef;
}

double TransferFunction::correctedAlpha(double value, double dt) const {
  return correctOpacity(alpha(value), dt / dtRef_);
}

double TransferFunction::extinction(double value) const { return extinctionOf(alpha(value), dtRef_); }

double TransferFunction::maxAlpha(double lo, double hi) const {
  if (std::isnan(lo) || std::isnan(hi)) return 0.0;
  if (lo > hi) std::swap(lo, hi);
  // A piecewise-linear function takes its maximum over an interval at an end or at a control
  // point inside; every point inside counts with its own alpha, so both sides of a step count.
  double m = std::max(alpha(lo), alpha(hi));
  for (const OpacityPoint& p : opacity_)
    if (p.value >= lo && p.value <= hi) m = std::max(m, p.alpha);
  return m;
}

double TransferFunction::valueLow() const { return std::min(colour_.front().value, opacity_.front().value); }
double TransferFunction::valueHigh() const { return std::max(colour_.back().value, opacity_.back().value); }

namespace {

double jsonNumber(const nlohmann::json& j, const std::string& what) {
  if (!j.is_number()) throw RequestError("transfer function: " + what + " is not a number");
  return j.get<double>();
}

const nlohmann::json& pointList(const nlohmann::json& j, const char* key) {
  if (!j.contains(key)) throw RequestError(std::string("transfer function: missing '") + key + "'");
  const nlohmann::json& list = j.at(key);
  if (!list.is_array()) throw RequestError(std::string("transfer function: '") + key + "' must be an array");
  if (list.size() > TransferFunction::kMaxPoints)
    throw RequestError(std::string("transfer function: '") + key + "' has " + std::to_string(list.size()) +
                       " points (at most " + std::to_string(TransferFunction::kMaxPoints) + ")");
  return list;
}

} // namespace

TransferFunction transferFunctionFromJson(const nlohmann::json& j, double valueMin, double valueMax,
                                          double defaultDtRef) {
  if (!j.is_object()) throw RequestError("transfer function: expected a JSON object");
  for (const auto& [key, value] : j.items()) {
    (void)value;
    if (key == "color") throw RequestError("transfer function: unknown key 'color' (the key is spelled 'colour')");
    if (key != "dt_ref" && key != "domain" && key != "colour" && key != "opacity")
      throw RequestError("transfer function: unknown key '" + key +
                         "' (known: dt_ref, domain, colour, opacity)");
  }
  bool normalized = false;
  if (j.contains("domain")) {
    const auto& d = j.at("domain");
    if (!d.is_string() || (d != "data" && d != "normalized"))
      throw RequestError("transfer function: 'domain' must be \"data\" or \"normalized\"");
    normalized = d == "normalized";
  }
  if (normalized && !(std::isfinite(valueMin) && std::isfinite(valueMax) && valueMin <= valueMax))
    throw RequestError("transfer function: a normalized domain needs a finite field range (got [" +
                       number(valueMin) + ", " + number(valueMax) + "])");
  double dtRef = defaultDtRef;
  if (j.contains("dt_ref")) dtRef = jsonNumber(j.at("dt_ref"), "'dt_ref'");

  auto mapValue = [&](const nlohmann::json& v, const std::string& what) {
    const double x = jsonNumber(v, what);
    if (!normalized) return x;
    if (!inUnit(x)) throw RequestError("transfer function: " + what + " " + number(x) + " is outside [0, 1] (normalized domain)");
    return valueMin + x * (valueMax - valueMin);
  };

  std::vector<ColourPoint> colour;
  const auto& colourList = pointList(j, "colour");
  for (std::size_t i = 0; i < colourList.size(); ++i) {
    const auto& p = colourList[i];
    const std::string what = "colour point " + std::to_string(i);
    if (!p.is_array() || p.size() != 4) throw RequestError("transfer function: " + what + " must be [value, r, g, b]");
    colour.push_back({mapValue(p[0], what + " value"),
                      {jsonNumber(p[1], what), jsonNumber(p[2], what), jsonNumber(p[3], what)}});
  }
  std::vector<OpacityPoint> opacity;
  const auto& opacityList = pointList(j, "opacity");
  for (std::size_t i = 0; i < opacityList.size(); ++i) {
    const auto& p = opacityList[i];
    const std::string what = "opacity point " + std::to_string(i);
    if (!p.is_array() || p.size() != 2) throw RequestError("transfer function: " + what + " must be [value, alpha]");
    opacity.push_back({mapValue(p[0], what + " value"), jsonNumber(p[1], what)});
  }
  return TransferFunction(std::move(colour), std::move(opacity), dtRef);
}

nlohmann::json transferFunctionToJson(const TransferFunction& tf) {
  nlohmann::json colour = nlohmann::json::array();
  for (const ColourPoint& p : tf.colourPoints()) colour.push_back({p.value, p.colour.r, p.colour.g, p.colour.b});
  nlohmann::json opacity = nlohmann::json::array();
  for (const OpacityPoint& p : tf.opacityPoints()) opacity.push_back({p.value, p.alpha});
  return {{"dt_ref", tf.dtRef()}, {"domain", "data"}, {"colour", colour}, {"opacity", opacity}};
}

TransferFunction defaultTransferFunction(double valueMin, double valueMax, double dtRef) {
  if (!(std::isfinite(valueMin) && std::isfinite(valueMax)))
    throw RequestError("default transfer function: the field range must be finite");
  if (!(valueMax > valueMin)) valueMax = valueMin + 1.0;
  const double mid = valueMin + 0.5 * (valueMax - valueMin);
  // Moreland's cool-to-warm diverging map end points and mid grey ("Diverging Color Maps for
  // Scientific Visualization", 2009): readable on black and on white.
  return TransferFunction({{valueMin, {0.230, 0.299, 0.754}}, {mid, {0.865, 0.865, 0.865}}, {valueMax, {0.706, 0.016, 0.150}}},
                          {{valueMin, 0.0}, {valueMax, 0.5}}, dtRef);
}

} // namespace apbr::renderer
