// The render_workers key (server/README.md): read from the JSON, checked against its range.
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

} // namespace
} // namespace apbr::server::test
