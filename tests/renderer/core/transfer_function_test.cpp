// Transfer-function maths (DESIGN.md 2): opacity correction, extinction, piecewise-linear
// evaluation and the exact interval maximum used for empty-space skipping; JSON validation.
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <cmath>
#include <limits>
#include <string>

namespace apbr::renderer {
namespace {

TransferFunction ramp(double dtRef = 0.5) {
  return TransferFunction({{0.0, {0.0, 0.0, 1.0}}, {10.0, {1.0, 0.0, 0.0}}}, {{0.0, 0.0}, {10.0, 0.8}}, dtRef);
}

void expectRequestError(const nlohmann::json& j, const std::string& fragment) {
  try {
    transferFunctionFromJson(j, 0.0, 100.0, 1.0);
    ADD_FAILURE() << "accepted " << j.dump();
  } catch (const RequestError& e) {
    EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << "message: " << e.what();
  }
}

TEST(TransferFunction, CorrectedAlphaAtReferenceStepIsAlpha) {
  const TransferFunction tf = ramp(0.5);
  for (double v : {0.5, 2.0, 5.0, 9.9})
    EXPECT_NEAR(tf.correctedAlpha(v, 0.5), tf.alpha(v), 1e-15) << v;
}

TEST(TransferFunction, TwoHalfStepsComposeToOneFullStep) {
  const TransferFunction tf = ramp(0.5);
  for (double v : {0.01, 3.0, 7.5, 10.0}) {
    const double full = tf.correctedAlpha(v, 0.8);
    const double half = tf.correctedAlpha(v, 0.4);
    EXPECT_NEAR(1.0 - (1.0 - half) * (1.0 - half), full, 1e-15) << v;
  }
}

TEST(TransferFunction, CorrectionKeepsPrecisionForTinyAlpha) {
  // 1 - (1 - a)^r ~ r a for small a; the naive pow form loses all digits at a = 1e-17.
  EXPECT_NEAR(TransferFunction::correctOpacity(1e-12, 0.25) / 2.5e-13, 1.0, 1e-9);
  EXPECT_GT(TransferFunction::correctOpacity(1e-17, 0.5), 0.0);
}

TEST(TransferFunction, ZeroAlphaAndZeroStepGiveExactlyZero) {
  EXPECT_EQ(TransferFunction::correctOpacity(0.0, 3.0), 0.0);
  EXPECT_EQ(TransferFunction::correctOpacity(0.7, 0.0), 0.0);
  EXPECT_EQ(ramp().correctedAlpha(0.0, 1.0), 0.0);
  EXPECT_FALSE(std::signbit(ramp().correctedAlpha(0.0, 1.0)));
}

TEST(TransferFunction, UnitAlphaGivesExactlyOneForAnyStep) {
  const TransferFunction tf({{0.0, glm::dvec3(1.0)}}, {{0.0, 1.0}}, 1.0);
  for (double dt : {1e-9, 0.1, 1.0, 50.0}) EXPECT_EQ(tf.correctedAlpha(3.0, dt), 1.0) << dt;
}

TEST(TransferFunction, ExtinctionIsFiniteAndBoundedAtUnitAlpha) {
  const TransferFunction tf({{0.0, glm::dvec3(1.0)}}, {{0.0, 1.0}}, 0.25);
  const double sigma = tf.extinction(1.0);
  EXPECT_TRUE(std::isfinite(sigma));
  EXPECT_NEAR(sigma, -std::log1p(-TransferFunction::kMaxAlpha) / 0.25, 1e-9);
  EXPECT_NEAR(sigma * 0.25, 13.8155, 1e-3);
}

TEST(TransferFunction, ExtinctionMatchesDefinition) {
  const TransferFunction tf = ramp(0.5);
  EXPECT_NEAR(tf.extinction(5.0), -std::log(1.0 - 0.4) / 0.5, 1e-14);
  EXPECT_EQ(tf.extinction(0.0), 0.0);
}

TEST(TransferFunction, PiecewiseLinearWithClampedEnds) {
  const TransferFunction tf = ramp();
  EXPECT_DOUBLE_EQ(tf.alpha(2.5), 0.2);
  EXPECT_DOUBLE_EQ(tf.alpha(-5.0), 0.0);
  EXPECT_DOUBLE_EQ(tf.alpha(50.0), 0.8);
  EXPECT_DOUBLE_EQ(tf.alpha(std::numeric_limits<double>::infinity()), 0.8);
  const glm::dvec3 c = tf.colour(2.5);
  EXPECT_DOUBLE_EQ(c.r, 0.25);
  EXPECT_DOUBLE_EQ(c.b, 0.75);
  EXPECT_EQ(tf.colour(-1.0), glm::dvec3(0.0, 0.0, 1.0));
  EXPECT_EQ(tf.colour(11.0), glm::dvec3(1.0, 0.0, 0.0));
}

TEST(TransferFunction, NaNValueHasZeroAlphaAndFiniteColour) {
  const TransferFunction tf({{0.0, glm::dvec3(0.5)}}, {{0.0, 1.0}}, 1.0);
  const double nan = std::numeric_limits<double>::quiet_NaN();
  EXPECT_EQ(tf.alpha(nan), 0.0);
  EXPECT_EQ(tf.correctedAlpha(nan, 1.0), 0.0);
  EXPECT_EQ(tf.extinction(nan), 0.0);
  EXPECT_TRUE(std::isfinite(tf.colour(nan).r));
}

TEST(TransferFunction, StepIsRightContinuous) {
  const TransferFunction tf({{0.0, glm::dvec3(1.0)}}, {{0.0, 0.0}, {5.0, 0.0}, {5.0, 1.0}, {10.0, 1.0}}, 1.0);
  EXPECT_EQ(tf.alpha(4.999), 0.0);
  EXPECT_EQ(tf.alpha(5.0), 1.0);
  EXPECT_GT(tf.maxAlpha(4.0, 5.0), 0.0);
}

TEST(TransferFunction, MaxAlphaIsExactOnZigZag) {
  // Peaks 0.6 at 2 and 0.9 at 6, zeros at 0, 4, 8.
  const TransferFunction tf({{0.0, glm::dvec3(1.0)}},
                            {{0.0, 0.0}, {2.0, 0.6}, {4.0, 0.0}, {6.0, 0.9}, {8.0, 0.0}}, 1.0);
  EXPECT_DOUBLE_EQ(tf.maxAlpha(0.0, 8.0), 0.9);
  EXPECT_DOUBLE_EQ(tf.maxAlpha(1.0, 3.0), 0.6);          // peak inside
  EXPECT_DOUBLE_EQ(tf.maxAlpha(3.0, 5.0), 0.45);         // both ends, valley inside: 0.3 and 0.45
  EXPECT_DOUBLE_EQ(tf.maxAlpha(5.0, 3.0), 0.45);         // reversed interval
  EXPECT_DOUBLE_EQ(tf.maxAlpha(2.5, 2.5), tf.alpha(2.5)); // a point
  EXPECT_EQ(tf.maxAlpha(8.0, 100.0), 0.0);                // past the end: empty
  EXPECT_EQ(tf.maxAlpha(-100.0, 0.0), 0.0);
  EXPECT_DOUBLE_EQ(tf.maxAlpha(-std::numeric_limits<double>::infinity(), 1.0), 0.3);
  EXPECT_DOUBLE_EQ(tf.maxAlpha(7.0, std::numeric_limits<double>::infinity()), 0.45);
  EXPECT_EQ(tf.maxAlpha(std::numeric_limits<double>::quiet_NaN(), 3.0), 0.0);
}

TEST(TransferFunction, ConstructorRejectsBadPoints) {
  EXPECT_THROW(TransferFunction({}, {{0.0, 0.0}}, 1.0), RequestError);
  EXPECT_THROW(TransferFunction({{0.0, glm::dvec3(1.0)}}, {}, 1.0), RequestError);
  EXPECT_THROW(TransferFunction({{1.0, glm::dvec3(1.0)}, {0.0, glm::dvec3(1.0)}}, {{0.0, 0.0}}, 1.0), RequestError);
  EXPECT_THROW(TransferFunction({{0.0, glm::dvec3(1.5)}}, {{0.0, 0.0}}, 1.0), RequestError);
  EXPECT_THROW(TransferFunction({{0.0, glm::dvec3(1.0)}}, {{0.0, -0.1}}, 1.0), RequestError);
  EXPECT_THROW(TransferFunction({{std::nan(""), glm::dvec3(1.0)}}, {{0.0, 0.0}}, 1.0), RequestError);
  EXPECT_THROW(TransferFunction({{0.0, glm::dvec3(1.0)}}, {{0.0, 0.0}}, 0.0), RequestError);
  EXPECT_THROW(TransferFunction({{0.0, glm::dvec3(1.0)}}, {{0.0, 0.0}}, std::numeric_limits<double>::infinity()),
               RequestError);
}

TEST(TransferFunctionJson, NormalizedDomainMapsOntoFieldRange) {
  const nlohmann::json j = {{"domain", "normalized"},
                            {"colour", {{0.0, 0, 0, 0}, {1.0, 1, 1, 1}}},
                            {"opacity", {{0.0, 0.0}, {0.5, 1.0}}}};
  const TransferFunction tf = transferFunctionFromJson(j, 100.0, 300.0, 0.25);
  EXPECT_EQ(tf.dtRef(), 0.25);
  EXPECT_EQ(tf.opacityPoints()[1].value, 200.0);
  EXPECT_DOUBLE_EQ(tf.alpha(150.0), 0.5);
  EXPECT_DOUBLE_EQ(tf.colour(250.0).g, 0.75);
}

TEST(TransferFunctionJson, RoundTripsExactly) {
  const TransferFunction tf({{0.1, {0.1, 0.2, 0.3}}, {7.25, {0.9, 0.8, 1.0 / 3.0}}}, {{-2.0, 0.0}, {3.0, 0.123456789}}, 0.7);
  const TransferFunction back = transferFunctionFromJson(nlohmann::json::parse(transferFunctionToJson(tf).dump()), 0, 1, 9);
  ASSERT_EQ(back.colourPoints().size(), 2u);
  EXPECT_EQ(back.colourPoints()[1].colour.b, 1.0 / 3.0);
  EXPECT_EQ(back.opacityPoints()[1].alpha, 0.123456789);
  EXPECT_EQ(back.dtRef(), 0.7);
}

TEST(TransferFunctionJson, RejectsBadDocumentsNamingTheProblem) {
  const nlohmann::json colour = {{0.0, 1, 1, 1}};
  const nlohmann::json opacity = {{0.0, 0.5}};
  expectRequestError(nlohmann::json::array(), "JSON object");
  expectRequestError({{"opacity", opacity}}, "missing 'colour'");
  expectRequestError({{"colour", colour}}, "missing 'opacity'");
  expectRequestError({{"color", colour}, {"opacity", opacity}}, "spelled 'colour'");
  expectRequestError({{"colour", colour}, {"opacity", opacity}, {"gamma", 2}}, "unknown key 'gamma'");
  expectRequestError({{"colour", colour}, {"opacity", opacity}, {"domain", "log"}}, "domain");
  expectRequestError({{"colour", {{0.0, 1, 1}}}, {"opacity", opacity}}, "[value, r, g, b]");
  expectRequestError({{"colour", colour}, {"opacity", {{0.0, "x"}}}}, "not a number");
  expectRequestError({{"colour", colour}, {"opacity", {{0.0, 2.0}}}}, "outside [0, 1]");
  expectRequestError({{"colour", colour}, {"opacity", {{1.0, 0.0}, {0.0, 0.0}}}}, "not sorted");
  expectRequestError({{"colour", colour}, {"opacity", opacity}, {"dt_ref", -1}}, "dt_ref");
  expectRequestError({{"colour", colour}, {"opacity", {{1.5, 0.0}}}, {"domain", "normalized"}}, "normalized");
}

TEST(TransferFunctionJson, TooManyPointsRejected) {
  nlohmann::json points = nlohmann::json::array();
  for (std::size_t i = 0; i <= TransferFunction::kMaxPoints; ++i) points.push_back({static_cast<double>(i), 0.0});
  expectRequestError({{"colour", {{0.0, 1, 1, 1}}}, {"opacity", points}}, "at most");
}

TEST(TransferFunction, DefaultIsTransparentAtLowEndAndOpaqueAbove) {
  const TransferFunction tf = defaultTransferFunction(10.0, 20.0, 0.5);
  EXPECT_EQ(tf.alpha(10.0), 0.0);
  EXPECT_GT(tf.alpha(20.0), 0.0);
  EXPECT_EQ(tf.dtRef(), 0.5);
  const TransferFunction flat = defaultTransferFunction(3.0, 3.0, 1.0); // constant field
  EXPECT_GT(flat.alpha(3.5), 0.0);
}

} // namespace
} // namespace apbr::renderer
