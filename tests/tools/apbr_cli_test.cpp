// End-to-end tests of the `apbr` tool: the command shapes later scripts rely on, and its errors.
#include "apbr/renderer/image.hpp"
#include "apbr/renderer/zarr_store.hpp"
#include "estimator_bounds.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <optional>
#include <utility>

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

/// The opacity-weighted centroid (column, row) of an image's pixels; nullopt for an empty image.
std::optional<std::pair<double, double>> opacityCentroid(const renderer::Image& image) {
  double weight = 0.0, column = 0.0, row = 0.0;
  for (int y = 0; y < image.height; ++y)
    for (int x = 0; x < image.width; ++x) {
      const double a = image.rgba[(std::size_t(y) * image.width + x) * 4 + 3];
      weight += a;
      column += a * (x + 0.5);
      row += a * (y + 0.5);
    }
  if (!(weight > 0.0)) return std::nullopt;
  return std::pair{column / weight, row / weight};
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

  // The stochastic renderers through the tool (its default back end), vessel-wall mesh included,
  // against the reference. With A and B two renders of N = 16
  // under different seeds, E|A - B|^2 = 2 v / N and E|A - mean|^2 = v / N, so
  // rmse(A, ref) <= sqrt(2 mse(A, B) + one 8-bit level^2) + deviation (k = 2 on the noise's RMSE,
  // as tests/renderer/stability/stress_scene.hpp), where the deviation of the estimator's mean is
  // for I-PBR at most 2^-10 (the CPU back end ends a ray under a transmittance of 1/1024; GL
  // differs by float rounding only) and for O-PBR its footprint-bias plateau on this scene,
  // measured 0.0094 (sqrt(mse(A, ref) - mse(A, B) / 2) at Lr 512, GL on llvmpipe, 2026-12-21),
  // rounded up to the next 0.001 plus 0.001: 0.011.
  const auto reference = renderer::readImage(exr);
  struct Method {
    const char* name;
    const char* options;
    double deviation;
  };
  for (const Method& m : {Method{"ipbr", "--ensembles 16", 1.0 / 1024.0}, Method{"opbr", "--lr 16", 0.011}}) {
    std::vector<renderer::Image> images;
    for (const char* seed : {"1", "2"}) {
      const auto out = (dir / (std::string(m.name) + seed + ".exr")).string();
      r = runCommand(apbrCommand(std::string("render --renderer ") + m.name + " " + m.options + " --seed " + seed +
                                 " --dataset " + store + " --step 1 --tf rbc --tf platelet --size 64x48 --out " + out));
      ASSERT_EQ(r.exitCode, 0) << r.output;
      EXPECT_NE(r.output.find(std::string(m.name) + " 64x48"), std::string::npos) << "rendered by " << m.name << ": " << r.output;
      images.push_back(renderer::readImage(out));
    }
    const double seedToSeed = renderer::compareImages(images[0], images[1]).rmse;
    EXPECT_GT(seedToSeed, 0.0) << m.name << ": another seed gives another image";
    const double level = 1.0 / 255.0;
    const double bound = std::sqrt(2.0 * seedToSeed * seedToSeed + level * level) + m.deviation;
    const double rmse = renderer::compareImages(images[0], reference).rmse;
    std::printf("%s: RMSE %.4f against the reference, seed-to-seed %.4f, bound %.4f\n", m.name, rmse, seedToSeed, bound);
    EXPECT_LE(rmse, bound) << m.name;
  }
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
  auto render = [&](const std::string& name, const std::string& camera) {
    std::ofstream(dir / (name + ".json")) << camera;
    const auto r = runCommand(apbrCommand("render --dataset " + store + " --size 32x32 --camera " +
                                          (dir / (name + ".json")).string() + " --no-meshes --out " +
                                          (dir / (name + ".exr")).string()));
    EXPECT_EQ(r.exitCode, 0) << r.output;
    return renderer::readImage((dir / (name + ".exr")).string());
  };
  // The box is [0, 23.5] x [0, 11.5] x [0, 11.5] (48 x 24 x 24 voxels of 0.5). Orthographic views
  // straight down z, 40 units high over 32 pixels (0.8 pixels per unit), camera right +x and up
  // +y (row 0 at the top): the camera moved by (+5, -2.5) shows the same image moved by -4
  // columns and -2 rows, the box inside both views. Whole pixels, so every ray of one view is a
  // ray of the other (up to float rounding of the ray origins) and the opacity centroid moves by
  // exactly that (measured: to within 0.001 pixels), hence 0.05.
  const auto centred = render("centred", R"({"eye": [11.75, 5.75, 60], "target": [11.75, 5.75, 0], "up": [0, 1, 0],
      "projection": "orthographic", "ortho_height": 40})");
  const auto moved = render("moved", R"({"eye": [16.75, 3.25, 60], "target": [16.75, 3.25, 0], "up": [0, 1, 0],
      "projection": "orthographic", "ortho_height": 40})");
  EXPECT_GT(coveredPixels(centred), 20u) << "the cells are in view";
  const auto a = opacityCentroid(centred), b = opacityCentroid(moved);
  ASSERT_TRUE(a && b) << "an empty image has no centroid";
  std::printf("centroid (%.3f, %.3f) -> (%.3f, %.3f)\n", a->first, a->second, b->first, b->second);
  EXPECT_NEAR(b->first - a->first, -4.0, 0.05) << "columns";
  EXPECT_NEAR(b->second - a->second, -2.0, 0.05) << "rows";
  // Centred on the box's middle, the cells' centroid is within the box's image (18.8 x 9.2
  // pixels about the image centre).
  EXPECT_NEAR(a->first, 16.0, 9.4);
  EXPECT_NEAR(a->second, 16.0, 4.6);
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
  EXPECT_GT(d.psnr, test::kExpectedEstimatorDb) << "float GPU against double CPU differ by rounding only";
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
