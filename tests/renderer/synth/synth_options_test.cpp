// Option checking of the synthetic scene: every bad option is a RequestError that names it.
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/synthetic_scene.hpp"
#include "synth_test_util.hpp"

#include <gtest/gtest.h>

#include <functional>
#include <limits>

using namespace apbr::renderer;

namespace {

struct BadOption {
  const char* option;
  std::function<void(SynthOptions&)> spoil;
};

const double kNaN = std::numeric_limits<double>::quiet_NaN();
const double kInf = std::numeric_limits<double>::infinity();

const std::vector<BadOption>& badOptions() {
  static const std::vector<BadOption> cases = {
      {"dims", [](SynthOptions& o) { o.dims = {7, 64, 64}; }},
      {"dims", [](SynthOptions& o) { o.dims = {256, 4097, 64}; }},
      {"dims", [](SynthOptions& o) { o.dims = {256, 64, 0}; }},
      {"steps", [](SynthOptions& o) { o.steps = 0; }},
      {"steps", [](SynthOptions& o) { o.steps = 1001; }},
      {"seed", [](SynthOptions& o) { o.seed = -1; }},
      {"threads", [](SynthOptions& o) { o.threads = -1; }},
      {"threads", [](SynthOptions& o) { o.threads = 1025; }},
      {"haematocrit", [](SynthOptions& o) { o.haematocrit = -0.01; }},
      {"haematocrit", [](SynthOptions& o) { o.haematocrit = 0.5; }},
      {"haematocrit", [](SynthOptions& o) { o.haematocrit = kNaN; }},
      {"flowSpeed", [](SynthOptions& o) { o.flowSpeed = -1.0; }},
      {"flowSpeed", [](SynthOptions& o) { o.flowSpeed = kInf; }},
      {"spacing", [](SynthOptions& o) { o.spacing = 0.0; }},
      {"spacing", [](SynthOptions& o) { o.spacing = kNaN; }},
      {"plateletsPerRedCell", [](SynthOptions& o) { o.plateletsPerRedCell = 1.5; }},
      {"deformability", [](SynthOptions& o) { o.deformability = -1.0; }},
      {"stepSeconds", [](SynthOptions& o) { o.stepSeconds = 0.0; }},
      {"brickSize", [](SynthOptions& o) { o.brickSize = 4; }},
      {"brickSize", [](SynthOptions& o) { o.brickSize = 1024; }},
      {"name", [](SynthOptions& o) { o.name.clear(); }},
  };
  return cases;
}

} // namespace

TEST(SynthOptions, DefaultsAndLimitsAreAccepted) {
  EXPECT_NO_THROW(validateSynthOptions(SynthOptions{}));
  SynthOptions low;
  low.dims = {8, 8, 8};
  low.steps = 1;
  low.seed = 0;
  low.haematocrit = 0.0;
  EXPECT_NO_THROW(validateSynthOptions(low));
  SynthOptions high;
  high.dims = {4096, 4096, 4096};
  high.steps = 1000;
  high.haematocrit = 0.45;
  EXPECT_NO_THROW(validateSynthOptions(high));
}

TEST(SynthOptions, EachBadOptionIsARequestErrorNamingIt) {
  for (const BadOption& bad : badOptions()) {
    SynthOptions options;
    bad.spoil(options);
    try {
      validateSynthOptions(options);
      ADD_FAILURE() << "accepted a bad '" << bad.option << "'";
    } catch (const RequestError& e) {
      EXPECT_NE(std::string(e.what()).find(std::string("'") + bad.option + "'"), std::string::npos)
          << "message does not name '" << bad.option << "': " << e.what();
    }
  }
}

TEST(SynthOptions, TheSceneConstructorValidates) {
  SynthOptions options;
  options.steps = 0;
  EXPECT_THROW(SyntheticScene{options}, RequestError);
}

TEST(SynthOptions, StepOutsideTheSceneIsRejected) {
  SynthOptions options;
  options.dims = {32, 32, 32};
  options.steps = 2;
  const SyntheticScene scene(options);
  EXPECT_THROW((void)scene.slabReader(SceneField::RedCells, 2), RequestError);
  EXPECT_THROW((void)scene.slabReader(SceneField::Platelets, -1), RequestError);
  EXPECT_THROW((void)scene.redCell(scene.redCellCount(), 0.0), RequestError);
}

TEST(SynthOptions, SmallestGridHasNoRoomForCellsAndIsEmpty) {
  // An 8-voxel cross-section is a 1.5 um vessel at the default spacing: narrower than a red cell
  // and than a platelet, so nothing is placed, and the fields are valid and zero.
  SynthOptions options;
  options.dims = {8, 8, 8};
  const SyntheticScene scene(options);
  EXPECT_EQ(scene.redCellCount(), 0u);
  EXPECT_EQ(scene.plateletCount(), 0u);
  for (std::uint8_t v : apbr::test::readStep(scene, SceneField::RedCells, 0)) ASSERT_EQ(v, 0);
}
