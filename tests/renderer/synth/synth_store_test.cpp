// writeSyntheticScene end to end: the store it commits holds exactly the generated voxels (read
// back by python3-zarr, an independent reader) and the wall mesh.
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/synthetic_scene.hpp"
#include "apbr/renderer/zarr_store.hpp"
#include "synth_test_util.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <ctime>
#include <fstream>
#include <iostream>
#include <iterator>

using namespace apbr::renderer;
using apbr::test::readStep;

namespace {

SynthOptions storeOptions() {
  SynthOptions options;
  options.dims = {96, 32, 32};
  options.steps = 3;
  options.brickSize = 16; // several bricks per axis, and several slabs per step
  return options;
}

std::vector<std::uint8_t> readFile(const std::filesystem::path& path) {
  std::ifstream in(path, std::ios::binary);
  return {std::istreambuf_iterator<char>(in), std::istreambuf_iterator<char>()};
}

} // namespace

TEST(SynthStore, PythonZarrReadsTheGeneratedBytes) {
  apbr::test::TempDir dir;
  const std::filesystem::path store = dir / "scene.zarr";
  const SynthReport report = writeSyntheticScene(store, storeOptions(), StoreWriteOptions{});
  const SyntheticScene scene(storeOptions());
  EXPECT_EQ(report.redCells, scene.redCellCount());
  EXPECT_EQ(report.platelets, scene.plateletCount());
  EXPECT_EQ(report.voxels, 2 * 3 * 96 * 32 * 32);
  EXPECT_GT(report.totalSeconds, 0.0);

  const std::string script = (apbr::test::sourceDir() / "tests/renderer/synth/dump_store.py").string();
  const apbr::test::CommandResult r =
      apbr::test::runCommand(apbr::test::python() + " " + script + " " + store.string() + " " + dir.path().string());
  ASSERT_EQ(r.exitCode, 0) << r.output;
  EXPECT_NE(r.output.find("\"shape\": [3, 32, 32, 96]"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("\"chunks\": [1, 16, 16, 16]"), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("\"name\": \"blood-flow-sample\""), std::string::npos) << r.output;
  EXPECT_NE(r.output.find("\"triangles\": " + std::to_string(scene.vesselWall().triangles.size())), std::string::npos)
      << r.output;

  const std::size_t stepVoxels = 96 * 32 * 32;
  for (auto [field, name] : {std::pair{SceneField::RedCells, "rbc"}, std::pair{SceneField::Platelets, "platelet"}}) {
    const std::vector<std::uint8_t> stored = readFile(dir / (std::string(name) + ".raw"));
    ASSERT_EQ(stored.size(), 3 * stepVoxels) << name;
    for (std::int64_t step = 0; step < 3; ++step) {
      const std::vector<std::uint8_t> expected = readStep(scene, field, step);
      const auto begin = stored.begin() + static_cast<std::ptrdiff_t>(static_cast<std::size_t>(step) * stepVoxels);
      EXPECT_TRUE(std::equal(expected.begin(), expected.end(), begin)) << name << " step " << step;
    }
  }
}

TEST(SynthStore, StoreDescribesTheSceneAndHoldsTheWall) {
  apbr::test::TempDir dir;
  const std::filesystem::path path = dir / "scene.zarr";
  SynthOptions options = storeOptions();
  options.name = "flow";
  options.stepSeconds = 0.25;
  writeSyntheticScene(path, options, StoreWriteOptions{});
  const ZarrStore store(path);
  const DatasetInfo& info = store.info();
  EXPECT_EQ(info.name, "flow");
  ASSERT_EQ(info.fields.size(), 2u);
  EXPECT_EQ(info.fields[0].name, "rbc");
  EXPECT_EQ(info.fields[1].name, "platelet");
  EXPECT_EQ(info.fields[0].valueMax, 255.0); // recomputed by the writer: some voxel is solid
  EXPECT_EQ(info.timeValues, (std::vector<double>{0.0, 0.25, 0.5}));
  EXPECT_EQ(info.grid.dims, options.dims);
  EXPECT_EQ(info.grid.spacing, glm::dvec3(options.spacing));
  EXPECT_EQ(info.brickSize, 16);

  const SyntheticScene scene(options);
  const TriangleMesh stored = store.readMesh(0);
  const TriangleMesh wall = scene.vesselWall();
  EXPECT_EQ(stored.name, "vessel_wall");
  EXPECT_EQ(stored.positions, wall.positions);
  EXPECT_EQ(stored.triangles, wall.triangles);
  EXPECT_EQ(stored.opacity, wall.opacity);
}

TEST(SynthStore, ExistingPathIsRefusedBeforeAnyWork) {
  apbr::test::TempDir dir;
  std::filesystem::create_directory(dir / "taken.zarr");
  EXPECT_THROW(writeSyntheticScene(dir / "taken.zarr", storeOptions(), StoreWriteOptions{}), RequestError);
  EXPECT_TRUE(std::filesystem::is_empty(dir / "taken.zarr"));
}

TEST(SynthStore, BadOptionsAreRefusedBeforeAnyWork) {
  apbr::test::TempDir dir;
  SynthOptions options = storeOptions();
  options.steps = 0;
  EXPECT_THROW(writeSyntheticScene(dir / "bad.zarr", options, StoreWriteOptions{}), RequestError);
  EXPECT_TRUE(std::filesystem::is_empty(dir.path()));
}

// Not a pass/fail test (DESIGN.md 7: time is measured by benchmarks, never by timed tests): run
// with --gtest_also_run_disabled_tests to print the generator's throughput at the default dims.
TEST(SynthThroughput, DISABLED_DefaultDims) {
  SynthOptions options;
  for (int threads : {1, 0}) {
    options.threads = threads;
    const auto placeStart = std::chrono::steady_clock::now();
    const SyntheticScene scene(options);
    const double place = std::chrono::duration<double>(std::chrono::steady_clock::now() - placeStart).count();
    std::cout << "threads " << (threads ? std::to_string(threads) : "auto") << ": placement " << place << " s ("
              << scene.redCellCount() << " cells, " << scene.plateletCount() << " platelets)\n";
    for (SceneField field : {SceneField::RedCells, SceneField::Platelets}) {
      // Process CPU time too: on a shared machine wall time mostly measures the neighbours.
      const std::clock_t cpuStart = std::clock();
      const auto start = std::chrono::steady_clock::now();
      for (std::int64_t step = 0; step < options.steps; ++step) (void)readStep(scene, field, step);
      const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      const double cpuSeconds = static_cast<double>(std::clock() - cpuStart) / CLOCKS_PER_SEC;
      const double voxels = static_cast<double>(scene.grid().voxelCount() * options.steps);
      std::cout << "  " << (field == SceneField::RedCells ? "rbc" : "platelet") << ": " << voxels << " voxels in "
                << seconds << " s = " << voxels / seconds / 1e6 << " Mvoxel/s wall, " << voxels / cpuSeconds / 1e6
                << " Mvoxel per CPU second\n";
    }
  }
  apbr::test::TempDir dir;
  const SynthReport report = writeSyntheticScene(dir / "t.zarr", SynthOptions{}, StoreWriteOptions{});
  std::cout << "store (lz4): " << report.voxels << " voxels, generation " << report.generationSeconds << " s, total "
            << report.totalSeconds << " s = " << static_cast<double>(report.voxels) / report.totalSeconds / 1e6
            << " Mvoxel/s end to end\n";
}
