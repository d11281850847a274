// The levels of detail through the `apbr` tool: synth and convert write the pyramid (or level 0
// only with --levels 1), and info lists each level's dims, bricks and bytes.
#include "apbr/renderer/zarr_store.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <fstream>

using namespace apbr;
using test::runCommand;

namespace {

std::string apbrCommand(const std::string& args) { return test::apbrTool() + " " + args; }

nlohmann::json infoJson(const std::string& store) {
  const auto r = runCommand(apbrCommand("info " + store + " --json"));
  EXPECT_EQ(r.exitCode, 0) << r.output;
  return nlohmann::json::parse(r.output);
}

} // namespace

TEST(ApbrLevelsCli, SynthWritesTheFullPyramidAndInfoListsItsLevels) {
  test::TempDir dir;
  const auto store = (dir / "scene.zarr").string();
  auto r = runCommand(apbrCommand("synth --out " + store + " --dims 160,40,40 --steps 1"));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  const auto info = infoJson(store);
  // Bricks of 64: 160 x 40 x 40, then 80 x 20 x 20, then 40 x 20 x 20... fits one brick.
  ASSERT_EQ(info["levels"].size(), 3u) << info["levels"].dump();
  EXPECT_EQ(info["levels"][1]["dims"], nlohmann::json({80, 20, 20}));
  EXPECT_EQ(info["levels"][2]["dims"], nlohmann::json({40, 10, 10}));
  EXPECT_EQ(info["levels"][0]["bricks"], 3);
  EXPECT_EQ(info["levels"][2]["bricks"], 1);
  // Two uint8 fields: a brick of each, 64^3 bytes, per brick of the level.
  EXPECT_EQ(info["levels"][1]["brick_bytes_per_step"], 2 * 2 * 64 * 64 * 64);
  std::int64_t sum = 0;
  for (const auto& level : info["levels"]) {
    EXPECT_GT(level["stored_bytes"].get<std::int64_t>(), 0) << level.dump();
    sum += level["stored_bytes"].get<std::int64_t>();
  }
  EXPECT_EQ(info["stored_bytes"], sum);

  r = runCommand(apbrCommand("info " + store));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  EXPECT_NE(r.output.find("level 2     40 x 10 x 10 voxels, 1 bricks"), std::string::npos) << r.output;
}

TEST(ApbrLevelsCli, LevelsOneWritesFullResolutionOnly) {
  test::TempDir dir;
  const auto store = (dir / "scene.zarr").string();
  const auto r = runCommand(apbrCommand("synth --out " + store + " --dims 160,40,40 --steps 1 --levels 1"));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  EXPECT_EQ(infoJson(store)["levels"].size(), 1u);
}

TEST(ApbrLevelsCli, ConvertWritesTheLevelsAsked) {
  test::TempDir dir;
  const auto raw = dir / "ramp.raw";
  {
    std::ofstream out(raw, std::ios::binary);
    for (int z = 0; z < 10; ++z)
      for (int y = 0; y < 20; ++y)
        for (int x = 0; x < 40; ++x) out.put(static_cast<char>(x + y + z));
  }
  const auto store = (dir / "ramp.zarr").string();
  const auto r = runCommand(apbrCommand("convert --out " + store + " --raw-dims 40,20,10 --raw-type uint8 --brick-size 8 --levels 2 " +
                                        raw.string()));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  const auto info = infoJson(store);
  ASSERT_EQ(info["levels"].size(), 2u);
  EXPECT_EQ(info["levels"][1]["dims"], nlohmann::json({20, 10, 5}));
  EXPECT_EQ(info["levels"][1]["brick_counts"], nlohmann::json({3, 2, 1}));
  // The mean of a linear ramp is the ramp at the centroid: level-1 voxel (0, 0, 0) averages
  // x + y + z over {0, 1}^3, which is 1.5, stored rounded half away from zero as 2.
  const renderer::ZarrStore opened(store);
  EXPECT_EQ(opened.readBrick(0, 0, 1, {0, 0, 0}).value(0, 0, 0), 2.0);
  EXPECT_EQ(opened.readBrick(0, 0, 1, {0, 0, 0}).value(1, 0, 0), 4.0); // x 2..3: mean 3.5
}

TEST(ApbrLevelsCli, RenderDrawsTheLevelTheViewNeedsAndLodOffLevelZero) {
  test::TempDir dir;
  const auto store = (dir / "scene.zarr").string();
  auto r = runCommand(apbrCommand("synth --out " + store + " --dims 320,80,80 --steps 1"));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  // The whole 320-voxel vessel framed in 40 pixels: about 8 voxels a pixel, so a coarse level.
  const std::string render = "render --backend cpu --renderer ipbr --estimator expected --ensembles 1 --dataset " +
                             store + " --size 40x40 --no-shading --out " + (dir / "f.png").string();
  r = runCommand(apbrCommand(render));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  EXPECT_NE(r.output.find("level of detail 2 of 0..3 (--lod on)"), std::string::npos) << r.output;
  r = runCommand(apbrCommand(render + " --lod off"));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  EXPECT_NE(r.output.find("level of detail 0 of 0..3 (--lod off)"), std::string::npos) << r.output;
  // Half a pixel a voxel at most: one level finer.
  r = runCommand(apbrCommand(render + " --lod-pixels 0.5"));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  EXPECT_NE(r.output.find("level of detail 1 of 0..3 (--lod on)"), std::string::npos) << r.output;
  r = runCommand(apbrCommand(render + " --lod sometimes"));
  EXPECT_NE(r.exitCode, 0);
  // The reference is the exact image: level 0 whatever --lod says.
  r = runCommand(apbrCommand("render --renderer reference --dataset " + store + " --size 40x40 --no-shading --out " +
                             (dir / "g.png").string()));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  EXPECT_NE(r.output.find("level of detail 0 of 0..3"), std::string::npos) << r.output;
}
