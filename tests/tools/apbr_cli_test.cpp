// End-to-end tests of the `apbr` tool: the command shapes later scripts rely on, and its errors.
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/zarr_store.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <cmath>
#include <fstream>

using namespace apbr;
using test::runCommand;

namespace {

std::string apbrCommand(const std::string& args) { return test::apbrTool() + " " + args; }

// Pixels whose alpha is above a threshold: a crude but robust "something was drawn" measure.
std::size_t coveredPixels(const renderer::Image& image, float threshold = 0.05f) {
  std::size_t n = 0;
  for (std::size_t p = 0; p < image.pixelCount(); ++p) n += image.rgba[p * 4 + 3] > threshold ? 1 : 0;
  return n;
}

} // namespace

TEST(ApbrCli, SynthInfoRenderCompareEndToEnd) {
  test::TempDir dir;
  const auto store = (dir / "scene.zarr").string();
  auto r = runCommand(apbrCommand("synth --out " + store + " --dims 64,32,32 --steps 2 --seed 7"));
  ASSERT_EQ(r.exitCode, 0) << r.output;

  r = runCommand(apbrCommand("info " + store + " --json"));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  const auto info = nlohmann::json::parse(r.output);
  EXPECT_EQ(info["grid"]["dims"], nlohmann::json({64, 32, 32}));
  EXPECT_EQ(info["time_values"].size(), 2u);
  ASSERT_EQ(info["fields"].size(), 2u);
  EXPECT_EQ(info["fields"][0]["name"], "rbc");
  EXPECT_EQ(info["fields"][1]["name"], "platelet");

  const auto png = (dir / "a.png").string(), exr = (dir / "a.exr").string();
  r = runCommand(apbrCommand("render --renderer reference --dataset " + store + " --step 1 --tf rbc --tf platelet --size 64x48 --out " + png));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  r = runCommand(apbrCommand("render --dataset " + store + " --step 1 --tf rbc --tf platelet --size 64x48 --out " + exr));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  const auto image = renderer::readImage(exr);
  EXPECT_EQ(image.width, 64);
  EXPECT_EQ(image.height, 48);
  EXPECT_GT(coveredPixels(image), 64u * 48u / 20) << "the default camera should frame visible cells";

  r = runCommand(apbrCommand("compare " + png + " " + exr + " --json"));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  const auto cmp = nlohmann::json::parse(r.output);
  // PNG stores unassociated 8-bit colour: quantisation alone gives about 59 dB; specular
  // highlights brighter than 1 are clamped too. 45 dB says it is the same render.
  EXPECT_GT(cmp["psnr_db"].get<double>(), 45.0) << cmp.dump();
}

TEST(ApbrCli, RenderIsDeterministic) {
  test::TempDir dir;
  const auto store = (dir / "scene.zarr").string();
  ASSERT_EQ(runCommand(apbrCommand("synth --out " + store + " --dims 48,24,24 --steps 1")).exitCode, 0);
  for (const char* name : {"a.exr", "b.exr"})
    ASSERT_EQ(runCommand(apbrCommand("render --dataset " + store + " --size 40x40 --threads 2 --out " + (dir / name).string())).exitCode, 0);
  const auto d = renderer::compareImages(renderer::readImage((dir / "a.exr").string()), renderer::readImage((dir / "b.exr").string()));
  EXPECT_EQ(d.maxError, 0.0);
}

TEST(ApbrCli, CameraFileIsUsed) {
  test::TempDir dir;
  const auto store = (dir / "scene.zarr").string();
  ASSERT_EQ(runCommand(apbrCommand("synth --out " + store + " --dims 48,24,24 --steps 1")).exitCode, 0);
  // Looking away from the data: nothing but background.
  std::ofstream(dir / "away.json") << R"({"eye": [24, 12, 100], "target": [24, 12, 200], "up": [0, 1, 0]})";
  ASSERT_EQ(runCommand(apbrCommand("render --dataset " + store + " --size 32x32 --camera " + (dir / "away.json").string() +
                            " --no-meshes --out " + (dir / "away.exr").string())).exitCode, 0);
  EXPECT_EQ(coveredPixels(renderer::readImage((dir / "away.exr").string()), 0.0f), 0u);
}

