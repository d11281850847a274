#pragma once
// Transfer functions: piecewise-linear colour and opacity over a field's scalar range.
#include <glm/glm.hpp>
#include <nlohmann/json_fwd.hpp>

#include <cstddef>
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
/// (a missing voxel) has alpha 0 (and the first colour point's colour).
///
/// Control points are sorted by value, non-decreasing: two points at the same value make a step,
/// and the function is right-continuous there (the value itself takes the later point).
class TransferFunction {
public:
  static constexpr double kMaxAlpha = 1.0 - 1e-6;
  /// Most control points per list: a TF comes from clients, so its size has a bound.
  static constexpr std::size_t kMaxPoints = 4096;

  TransferFunction() = default;
  /// Throws RequestError if the points are empty, unsorted, non-finite, or out of [0, 1], or if
  /// dtRef is not positive and finite (or a list has more than kMaxPoints points).
  TransferFunction(std::vector<ColourPoint> colour, std::vector<OpacityPoint> opacity, double dtRef);

  glm::dvec3 colour(double value) const;
  double alpha(double value) const;                    // a_tf, in [0, 1]
  /// alpha(value) corrected to a step dt >= 0 (world units); dt = 0 gives 0. In [0, 1].
  double correctedAlpha(double value, double dt) const;
  double extinction(double value) const;               // sigma, finite, >= 0
  /// Largest a_tf over the value interval [lo, hi] (exact for piecewise-linear opacity; at a step
  /// both sides count, so it never underestimates): zero means a brick with that range is empty
  /// under this TF. Infinite ends are allowed; a NaN end (an all-missing brick) gives 0.
  double maxAlpha(double lo, double hi) const;
  double dtRef() const { return dtRef_; }
  /// Smallest and largest control-point value over both lists: outside it the TF is constant.
  double valueLow() const;
  double valueHigh() const;
  const std::vector<ColourPoint>& colourPoints() const { return colour_; }
  const std::vector<OpacityPoint>& opacityPoints() const { return opacity_; }

  /// The opacity correction 1 - (1 - alpha)^ratio for ratio = dt / dtRef >= 0, computed as
  /// -expm1(log1p(-alpha) * ratio) so that small alphas and small ratios keep their precision.
  /// alpha = 1 gives exactly 1 (for ratio > 0), alpha = 0 or ratio = 0 gives exactly 0.
  static double correctOpacity(double alpha, double ratio);
  /// sigma = -ln(1 - min(alpha, kMaxAlpha)) / dtRef: finite for alpha = 1.
  static double extinctionOf(double alpha, double dtRef);

private:
  std::vector<ColourPoint> colour_{{0.0, glm::dvec3(1.0)}};
  std::vector<OpacityPoint> opacity_{{0.0, 0.0}};
  double dtRef_ = 1.0;
};

/// JSON form: {"dt_ref": 1.0, "domain": "data" | "normalized", "colour": [[v, r, g, b], ...],
/// "opacity": [[v, a], ...]}. With "normalized" (the presets), v in [0, 1] maps onto
/// [valueMin, valueMax]; without "dt_ref", dtRef = `defaultDtRef` (the grid's smallest spacing).
/// "domain" defaults to "data"; "colour" and "opacity" are required. Only the British spelling
/// "colour" is accepted (a "color" key is reported as such). Unknown keys are an error. Throws
/// RequestError naming the problem.
TransferFunction transferFunctionFromJson(const nlohmann::json& j, double valueMin, double valueMax,
                                          double defaultDtRef);
nlohmann::json transferFunctionToJson(const TransferFunction& tf); // always "domain": "data"
/// A sensible default for a field: a ramp over its value range, transparent at the low end
/// (cool-to-warm colours, opacity rising linearly from 0 to 0.5 per dtRef). A range with
/// valueMax <= valueMin is widened to [valueMin, valueMin + 1].
TransferFunction defaultTransferFunction(double valueMin, double valueMax, double dtRef);

} // namespace apbr::renderer
