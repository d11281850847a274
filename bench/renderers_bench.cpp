// apbr-bench-renderers: frame time (median, p99) and error (RMSE, PSNR against the CPU reference)
// of O-PBR and I-PBR settings on the sample scene and the brain fusion case; particle generation
// rate (CPU and GPU), particle count and bytes. Prints a Markdown table and writes a CSV.
//
//   apbr-bench-renderers [--sizes 512,1024] [--repeats 5] [--scenes sample,brain] [--csv FILE]
//                        [--data ../shared/data] [--work DIR]
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/importers.hpp"
#include "apbr/renderer/particles.hpp"
#include "apbr/renderer/presets.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "apbr/renderer/synthetic_scene.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include "bench_statistics.hpp"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>

using namespace apbr::renderer;
namespace fs = std::filesystem;

namespace {

using apbr::bench::percentile;

struct Scene {
  std::string name;
  std::unique_ptr<ZarrStore> store;
  std::vector<FieldLayer> layers;
  std::vector<TriangleMesh> meshes;
};

TransferFunction preset(const std::string& name, const FieldInfo& field, double dtRef) {
  return transferFunctionFromJson(nlohmann::json::parse(*transferFunctionPresetJson(name)), field.valueMin,
                                  field.valueMax, dtRef);
}

Scene openScene(const std::string& name, const fs::path& work, const fs::path& data) {
  Scene scene;
  scene.name = name;
  const fs::path path = work / (name + ".zarr");
  if (!fs::exists(path)) {
    if (name == "sample") {
      writeSyntheticScene(path, SynthOptions{}, StoreWriteOptions{});
    } else if (name == "brain") {
      ImportRequest request;
      request.out = path;
      request.fields = {{"ch2", {(data / "brain/ch2.nii.gz").string()}}, {"aal", {(data / "brain/aal.nii.gz").string()}}};
      request.meshes = {(data / "brain/simplify_brain.obj").string()};
      importDataset(request);
    } else {
      throw RequestError("unknown scene '" + name + "' (sample, brain)");
    }
  }
  scene.store = std::make_unique<ZarrStore>(path);
  const auto& info = scene.store->info();
  const double dtRef = info.grid.smallestWorldSpacing();
  const std::vector<std::string> presets = name == "sample" ? std::vector<std::string>{"rbc", "platelet"}
                                                            : std::vector<std::string>{"mri-brain", "atlas-labels"};
  for (std::size_t f = 0; f < info.fields.size(); ++f) scene.layers.push_back({f, preset(presets[f], info.fields[f], dtRef)});
  for (std::size_t m = 0; m < info.meshes.size(); ++m) scene.meshes.push_back(scene.store->readMesh(m));
  return scene;
}

Camera frame(const DatasetInfo& info, double aspect) {
  glm::dvec3 lo, hi;
  info.grid.worldBounds(lo, hi);
  return frameBox(lo, hi, aspect);
}

struct Setting {
  std::string label;
  GpuMethod method;
  int ensembles;
  IpbrEstimator estimator = IpbrEstimator::Stochastic;
};

std::vector<int> parseList(const std::string& text) {
  std::vector<int> out;
  std::stringstream stream(text);
  std::string part;
  while (std::getline(stream, part, ',')) out.push_back(std::stoi(part));
  return out;
}

std::vector<std::string> parseNames(const std::string& text) {
  std::vector<std::string> out;
  std::stringstream stream(text);
  std::string part;
  while (std::getline(stream, part, ',')) out.push_back(part);
  return out;
}

} // namespace

