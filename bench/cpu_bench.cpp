// apbr-bench-cpu: the CPU back end (CpuRenderer) on the brain MRI ch2 (181x217x181 uint8) at
// 512x512, unshaded and shaded, step 0.5 voxel, a grey ramp TF with opacity 0 at 40 rising to 0.6
// at 255 (dt_ref 1): frame time (median, p99) and PSNR against the double-precision reference
// for the expected estimator (also with CpuRenderer's coarsest expected step at 1 and 1.5 voxels,
// against the same step-0.5 reference), the stochastic one at N = 1, 4, 16 and at the smallest power-of-two
// N that reaches 35 dB, and O-PBR at Lr = 16 (with its particle generation and projection
// rates). Prints a Markdown table. --scene ocean renders the ocean temperature series instead
// (step 6, the ocean-temperature preset, missing values masked), as apbr-bench-errors does.
// --export-peer DIR writes what bench/peer_vtk.sh needs to render the same view with VTK: the
// voxels (raw, x fastest), the scene (JSON: grid, camera, TF, step) and the reference images.
//
//   apbr-bench-cpu [--scene ch2|ocean] [--store X.zarr | --data ../shared/data --work DIR]
//                  [--size 512] [--repeats 5] [--threads 0] [--export-peer DIR] [--hashes]
#include "apbr/renderer/cpu_renderer.hpp"
#include "apbr/renderer/importers.hpp"
#include "apbr/renderer/presets.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include "bench_datasets.hpp"
#include "bench_statistics.hpp"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <chrono>
#include <cstdint>
#include <ctime>
#include <cstring>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <sstream>

using namespace apbr::renderer;
namespace fs = std::filesystem;

