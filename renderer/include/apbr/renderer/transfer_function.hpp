#pragma once
// Transfer functions: piecewise-linear colour and opacity over a field's scalar range.
#include <glm/glm.hpp>
#include <nlohmann/json_fwd.hpp>

#include <string>
#include <vector>

namespace apbr::renderer {

struct ColourPoint {
  double value = 0.0;
  glm::dvec3 colour{1.0};
};

struct OpacityPoint {
  double value = 0.0;
  double alpha = 0.0; // opacity over the reference step dtRef, in [0, 1]
};

/// Opacity is defined for a reference step `dtRef` (world units); other steps are corrected as
/// a = 1 - (1 - a_tf)^(dt / dtRef). Alpha = 1 is valid: the corrected alpha is then exactly 1,
/// and the extinction -ln(1 - a) / dtRef is bounded by taking alpha at most kMaxAlpha, so it is
/// at most -ln(1 - kMaxAlpha) / dtRef (about 13.8 / dtRef). Nothing returned is NaN or infinite.
/// Values outside the control points take the nearest end point's colour and opacity; NaN input
/// (a missing voxel) has alpha 0.
class TransferFunction {
public:
  static constexpr double kMaxAlpha = 1.0 - 1e-6;

  TransferFunction() = default;
  /// Throws RequestError if the points are empty, unsorted, non-finite, or out of [0, 1], or if
  /// dtRef is not positive and finite.
  TransferFunction(std::vector<ColourPoint> colour, std::vector<OpacityPoint> opacity, double dtRef);

  glm::dvec3 colour(double value) const;
  double alpha(double value) const;                    // a_tf, in [0, 1]
  double correctedAlpha(double value, double dt) const; // in [0, 1]
  double extinction(double value) const;               // sigma, finite, >= 0
  /// Largest a_tf over the value interval [lo, hi] (exact for piecewise-linear opacity): zero
  /// means a brick with that range is empty under this TF.
  double maxAlpha(double lo, double hi) const;
  double dtRef() const { return dtRef_; }
  const std::vector<ColourPoint>& colourPoints() const { return colour_; }
  const std::vector<OpacityPoint>& opacityPoints() const { return opacity_; }

private:
  std::vector<ColourPoint> colour_{{0.0, glm::dvec3(1.0)}};
  std::vector<OpacityPoint> opacity_{{0.0, 0.0}};
  double dtRef_ = 1.0;
};

/// JSON form: {"dt_ref": 1.0, "domain": "data" | "normalized", "colour": [[v, r, g, b], ...],
/// "opacity": [[v, a], ...]}. With "normalized" (the presets), v in [0, 1] maps onto
/// [valueMin, valueMax]; without "dt_ref", dtRef = `defaultDtRef` (the grid's smallest spacing).
/// Unknown keys are an error. Throws RequestError naming the problem.
TransferFunction transferFunctionFromJson(const nlohmann::json& j, double valueMin, double valueMax,
                                          double defaultDtRef);
nlohmann::json transferFunctionToJson(const TransferFunction& tf); // always "domain": "data"
/// A sensible default for a field: a ramp over its value range, transparent at the low end.
TransferFunction defaultTransferFunction(double valueMin, double valueMax, double dtRef);

} // namespace apbr::renderer
