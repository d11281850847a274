// A TF JSON file as `apbr render --tf` and the presets read it: transferFunctionFromJson throws
// RequestError (or json's own type errors never escape it); an accepted TF gives finite colours,
// alpha in [0, 1], finite extinction, and its JSON form reads back to the same function.
#include "fuzz_support.hpp"

#include "apbr/renderer/errors.hpp"

#include "apbr/renderer/transfer_function.hpp"

#include <nlohmann/json.hpp>

#include <cmath>
#include <limits>

namespace {

void checkValues(const apbr::renderer::TransferFunction& tf, double value) {
  const auto colour = tf.colour(value);
  const double alpha = tf.alpha(value);
  if (!std::isfinite(colour.r) || !std::isfinite(colour.g) || !std::isfinite(colour.b))
    apbr::fuzz::fail("colour is not finite");
  if (!(alpha >= 0.0 && alpha <= 1.0)) apbr::fuzz::fail("alpha outside [0, 1]");
  const double corrected = tf.correctedAlpha(value, 0.5);
  if (!(corrected >= 0.0 && corrected <= 1.0)) apbr::fuzz::fail("corrected alpha outside [0, 1]");
  const double sigma = tf.extinction(value);
  if (!std::isfinite(sigma) || sigma < 0.0) apbr::fuzz::fail("extinction not finite and >= 0");
}

} // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  using namespace apbr::renderer;
  const auto text = apbr::fuzz::asText(data, size);
  const auto json = nlohmann::json::parse(text.begin(), text.end(), nullptr, /*allow_exceptions=*/false);
  if (json.is_discarded()) return 0;
  TransferFunction tf;
  try {
    tf = transferFunctionFromJson(json, -2.0, 3.0, 0.25);
  } catch (const RequestError&) {
    return 0;
  }
  const double lo = tf.valueLow();
  const double hi = tf.valueHigh();
  for (double value : {lo, hi, 0.5 * (lo + hi), lo - 1.0, hi + 1.0, std::numeric_limits<double>::quiet_NaN()})
    checkValues(tf, value);
  const double peak = tf.maxAlpha(lo, hi);
  if (!(peak >= 0.0 && peak <= 1.0)) apbr::fuzz::fail("maxAlpha outside [0, 1]");

  TransferFunction again;
  try {
    again = transferFunctionFromJson(transferFunctionToJson(tf), 0.0, 1.0, 1.0);
  } catch (const RequestError& e) {
    std::fprintf(stderr, "%s\n", e.what());
    apbr::fuzz::fail("an accepted TF's JSON form does not read back");
  }
  for (double value : {lo, hi, 0.5 * (lo + hi)})
    if (again.alpha(value) != tf.alpha(value) || again.colour(value) != tf.colour(value))
      apbr::fuzz::fail("an accepted TF does not round-trip through JSON");
  return 0;
}
