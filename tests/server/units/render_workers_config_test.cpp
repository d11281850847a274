// The render_workers and cpu_turn keys (server/README.md): read from the JSON, checked against
// their range and type.
#include "apbr/server/config.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

namespace apbr::server::test {
namespace {

TEST(RenderWorkersConfig, TheKeyIsReadAndZeroMeansDerived) {
  ServerConfig config;
  EXPECT_EQ(config.renderWorkers, 0) << "the default derives the count";
  applyConfigJson(nlohmann::json{{"render_workers", 3}}, "/etc/apbr", config);
  EXPECT_EQ(config.renderWorkers, 3);
  EXPECT_NO_THROW(config.validate());
}

TEST(RenderWorkersConfig, ValuesOutOfRangeOrOfTheWrongTypeAreErrors) {
  for (const int workers : {-1, 65}) {
    ServerConfig config;
    config.renderWorkers = workers;
    EXPECT_THROW(config.validate(), ConfigError) << workers;
  }
  ServerConfig config;
  EXPECT_THROW(applyConfigJson(nlohmann::json{{"render_workers", "4"}}, "/etc/apbr", config), ConfigError);
}

TEST(CpuTurnConfig, OffByDefaultReadAsABooleanOnly) {
  ServerConfig config;
  EXPECT_FALSE(config.cpuTurn) << "frames share the pool at once by default";
  applyConfigJson(nlohmann::json{{"cpu_turn", true}}, "/etc/apbr", config);
  EXPECT_TRUE(config.cpuTurn);
  EXPECT_THROW(applyConfigJson(nlohmann::json{{"cpu_turn", 1}}, "/etc/apbr", config), ConfigError);
  EXPECT_TRUE(config.cpuTurn) << "a refused value leaves the setting as it was";
}

} // namespace
} // namespace apbr::server::test