TEST(ApbrCli, ErrorsExitNonZeroWithOneLineNamingTheProblem) {
  test::TempDir dir;
  struct Case { std::string args; std::string fragment; };
  std::ofstream(dir / "bad-camera.json") << R"({"eye": [0, 0, 1], "target": [0, 0, 1]})";
  std::ofstream(dir / "not-json.json") << "{ nope";
  const auto store = (dir / "s.zarr").string();
  ASSERT_EQ(runCommand(apbrCommand("synth --out " + store + " --dims 16,16,16 --steps 1")).exitCode, 0);
  const std::vector<Case> cases = {
      {"info " + (dir / "missing.zarr").string(), "missing.zarr"},
      {"render --dataset " + store + " --step 5 --out " + (dir / "x.png").string(), "step 5 is past the last step"},
      {"render --dataset " + store + " --tf no-such-preset --tf rbc --out " + (dir / "x.png").string(), "no-such-preset"},
      {"render --dataset " + store + " --tf rbc --out " + (dir / "x.png").string(), "one --tf per field"},
      {"render --dataset " + store + " --camera " + (dir / "bad-camera.json").string() + " --out " + (dir / "x.png").string(), "camera"},
      {"render --dataset " + store + " --camera " + (dir / "not-json.json").string() + " --out " + (dir / "x.png").string(), "not valid JSON"},
      {"render --dataset " + store + " --size 0x10 --out " + (dir / "x.png").string(), "--size"},
      {"synth --out " + store, "exists"},
      {"synth --out " + (dir / "t.zarr").string() + " --dims 4,4", "--dims"},
      {"convert --out " + (dir / "c.zarr").string() + " " + (dir / "nothing.nrrd").string(), "nothing.nrrd"},
      {"convert --out " + (dir / "c.zarr").string(), "no input"},
  };
  for (const auto& c : cases) {
    const auto r = runCommand(apbrCommand(c.args));
    EXPECT_NE(r.exitCode, 0) << c.args;
    EXPECT_NE(r.output.find(c.fragment), std::string::npos) << c.args << "\n" << r.output;
    EXPECT_EQ(r.output.find("terminate called"), std::string::npos) << r.output;
  }
  EXPECT_FALSE(std::filesystem::exists(dir / "c.zarr"));
  EXPECT_FALSE(std::filesystem::exists(dir / "t.zarr"));
}

TEST(ApbrCli, ConvertsTheBrainFusionCaseIntoOneTwoFieldDatasetAndRendersIt) {
  APBR_REQUIRE_SHARED_DATA();
  test::TempDir dir;
  const auto store = (dir / "brain.zarr").string();
  auto r = runCommand(apbrCommand("convert --out " + store + " --field ch2 " + test::sharedData("brain/ch2.nii.gz").string() +
                           " --field aal " + test::sharedData("brain/aal.nii.gz").string() + " --mesh " +
                           test::sharedData("brain/simplify_brain.obj").string()));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  const renderer::ZarrStore opened(store);
  ASSERT_EQ(opened.info().fields.size(), 2u);
  EXPECT_EQ(opened.info().grid.dims, (renderer::Index3{181, 217, 181}));
  ASSERT_EQ(opened.info().meshes.size(), 1u);
  const auto out = (dir / "brain.exr").string();
  r = runCommand(apbrCommand("render --dataset " + store + " --tf mri-brain --tf atlas-labels --size 48x48 --out " + out));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  EXPECT_GT(coveredPixels(renderer::readImage(out)), 48u * 48u / 10);
}

TEST(ApbrCli, ConvertsTheOceanSeriesIntoTwelveSteps) {
  APBR_REQUIRE_SHARED_DATA();
  test::TempDir dir;
  const auto store = (dir / "ocean.zarr").string();
  std::string inputs;
  for (int t = 0; t < 12; ++t) {
    char name[64];
    std::snprintf(name, sizeof name, "ocean/ocean_temp_t%02d.nhdr", t);
    inputs += " " + test::sharedData(name).string();
  }
  // The headers cannot state the non-uniform depth axis: give its levels (in 100 m, so the box
  // is 180 x 90 x 10 units) and let the importer resample it.
  auto r = runCommand(apbrCommand("convert --out " + store + " --field temperature" + inputs +
                           " --axis-positions z:0,0.1,0.2,0.3,0.5,0.75,1,1.25,1.5,2,2.5,3,4,5,6,7,8,9,10"));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  const renderer::ZarrStore opened(store);
  EXPECT_EQ(opened.info().stepCount(), 12);
  EXPECT_EQ(opened.info().grid.dims[2], 101) << "resampled to the smallest level gap, 10 m";
  EXPECT_GT(opened.info().fields[0].valueMax, 20.0) << "tropical surface water is warmer than 20 C";
  EXPECT_LT(opened.info().fields[0].valueMax, 40.0) << "the -1e34 missing values must not count as data";
  EXPECT_GT(opened.info().fields[0].valueMin, -5.0);
  const auto out = (dir / "ocean.exr").string();
  r = runCommand(apbrCommand("render --dataset " + store + " --step 6 --tf ocean-temperature --size 48x32 --out " + out));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  const auto image = renderer::readImage(out);
  for (float v : image.rgba) ASSERT_TRUE(std::isfinite(v));
  EXPECT_GT(coveredPixels(image), 48u * 32u / 10);
}

