#include "apbr/renderer/presets.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

using namespace apbr::renderer;

TEST(TransferFunctionPresets, EveryPresetParsesAsANormalizedTransferFunction) {
  const auto names = transferFunctionPresetNames();
  ASSERT_GE(names.size(), 5u);
  for (const auto& name : names) {
    const auto text = transferFunctionPresetJson(name);
    ASSERT_TRUE(text.has_value()) << name;
    const auto j = nlohmann::json::parse(*text);
    EXPECT_EQ(j.at("domain"), "normalized") << name;
    const auto tf = transferFunctionFromJson(j, 10.0, 20.0, 0.5);
    // Normalized points land on the field's value range.
    EXPECT_DOUBLE_EQ(tf.opacityPoints().front().value, 10.0 + 10.0 * j["opacity"][0][0].get<double>()) << name;
    EXPECT_DOUBLE_EQ(tf.dtRef(), 0.5) << name;
  }
}

TEST(TransferFunctionPresets, UnknownNameIsAbsent) { EXPECT_FALSE(transferFunctionPresetJson("no-such").has_value()); }