namespace {

using apbr::bench::percentile;

/// The benchmark's TF: grey ramp, opacity 0 up to 40, rising linearly to 0.6 at 255, dt_ref 1.
TransferFunction benchTf() {
  return TransferFunction({{0.0, glm::dvec3(0.0)}, {255.0, glm::dvec3(1.0)}}, {{0.0, 0.0}, {40.0, 0.0}, {255.0, 0.6}}, 1.0);
}

fs::path ensureStore(const std::string& scene, const std::string& store, const fs::path& data, const fs::path& work) {
  if (!store.empty()) return store;
  const fs::path path = work / (scene + ".zarr");
  if (fs::exists(path)) return path;
  fs::create_directories(work);
  ImportRequest request;
  request.out = path;
  if (scene == "ch2") {
    request.fields = {{"ch2", {(data / "brain/ch2.nii.gz").string()}}};
  } else if (scene == "ocean") {
    request = apbr::bench::oceanImportRequest(data, path); // as apbr-bench-errors imports it
  } else {
    throw std::runtime_error("unknown scene '" + scene + "' (ch2, ocean)");
  }
  importDataset(request);
  return path;
}

/// The scene's step and TF: ch2's grey ramp, or the ocean at month 6 with its preset.
struct SceneChoice {
  std::int64_t step = 0;
  TransferFunction tf;
};

SceneChoice sceneChoice(const std::string& scene, const DatasetInfo& info) {
  if (scene != "ocean") return {0, benchTf()};
  const FieldInfo& field = info.fields[0];
  return {6, transferFunctionFromJson(nlohmann::json::parse(*transferFunctionPresetJson("ocean-temperature")),
                                      field.valueMin, field.valueMax, info.grid.smallestWorldSpacing())};
}

/// Whether the comma-separated `list` names `name`.
bool listed(const std::string& list, const std::string& name) {
  std::stringstream stream(list);
  std::string part;
  while (std::getline(stream, part, ','))
    if (part == name) return true;
  return false;
}

/// CPU seconds of the whole process (all threads): on a machine shared with other work the
/// wall time depends on the load, this far less.
double processCpuSeconds() {
  timespec t{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
  return double(t.tv_sec) + 1e-9 * double(t.tv_nsec);
}

double seconds(std::chrono::steady_clock::time_point since) {
  return std::chrono::duration<double>(std::chrono::steady_clock::now() - since).count();
}

void writeFloats(const fs::path& path, const std::vector<float>& values) {
  std::ofstream out(path, std::ios::binary);
  out.write(reinterpret_cast<const char*>(values.data()), static_cast<std::streamsize>(values.size() * sizeof(float)));
}

/// Voxels of field 0 at `step`, x fastest, as stored (uint8 for ch2; float32 with NaN where
/// the ocean has no data).
void writeVoxels(const fs::path& path, BrickCache& cache, std::int64_t step) {
  const DatasetInfo& info = cache.source().info();
  const BrickGrid grid = info.brickGrid();
  const Index3 d = info.grid.dims;
  const std::size_t element = bytesPerVoxel(info.fields[0].type);
  std::vector<std::byte> voxels(static_cast<std::size_t>(d[0] * d[1] * d[2]) * element);
  for (std::int64_t b = 0; b < grid.count(); ++b) {
    const Index3 brick = grid.fromLinear(b);
    const auto data = cache.get(BrickKey{0, step, brick});
    const Index3 begin = grid.voxelBegin(brick), end = grid.voxelEnd(brick);
    for (std::int64_t z = begin[2]; z < end[2]; ++z)
      for (std::int64_t y = begin[1]; y < end[1]; ++y)
        for (std::int64_t x = begin[0]; x < end[0]; ++x) {
          const std::size_t at = data->linear(x - begin[0], y - begin[1], z - begin[2]) * element;
          const std::size_t to = static_cast<std::size_t>((z * d[1] + y) * d[0] + x) * element;
          std::memcpy(&voxels[to], data->data() + at, element);
        }
  }
  std::ofstream out(path, std::ios::binary);
  out.write(reinterpret_cast<const char*>(voxels.data()), static_cast<std::streamsize>(voxels.size()));
}

void exportPeer(const fs::path& dir, BrickCache& cache, const SceneChoice& choice, const Camera& camera,
                const RenderSettings& base, const Image& unshaded, const Image& shaded) {
  fs::create_directories(dir);
  const DatasetInfo& info = cache.source().info();
  writeVoxels(dir / "voxels.raw", cache, choice.step);
  writeFloats(dir / "reference_unshaded.f32", unshaded.rgba);
  writeFloats(dir / "reference_shaded.f32", shaded.rgba);
  nlohmann::json j;
  j["dims"] = {info.grid.dims[0], info.grid.dims[1], info.grid.dims[2]};
  j["type"] = std::string(scalarTypeName(info.fields[0].type));
  const glm::dmat4 m = info.grid.worldFromIndex();
  std::vector<double> matrix; // row-major, as vtkMatrix4x4::DeepCopy reads it
  for (int r = 0; r < 4; ++r)
    for (int c = 0; c < 4; ++c) matrix.push_back(m[c][r]);
  j["world_from_index"] = matrix;
  j["sample_distance"] = referenceStepLength(info.grid, base.stepFraction);
  j["width"] = base.width;
  j["height"] = base.height;
  j["camera"] = {{"eye", {camera.eye.x, camera.eye.y, camera.eye.z}},
                 {"target", {camera.target.x, camera.target.y, camera.target.z}},
                 {"up", {camera.up.x, camera.up.y, camera.up.z}},
                 {"fov_y_degrees", camera.fovYDegrees},
                 {"near", camera.nearPlane},
                 {"far", camera.farPlane}};
  const TransferFunction& tf = choice.tf;
  // VTK has no missing values: the peer writes this value where a voxel is NaN, one below
  // the TF's lowest point (the TF is constant there). Its interpolation with the neighbours
  // is VTK's own convention, not the reference's renormalised one.
  j["fill_value"] = tf.opacityPoints().front().value - 1.0;
  for (const auto& p : tf.colourPoints()) j["colour"].push_back({p.value, p.colour.r, p.colour.g, p.colour.b});
  for (const auto& p : tf.opacityPoints()) j["opacity"].push_back({p.value, p.alpha});
  j["dt_ref"] = tf.dtRef();
  j["shading"] = {{"ambient", base.shading.ambient}, {"diffuse", base.shading.diffuse},
                  {"specular", base.shading.specular}, {"shininess", base.shading.shininess}};
  std::ofstream(dir / "scene.json") << j.dump(2) << "\n";
}

struct Options {
  std::string scene = "ch2", store, dataDir = "../shared/data", exportDir;
  std::string workDir = (fs::temp_directory_path() / "apbr-bench").string();
  int size = 512, repeats = 5, threads = 0;
  double termination = 1.0 / 1024.0;
  std::string only, shadings = "unshaded,shaded";
  double stochasticTarget = 35.0;
  bool noReference = false, noSimd = false, hashes = false;
};

struct Setting {
  const char* label;
  Method method;
  IpbrEstimator estimator;
  int ensembles; // 0: the smallest power of two whose image reaches Options::stochasticTarget
  double coarsestExpectedStep = 0.0; // CpuRenderer::setCoarsestExpectedStep (0: the request's 0.5)
};

const Setting kSettings[] = {{"cpu ipbr expected", Method::Ipbr, IpbrEstimator::Expected, 1},
                             {"cpu ipbr expected, coarsest step 1", Method::Ipbr, IpbrEstimator::Expected, 1, 1.0},
                             {"cpu ipbr expected, coarsest step 1.5", Method::Ipbr, IpbrEstimator::Expected, 1, 1.5},
                             {"cpu ipbr stochastic N 1", Method::Ipbr, IpbrEstimator::Stochastic, 1},
                             {"cpu ipbr stochastic N 4", Method::Ipbr, IpbrEstimator::Stochastic, 4},
                             {"cpu ipbr stochastic N 16", Method::Ipbr, IpbrEstimator::Stochastic, 16},
                             {"cpu ipbr stochastic N to target", Method::Ipbr, IpbrEstimator::Stochastic, 0},
                             {"cpu opbr Lr 16", Method::Opbr, IpbrEstimator::Stochastic, 16}};

struct OpbrRate {
  const char* shading;
  std::int64_t particles;
  double generationSeconds, coldCpuSeconds;
  std::int64_t bytes;
  double projectionSeconds = 0.0;
  double projectionCpuSeconds = 0.0;
  double generationCpuSeconds = 0.0; // the cold frame's CPU time less a warm frame's
};

/// FNV-1a (64-bit) of an image's colour and depth bytes: equal hashes mean bit-identical frames,
/// which is how a change meant to keep the images is checked against the binary before it.
std::uint64_t imageHash(const Image& image) {
  std::uint64_t h = 14695981039346656037ull;
  auto add = [&](const void* data, std::size_t bytes) {
    const auto* p = static_cast<const unsigned char*>(data);
    for (std::size_t i = 0; i < bytes; ++i) h = (h ^ p[i]) * 1099511628211ull;
  };
  add(image.rgba.data(), image.rgba.size() * sizeof(float));
  add(image.depth.data(), image.depth.size() * sizeof(float));
  return h;
}

/// The reference image of the request's view, with its row of the table.
Image timeReference(BrickCache& cache, const FrameRequest& request, const char* shadingName) {
  const auto refStart = std::chrono::steady_clock::now();
  const double refCpu = processCpuSeconds();
  ReferenceStats refStats;
  Image reference = renderReference(cache, request.scene.step, request.scene.layers, {}, request.camera, request.settings.base, &refStats);
  std::printf("| reference (double) | %s | %.3f | - | %.3f | inf | %lld |\n", shadingName, seconds(refStart),
              processCpuSeconds() - refCpu, static_cast<long long>(refStats.samples));
  std::fflush(stdout);
  return reference;
}

/// One setting's row: a warm-up frame, then `repeats` timed ones of the same view.
/// The smallest N in 1, 2, 4, ..., 1024 whose stochastic image reaches `target` dB (1024 if none).
int ensemblesForTarget(CpuRenderer& renderer, FrameRequest request, const Image& reference, double target) {
  int n = 1;
  for (; n < 1024; n *= 2) {
    request.settings.ensembles = n;
    if (compareImages(renderer.render(request), reference).psnr >= target) break;
  }
  return n;
}

void timeSetting(CpuRenderer& renderer, FrameRequest request, const Setting& s, const char* shadingName,
                 const Image& reference, int repeats, double stochasticTarget, bool hashes, std::vector<OpbrRate>& opbrRates) {
  request.settings.method = s.method;
  request.settings.estimator = s.estimator;
  request.settings.ensembles = s.ensembles;
  renderer.setCoarsestExpectedStep(s.coarsestExpectedStep);
  std::string label = s.label;
  if (s.ensembles == 0) {
    if (reference.width == 0) return; // the target needs the reference
    request.settings.ensembles = ensemblesForTarget(renderer, request, reference, stochasticTarget);
    label = "cpu ipbr stochastic N " + std::to_string(request.settings.ensembles) + " (first to " +
            std::to_string(static_cast<int>(stochasticTarget)) + " dB)";
  }
  FrameStats stats;
  // Warm-up: makes the blocks (I-PBR) or the Lr particle sets (O-PBR) resident; later frames of
  // the same view reuse them, as a still camera or an orbit does.
  const double coldCpu = processCpuSeconds();
  Image image = renderer.render(request, &stats);
  if (s.method == Method::Opbr)
    opbrRates.push_back({shadingName, stats.particles, stats.generationSeconds, processCpuSeconds() - coldCpu,
                         stats.particleBytes});
  std::vector<double> times, cpuTimes;
  for (int r = 0; r < repeats; ++r) {
    const auto start = std::chrono::steady_clock::now();
    const double cpuStart = processCpuSeconds();
    image = renderer.render(request, &stats);
    times.push_back(seconds(start));
    cpuTimes.push_back(processCpuSeconds() - cpuStart);
  }
  const double psnr = reference.width > 0 ? compareImages(image, reference).psnr : NAN;
  std::printf("| %s | %s | %.4f | %.4f | %.4f | %.2f | %lld |\n", label.c_str(), shadingName, percentile(times, 0.5),
              percentile(times, 0.99), percentile(cpuTimes, 0.5), psnr,
              static_cast<long long>(s.method == Method::Opbr ? stats.particles : stats.samples));
  if (hashes) std::printf("image hash: %s, %s: %016llx\n", label.c_str(), shadingName, static_cast<unsigned long long>(imageHash(image)));
  if (s.method == Method::Opbr) {
    opbrRates.back().projectionSeconds = percentile(times, 0.5);
    opbrRates.back().projectionCpuSeconds = percentile(cpuTimes, 0.5);
    opbrRates.back().generationCpuSeconds = opbrRates.back().coldCpuSeconds - percentile(cpuTimes, 0.5);
  }
  std::fflush(stdout);
}

void printOpbrRates(const std::vector<OpbrRate>& opbrRates) {
  for (const OpbrRate& r : opbrRates) {
    std::printf("\nO-PBR %s: %lld particles in 16 sets (%.1f MB), ", r.shading, static_cast<long long>(r.particles),
                double(r.bytes) / 1e6);
    if (r.generationSeconds > 0.0)
      std::printf("generated in %.3f s (%.1f M particles/s), ", r.generationSeconds,
                  double(r.particles) / r.generationSeconds / 1e6);
    else
      std::printf("the sets of the frame before reused, ");
    std::printf("projected in %.4f s a frame (%.1f M particles/s)\n", r.projectionSeconds,
                double(r.particles) / r.projectionSeconds / 1e6);
    // On a machine shared with other work the wall time depends on the load; CPU seconds (all
    // threads) far less: the rates per CPU second, and what they make on 2 fully used cores.
    if (r.generationSeconds > 0.0 && r.generationCpuSeconds > 0.0)
      std::printf("  generation %.3f CPU s: %.1f M particles per CPU s (%.1f M/s on 2 cores)\n", r.generationCpuSeconds,
                  double(r.particles) / r.generationCpuSeconds / 1e6, 2.0 * double(r.particles) / r.generationCpuSeconds / 1e6);
    std::printf("  projection %.4f CPU s a frame: %.1f M particles per CPU s (%.1f M/s on 2 cores)\n",
                r.projectionCpuSeconds, double(r.particles) / r.projectionCpuSeconds / 1e6,
                2.0 * double(r.particles) / r.projectionCpuSeconds / 1e6);
  }
}

void run(const Options& o) {
  ZarrStore source(ensureStore(o.scene, o.store, o.dataDir, o.workDir));
  BrickCache cache(source, std::int64_t{1} << 30);
  const DatasetInfo& info = source.info();
  glm::dvec3 lo, hi;
  info.grid.worldBounds(lo, hi);
  const Camera camera = frameBox(lo, hi, 1.0);
  GpuMemoryAccount account("bench", std::int64_t{4} << 30);
  CpuRenderer renderer(account, o.threads, !o.noSimd);
  const SceneChoice choice = sceneChoice(o.scene, info);

  std::printf("%s %lldx%lldx%lld (step %lld), %dx%d, step 0.5, CPU termination %.3g, %d repeats, SIMD %s\n\n",
              o.scene.c_str(), static_cast<long long>(info.grid.dims[0]), static_cast<long long>(info.grid.dims[1]),
              static_cast<long long>(info.grid.dims[2]), static_cast<long long>(choice.step), o.size, o.size, o.termination, o.repeats,
              o.noSimd ? "off" : std::string(CpuRenderer::simdTarget()).c_str());
  std::printf("| renderer | shading | median s | p99 s | CPU s/frame | PSNR dB | samples/frame |\n"
              "|---|---|---|---|---|---|---|\n");
  Image references[2];
  std::vector<OpbrRate> opbrRates;
  for (int shaded = 0; shaded < 2; ++shaded) {
    const char* shadingName = shaded ? "shaded" : "unshaded";
    if (!listed(o.shadings, shadingName)) continue;
    FrameRequest request;
    request.scene.bricks = &cache;
    request.scene.step = choice.step;
    request.scene.layers = {{0, choice.tf}};
    request.camera = camera;
    request.settings.base.width = request.settings.base.height = o.size;
    request.settings.base.stepFraction = 0.5;
    request.settings.base.threads = o.threads;
    request.settings.base.shading.enabled = shaded != 0;
    if (!o.noReference || !o.exportDir.empty()) references[shaded] = timeReference(cache, request, shadingName);
    request.settings.base.terminationTransmittance = o.termination;
    for (const Setting& s : kSettings)
      if (o.only.empty() || std::string(s.label).find(o.only) != std::string::npos)
        timeSetting(renderer, request, s, shadingName, references[shaded], o.repeats, o.stochasticTarget, o.hashes, opbrRates);
  }
  printOpbrRates(opbrRates);
  if (!o.exportDir.empty()) {
    RenderSettings base;
    base.width = base.height = o.size;
    base.stepFraction = 0.5;
    exportPeer(o.exportDir, cache, choice, camera, base, references[0], references[1]);
    std::printf("\npeer files written to %s\n", o.exportDir.c_str());
  }
}

} // namespace

int main(int argc, char** argv) {
  CLI::App app{"CPU back end benchmark: frame time and PSNR against the reference"};
  Options o;
  app.add_option("--scene", o.scene, "ch2 (the brain MRI) or ocean (the temperature series, step 6)");
  app.add_option("--target", o.stochasticTarget, "PSNR (dB) the stochastic estimator's N is chosen to reach");
  app.add_option("--store", o.store, "A converted store of ch2 (apbr convert); default: converted into --work");
  app.add_option("--data", o.dataDir, "The shared datasets folder");
  app.add_option("--work", o.workDir, "Where the converted store is kept between runs");
  app.add_option("--size", o.size, "Square image side")->check(CLI::Range(16, 4096));
  app.add_option("--repeats", o.repeats, "Timed frames per setting (after one warm-up)")->check(CLI::Range(1, 1000));
  app.add_option("--threads", o.threads, "Worker threads (0: all cores)")->check(CLI::Range(0, 1024));
  app.add_option("--termination", o.termination, "The CPU renderer's transmittance threshold (the reference uses 1e-4)");
  app.add_option("--only", o.only, "Run only the settings whose label contains this (e.g. expected, 'N 16')");
  app.add_option("--shading", o.shadings, "unshaded, shaded or both (comma-separated)");
  app.add_flag("--no-reference", o.noReference, "Skip the reference render (no PSNR)");
  app.add_flag("--scalar", o.noSimd, "The scalar path only (no SIMD)");
  app.add_flag("--hashes", o.hashes, "Print an FNV-1a hash of each setting's last image (bit-identity checks)");
  app.add_option("--export-peer", o.exportDir, "Write the scene, voxels and reference images for bench/peer_vtk.sh");
  CLI11_PARSE(app, argc, argv);
  try {
    run(o);
  } catch (const std::exception& e) {
    std::fprintf(stderr, "apbr-bench-cpu: %s\n", e.what());
    return 1;
  }
  return 0;
}