TEST(ApbrCli, ScriptRendersACameraPathToNumberedFrames) {
  test::TempDir dir;
  const auto store = (dir / "scene.zarr").string();
  ASSERT_EQ(runCommand(apbrCommand("synth --out " + store + " --dims 48,24,24 --steps 3")).exitCode, 0);
  std::ofstream(dir / "path.json") << R"({"frames": 3, "interpolation": "linear", "keyframes": [
      {"time": 0, "step": 0, "camera": {"eye": [12, -30, 6], "target": [12, 6, 6], "up": [0, 0, 1]}},
      {"time": 1, "step": 2, "camera": {"eye": [12, 6, 40], "target": [12, 6, 6], "up": [0, 1, 0]}}]})";
  const auto out = dir / "frames";
  const auto r = runCommand(apbrCommand("render --dataset " + store + " --size 24x24 --script " + (dir / "path.json").string() +
                                        " --out " + out.string()));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  for (const char* name : {"frame_00000.png", "frame_00001.png", "frame_00002.png"})
    EXPECT_TRUE(std::filesystem::exists(out / name)) << name;
  EXPECT_FALSE(std::filesystem::exists(out / "frame_00003.png"));
  // The first and last frames look from different sides: they differ.
  const auto d = renderer::compareImages(renderer::readImage((out / "frame_00000.png").string()),
                                         renderer::readImage((out / "frame_00002.png").string()));
  EXPECT_GT(d.rmse, 0.01);
}

namespace {

/// A small synthetic store without meshes and its reference image (dir/ref.exr); `common` gets
/// the render options every comparison against it shares, up to the output path.
void volumeOnlyReference(const test::TempDir& dir, std::string& common) {
  const auto store = (dir / "scene.zarr").string();
  ASSERT_EQ(runCommand(apbrCommand("synth --out " + store + " --dims 48,24,24 --steps 1")).exitCode, 0);
  common = " --dataset " + store + " --tf rbc --tf platelet --size 32x32 --no-meshes --out ";
  const auto r = runCommand(apbrCommand("render --renderer reference" + common + (dir / "ref.exr").string()));
  ASSERT_EQ(r.exitCode, 0) << r.output;
}

} // namespace

TEST(ApbrCli, GpuExpectedEstimatorMatchesTheReferenceOnAVolumeOnlyScene) {
  test::TempDir dir;
  std::string common;
  ASSERT_NO_FATAL_FAILURE(volumeOnlyReference(dir, common));
  test::CommandResult r;
  r = runCommand(apbrCommand("render --backend gpu --gpu software --renderer ipbr --estimator expected --ensembles 1" +
                             common + (dir / "gpu.exr").string()));
  APBR_REQUIRE_RESOURCE(r.output.find("no headless OpenGL") == std::string::npos, "no EGL/GL 4.5 here: " << r.output);
  ASSERT_EQ(r.exitCode, 0) << r.output;
  const auto d = renderer::compareImages(renderer::readImage((dir / "ref.exr").string()),
                                         renderer::readImage((dir / "gpu.exr").string()));
  EXPECT_GT(d.psnr, 50.0) << "float GPU against double CPU differ by rounding only";
}

TEST(ApbrCli, CpuBackendRendersBothMethodsAgainstTheReference) {
  test::TempDir dir;
  std::string common;
  ASSERT_NO_FATAL_FAILURE(volumeOnlyReference(dir, common));
  test::CommandResult r;
  const auto reference = renderer::readImage((dir / "ref.exr").string());

  r = runCommand(apbrCommand("render --backend cpu --renderer ipbr --estimator expected --ensembles 1" + common +
                             (dir / "cpu.exr").string()));
  ASSERT_EQ(r.exitCode, 0) << r.output;
  EXPECT_NE(r.output.find("CPU back end"), std::string::npos) << r.output;
  // The CPU back end follows the reference's sampling rule in float and ends a ray once its
  // transmittance is under 1/1024, which changes a pixel by at most that: RMSE <= 2^-10, 60.2 dB.
  const auto expected = renderer::compareImages(reference, renderer::readImage((dir / "cpu.exr").string()));
  EXPECT_GT(expected.psnr, 60.2);

  // O-PBR on the CPU through the tool: the scene drawn (its accuracy is the back end's own tests),
  // the same for the same seed.
  for (const char* name : {"opbr1.exr", "opbr2.exr"}) {
    r = runCommand(apbrCommand("render --backend cpu --renderer opbr --lr 4 --seed 5" + common + (dir / name).string()));
    ASSERT_EQ(r.exitCode, 0) << r.output;
  }
  const auto opbr = renderer::readImage((dir / "opbr1.exr").string());
  EXPECT_GT(renderer::compareImages(opbr, renderer::Image(32, 32)).differingPixels, 0) << "not the background";
  EXPECT_EQ(renderer::compareImages(opbr, renderer::readImage((dir / "opbr2.exr").string())).maxError, 0.0);
}