int main(int argc, char** argv) {
  CLI::App app{"APBR renderer benchmark: frame time against error"};
  std::string sizes = "512", scenes = "sample,brain", csvPath = "renderers.csv", dataDir = "../shared/data";
  std::string workDir = (fs::temp_directory_path() / "apbr-bench").string();
  int repeats = 5;
  bool noMeshes = false;
  std::string settingsText = "opbr:1,opbr:4,opbr:16,ipbr:1,ipbr:4,ipbr:16,ipbr:64,expected:1";
  app.add_option("--sizes", sizes, "Square image sizes, comma-separated");
  app.add_option("--repeats", repeats, "Timed frames per setting (after one warm-up)")->check(CLI::Range(1, 1000));
  app.add_option("--scenes", scenes, "sample, brain");
  app.add_option("--settings", settingsText, "method:ensembles list (opbr, ipbr, expected)");
  app.add_option("--csv", csvPath, "CSV output");
  app.add_option("--data", dataDir, "The shared datasets folder");
  app.add_flag("--no-meshes", noMeshes, "Leave the scenes' meshes out (their stochastic transparency dominates the noise)");
  app.add_option("--work", workDir, "Where converted stores are kept between runs");
  CLI11_PARSE(app, argc, argv);
  try {
    fs::create_directories(workDir);
    GpuContext context;
    GpuMemoryAccount account("bench", std::int64_t{8} << 30);
    GpuRenderer renderer(context, account);
    std::printf("GL renderer: %s (%s)\n\n", context.info().renderer.c_str(), context.info().version.c_str());
    std::vector<Setting> settings;
    for (const auto& s : parseNames(settingsText)) {
      const auto colon = s.find(':');
      const std::string kind = s.substr(0, colon);
      const int n = std::stoi(s.substr(colon + 1));
      if (kind == "opbr") settings.push_back({"O-PBR Lr " + std::to_string(n), GpuMethod::Opbr, n});
      else if (kind == "ipbr") settings.push_back({"I-PBR N " + std::to_string(n), GpuMethod::Ipbr, n});
      else if (kind == "expected") settings.push_back({"I-PBR expected N " + std::to_string(n), GpuMethod::Ipbr, n, IpbrEstimator::Expected});
      else throw RequestError("unknown setting '" + s + "'");
    }
    std::ofstream csv(csvPath);
    csv << "scene,size,setting,method,ensembles,first_frame_s,median_s,p99_s,rmse,psnr_db,particles,particle_bytes,brick_bytes\n";
    std::printf("| scene | size | setting | first frame s | median s | p99 s | RMSE | PSNR dB | particles | particle MB | brick MB |\n");
    std::printf("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |\n");
    for (const auto& sceneName : parseNames(scenes)) {
      Scene scene = openScene(sceneName, workDir, dataDir);
      if (noMeshes) scene.meshes.clear();
      BrickCache cache(*scene.store, std::int64_t{2} << 30);
      for (int size : parseList(sizes)) {
        RenderSettings base;
        base.width = base.height = size;
        const Camera camera = frame(scene.store->info(), 1.0);
        const Image reference = renderReference(cache, 0, scene.layers, scene.meshes, camera, base);
        for (const auto& setting : settings) {
          GpuRenderSettings s;
          s.base = base;
          s.method = setting.method;
          s.ensembles = setting.ensembles;
          s.estimator = setting.estimator;
          std::vector<double> times;
          GpuRenderStats stats;
          ImageDifference error;
          double first = 0.0;
          for (int r = 0; r <= repeats; ++r) {
            s.frame = static_cast<std::uint32_t>(r);
            const auto start = std::chrono::steady_clock::now();
            const Image image = renderer.render(cache, 0, scene.layers, scene.meshes, camera, s, &stats);
            const double seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
            if (r == 0) {
              first = seconds;
              error = compareImages(image, reference);
            } else {
              times.push_back(seconds);
            }
          }
          const double median = percentile(times, 0.5), p99 = percentile(times, 0.99);
          std::printf("| %s | %d | %s | %.3f | %.3f | %.3f | %.4f | %.2f | %lld | %.1f | %.1f |\n", sceneName.c_str(), size,
                      setting.label.c_str(), first, median, p99, error.rmse, error.psnr, (long long)stats.particles,
                      stats.particleBytes / 1e6, stats.brickBytes / 1e6);
          std::fflush(stdout);
          csv << sceneName << ',' << size << ',' << setting.label << ',' << (setting.method == GpuMethod::Opbr ? "opbr" : "ipbr")
              << ',' << setting.ensembles << ',' << first << ',' << median << ',' << p99 << ',' << error.rmse << ','
              << error.psnr << ',' << stats.particles << ',' << stats.particleBytes << ',' << stats.brickBytes << '\n';
        }
      }
      // Particle generation rate, CPU against GPU, at the default radius of a 512x512 view.
      const auto& info = scene.store->info();
      const Camera camera = frame(info, 1.0);
      const double radius = defaultParticleRadius(camera, 512, 512, info.grid);
      const BrickOccupancy occupancy(*scene.store, 0, scene.layers);
      ParticleGenerationSettings generation;
      generation.radius = radius;
      const auto start = std::chrono::steady_clock::now();
      const ParticleSet set = generateParticles(cache, 0, scene.layers, occupancy, 0, generation);
      const double cpuSeconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
      std::printf("\n%s: CPU generation %lld particles (%.1f MB) in %.3f s = %.2f M particles/s (radius %.4g)\n",
                  sceneName.c_str(), (long long)set.particles.size(), set.particles.size() * sizeof(Particle) / 1e6,
                  cpuSeconds, set.particles.size() / cpuSeconds / 1e6, radius);
      GpuRenderSettings s;
      s.base.width = s.base.height = 512;
      s.method = GpuMethod::Opbr;
      s.ensembles = 1;
      s.seed = 977; // a new seed: no cached set
      s.particles.generator = ParticleGenerator::Gpu; // Auto would pick the CPU on llvmpipe
      GpuRenderStats stats;
      renderer.render(cache, 0, scene.layers, scene.meshes, camera, s, &stats);
      std::printf("%s: GPU generation %lld particles in %.3f s = %.2f M particles/s\n\n", sceneName.c_str(),
                  (long long)stats.particles, stats.generationSeconds, stats.particles / stats.generationSeconds / 1e6);
    }
    std::printf("CSV: %s\n", fs::absolute(csvPath).c_str());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "apbr-bench-renderers: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
