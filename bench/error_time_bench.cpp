// apbr-bench-error-time: the run-time-against-error suite of bench/suite.sh. Four parts, each
// written as a CSV into --out (bench/plot_suite.py turns them into tables and plots):
//   errors.csv       every renderer and setting on every scene and view: frame time (first,
//                    median, p99) and error (RMSE, PSNR) against the CPU reference of the same view
//   progressive.csv  AdaptiveRenderer with a still camera: error against elapsed time
//   scaling.csv      how frame time grows with voxels, particles, pixels, samples per ray, fields
//   skipping.csv     what empty-brick skipping, frustum culling and an unchanged frame save
// Nothing here asserts a time; figures are printed and written.
//
//   apbr-bench-error-time --out DIR [--parts errors,progressive,scaling,skipping] [--quick]
//                         [--size 128] [--setting-cap 20] [--repeats 3] [--scenes sample,brain,ocean]
//                         [--progressive-seconds 20] [--progressive-generation 10] [--data DIR] [--work DIR]
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/importers.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/particles.hpp"
#include "apbr/renderer/presets.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "apbr/renderer/synthetic_scene.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include "bench_datasets.hpp"
#include "bench_statistics.hpp"

#include <CLI/CLI.hpp>
#include <nlohmann/json.hpp>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <functional>
#include <sstream>

using namespace apbr::renderer;
namespace fs = std::filesystem;

namespace {

using apbr::bench::percentile;

using Clock = std::chrono::steady_clock;

double secondsSince(Clock::time_point start) {
  return std::chrono::duration<double>(Clock::now() - start).count();
}

/// Least-squares slope of log(y) against log(x): the exponent of a power law y ~ x^k.
double fittedExponent(const std::vector<double>& x, const std::vector<double>& y) {
  double sx = 0, sy = 0, sxx = 0, sxy = 0;
  int n = 0;
  for (std::size_t i = 0; i < x.size(); ++i) {
    if (!(x[i] > 0 && y[i] > 0)) continue;
    const double lx = std::log(x[i]), ly = std::log(y[i]);
    sx += lx, sy += ly, sxx += lx * lx, sxy += lx * ly, ++n;
  }
  const double d = n * sxx - sx * sx;
  return n >= 2 && d > 0 ? (n * sxy - sx * sy) / d : NAN;
}

/// A CSV text field, quoted (RFC 4180): notes hold commas.
std::string quoted(const std::string& text) {
  std::string out = "\"";
  for (char c : text) out += c == '"' ? std::string("\"\"") : std::string(1, c);
  return out + "\"";
}

std::vector<std::string> splitNames(const std::string& text) {
  std::vector<std::string> out;
  std::stringstream stream(text);
  std::string part;
  while (std::getline(stream, part, ',')) out.push_back(part);
  return out;
}

TransferFunction preset(const std::string& name, const FieldInfo& field, double dtRef) {
  return transferFunctionFromJson(nlohmann::json::parse(*transferFunctionPresetJson(name)), field.valueMin,
                                  field.valueMax, dtRef);
}

// ---------------------------------------------------------------------------------------------
// Scenes

struct Scene {
  std::string name;
  std::string description;
  std::int64_t step = 0;
  std::unique_ptr<ZarrStore> store;
  std::unique_ptr<BrickCache> cache;
  std::vector<FieldLayer> layers;
  std::vector<TriangleMesh> meshes;
};

Scene openScene(const std::string& name, const fs::path& work, const fs::path& data) {
  Scene scene;
  scene.name = name;
  const fs::path path = work / (name + ".zarr");
  std::vector<std::string> presets;
  if (name == "sample") {
    if (!fs::exists(path)) writeSyntheticScene(path, SynthOptions{}, StoreWriteOptions{});
    presets = {"rbc", "platelet"};
    scene.description = "apbr synth default: 256x64x64, rbc + platelet, vessel wall mesh (opacity 0.3)";
  } else if (name == "brain") {
    if (!fs::exists(path)) {
      ImportRequest request;
      request.out = path;
      request.fields = {{"ch2", {(data / "brain/ch2.nii.gz").string()}}, {"aal", {(data / "brain/aal.nii.gz").string()}}};
      request.meshes = {(data / "brain/simplify_brain.obj").string()};
      importDataset(request);
    }
    presets = {"mri-brain", "atlas-labels"};
    scene.description = "ch2 + aal 181x217x181, simplify_brain.obj (opacity 0.4)";
  } else if (name == "ocean") {
    if (!fs::exists(path)) {
      importDataset(apbr::bench::oceanImportRequest(data, path));
    }
    presets = {"ocean-temperature"};
    scene.step = 6;
    scene.description = "ocean temperature, 12 monthly steps (step 6 rendered), missing values masked";
  } else {
    throw RequestError("unknown scene '" + name + "' (sample, brain, ocean)");
  }
  scene.store = std::make_unique<ZarrStore>(path);
  scene.cache = std::make_unique<BrickCache>(*scene.store, std::int64_t{1} << 30);
  const auto& info = scene.store->info();
  const double dtRef = info.grid.smallestWorldSpacing();
  for (std::size_t f = 0; f < info.fields.size(); ++f) scene.layers.push_back({f, preset(presets[f], info.fields[f], dtRef)});
  for (std::size_t m = 0; m < info.meshes.size(); ++m) scene.meshes.push_back(scene.store->readMesh(m));
  return scene;
}

/// Full view: the whole volume framed (O-PBR territory: many voxels per pixel). Zoomed view: the
/// eye at 35% of the framing distance, so the view holds a part of the volume at a few pixels
/// per voxel (I-PBR territory).
Camera viewCamera(const DatasetInfo& info, const std::string& view) {
  glm::dvec3 lo, hi;
  info.grid.worldBounds(lo, hi);
  Camera camera = frameBox(lo, hi, 1.0);
  if (view == "zoom") {
    const double radius = 0.5 * glm::length(hi - lo);
    camera.eye = camera.target + 0.35 * (camera.eye - camera.target);
    const double distance = glm::length(camera.eye - camera.target);
    camera.nearPlane = std::max(1e-3 * distance, 0.5 * (distance - radius));
    camera.validate();
  }
  return camera;
}

// ---------------------------------------------------------------------------------------------
// Part 1: errors

struct Timed {
  double first = 0.0;
  std::vector<double> times;
  ImageDifference error;
  GpuRenderStats stats;
};

/// One warm-up frame (its image is the one compared: particle generation or brick upload and
/// shader compilation land in `first`), then `repeats` timed frames of the same view; only one
/// when the warm-up alone took more than a second, so that a slow setting does not eat the budget.
Timed timeSetting(GpuRenderer& renderer, Scene& scene, const Camera& camera, GpuRenderSettings s,
                  const Image& reference, int repeats) {
  Timed out;
  for (int r = 0; r <= repeats; ++r) {
    s.frame = static_cast<std::uint32_t>(r);
    const auto start = Clock::now();
    const Image image = renderer.render(*scene.cache, scene.step, scene.layers, scene.meshes, camera, s, &out.stats);
    const double seconds = secondsSince(start);
    if (r == 0) {
      out.first = seconds;
      out.error = compareImages(image, reference);
      if (seconds > 1.0) repeats = std::min(repeats, 1);
    } else {
      out.times.push_back(seconds);
    }
  }
  return out;
}

struct Options {
  fs::path out, data, work;
  bool quick = false;
  int size = 128;
  /// Seconds one setting may take (warm-up and timed frames): a sweep stops before a setting
  /// predicted (from the previous one, cost proportional to the ensembles) to pass it.
  double settingCap = 20.0;
  /// Seconds of O-PBR particle generation a progressive run may spend on its Lr sets.
  double progressiveGeneration = 10.0;
  int repeats = 3;
  double progressiveSeconds = 20.0;
};

void runErrors(const Options& o, GpuRenderer& renderer, std::vector<Scene>& scenes) {
  std::ofstream csv(o.out / "errors.csv");
  csv << "scene,view,renderer,estimator,radius_factor,radius,ensembles,size,first_s,median_s,p99_s,timed_frames,"
         "rmse,psnr_db,particles,particle_cap\n";
  const std::vector<int> lrs = o.quick ? std::vector<int>{1, 4, 16} : std::vector<int>{1, 4, 16, 64, 256};
  const std::vector<double> radiusFactors = o.quick ? std::vector<double>{1.0} : std::vector<double>{0.5, 1.0, 2.0};
  const std::vector<int> ns = o.quick ? std::vector<int>{1, 4, 16} : std::vector<int>{1, 4, 16, 64, 256, 1024};
  std::printf("| scene | view | setting | first s | median s | p99 s | RMSE | PSNR dB | particles |\n");
  std::printf("| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: |\n");
  for (auto& scene : scenes) {
    const auto& info = scene.store->info();
    for (const std::string view : {"full", "zoom"}) {
      const Camera camera = viewCamera(info, view);
      RenderSettings base;
      base.width = base.height = o.size;
      ReferenceStats referenceStats;
      const auto refStart = Clock::now();
      const Image reference = renderReference(*scene.cache, scene.step, scene.layers, scene.meshes, camera, base, &referenceStats);
      const double refSeconds = secondsSince(refStart);
      csv << scene.name << ',' << view << ",reference,,,,1," << o.size << ',' << refSeconds << ',' << refSeconds << ','
          << refSeconds << ",1,0,inf,,\n";
      std::printf("| %s | %s | reference | %.3f | %.3f | %.3f | 0 | inf | |\n", scene.name.c_str(), view.c_str(), refSeconds,
                  refSeconds, refSeconds);
      const double defaultRadius = defaultParticleRadius(camera, o.size, o.size, info.grid);

      auto row = [&](const std::string& label, const char* rendererName, const char* estimator, double factor,
                     double radius, int n, const Timed& t) {
        const double median = t.times.empty() ? t.first : percentile(t.times, 0.5);
        const double p99 = t.times.empty() ? t.first : percentile(t.times, 0.99);
        csv << scene.name << ',' << view << ',' << rendererName << ',' << estimator << ',';
        if (factor > 0) csv << factor << ',' << radius;
        else csv << ',';
        csv << ',' << n << ',' << o.size << ',' << t.first << ',' << median << ',' << p99 << ',' << t.times.size() << ','
            << t.error.rmse << ',' << t.error.psnr << ',';
        if (factor > 0) csv << t.stats.particles << ',' << (t.stats.particleCapReached ? 1 : 0);
        else csv << ',';
        csv << '\n';
        csv.flush();
        std::printf("| %s | %s | %s | %.3f | %.3f | %.3f | %.4f | %.2f | %lld |\n", scene.name.c_str(), view.c_str(),
                    label.c_str(), t.first, median, p99, t.error.rmse, t.error.psnr, (long long)t.stats.particles);
        std::fflush(stdout);
        // What the setting cost in all, to predict the next one of its sweep.
        return t.first + median * double(t.times.size());
      };

      for (double factor : radiusFactors) {
        for (std::size_t i = 0; i < lrs.size(); ++i) {
          const int lr = lrs[i];
          GpuRenderSettings s;
          s.base = base;
          s.method = GpuMethod::Opbr;
          s.ensembles = lr;
          s.particles.radius = factor * defaultRadius;
          const Timed t = timeSetting(renderer, scene, camera, s, reference, o.repeats);
          char label[96];
          std::snprintf(label, sizeof label, "O-PBR r x%.2g Lr %d", factor, lr);
          // A sweep stops where its next setting would pass the cap: the cost grows with Lr (each
          // set is generated anew: the first frame visits every cell of the occupied bricks Lr times).
          const double next = i + 1 < lrs.size() ? double(lrs[i + 1]) / lr : 0.0;
          if (row(label, "opbr", "", factor, s.particles.radius, lr, t) * next > o.settingCap) break;
        }
      }
      for (const auto estimator : {IpbrEstimator::Stochastic, IpbrEstimator::Expected}) {
        const char* name = estimator == IpbrEstimator::Stochastic ? "stochastic" : "expected";
        for (std::size_t i = 0; i < ns.size(); ++i) {
          const int n = ns[i];
          GpuRenderSettings s;
          s.base = base;
          s.method = GpuMethod::Ipbr;
          s.ensembles = n;
          s.estimator = estimator;
          const Timed t = timeSetting(renderer, scene, camera, s, reference, o.repeats);
          const double next = i + 1 < ns.size() ? double(ns[i + 1]) / n : 0.0;
          if (row(std::string("I-PBR ") + name + " N " + std::to_string(n), "ipbr", name, 0.0, 0.0, n, t) * next > o.settingCap)
            break;
        }
      }
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Part 2: progressive refinement, still camera

void runProgressive(const Options& o, GpuContext& context, GpuMemoryAccount& account, std::vector<Scene>& scenes) {
  std::ofstream csv(o.out / "progressive.csv");
  csv << "scene,view,mode,lr,frame,elapsed_s,frame_s,method,ensembles,rmse,psnr_db,refined,unchanged\n";
  for (auto& scene : scenes) {
    const auto& info = scene.store->info();
    for (const std::string view : {"full", "zoom"}) {
      const Camera camera = viewCamera(info, view);
      RenderSettings base;
      base.width = base.height = o.size;
      const Image reference = renderReference(*scene.cache, scene.step, scene.layers, scene.meshes, camera, base);
      // AdaptiveRenderer generates all Lr O-PBR sets in its first O-PBR frame, so Lr is what the
      // generation budget allows at the cost of one set (measured here, the set cached after).
      GpuRenderer probe(context, account);
      GpuRenderSettings one;
      one.base = base;
      one.method = GpuMethod::Opbr;
      one.ensembles = 1;
      GpuRenderStats probeStats;
      probe.render(*scene.cache, scene.step, scene.layers, scene.meshes, camera, one, &probeStats);
      const int target = o.quick ? 16 : 256;
      const int affordable = static_cast<int>(o.progressiveGeneration / std::max(probeStats.generationSeconds, 1e-3));
      const int lr = std::clamp(affordable, 1, target);
      for (const auto mode : {ModeRequest::Opbr, ModeRequest::Ipbr, ModeRequest::Auto}) {
        const char* modeName = mode == ModeRequest::Opbr ? "opbr" : mode == ModeRequest::Ipbr ? "ipbr" : "auto";
        AdaptiveRendererSettings settings;
        settings.refinement.targetEnsembles = target;
        AdaptiveRenderer adaptive(context, account, *scene.cache, settings);
        AdaptiveFrameRequest request;
        request.camera = camera;
        request.step = scene.step;
        request.layers = scene.layers;
        request.meshes = scene.meshes;
        request.render.base = base;
        // Lr: O-PBR refines up to it. Forced I-PBR shows O-PBR only while its bricks stream: one set.
        request.render.ensembles = mode == ModeRequest::Ipbr ? 1 : lr;
        request.mode = mode;
        const auto start = Clock::now();
        double last = 0.0;
        for (int frame = 0; frame < 4096; ++frame) {
          AdaptiveFrameStats stats;
          const auto frameStart = Clock::now();
          const Image image = adaptive.frame(request, secondsSince(start), &stats);
          const double frameSeconds = secondsSince(frameStart);
          const double elapsed = secondsSince(start);
          const ImageDifference error = compareImages(image, reference);
          csv << scene.name << ',' << view << ',' << modeName << ',' << request.render.ensembles << ',' << frame << ',' << elapsed << ',' << frameSeconds << ','
              << (stats.method == GpuMethod::Opbr ? "opbr" : "ipbr") << ',' << stats.ensembles << ',' << error.rmse << ','
              << error.psnr << ',' << (stats.refined ? 1 : 0) << ',' << (stats.unchanged ? 1 : 0) << '\n';
          last = error.psnr;
          // A forced I-PBR run shows refined O-PBR frames (one set) while its bricks stream: it
          // is done only once I-PBR renders, or its switch failed and nothing is pending.
          const bool waiting = mode == ModeRequest::Ipbr && stats.method != GpuMethod::Ipbr && stats.preparing.has_value();
          if (((stats.refined || stats.unchanged) && !waiting) || elapsed > o.progressiveSeconds) {
            std::printf("progressive %s %s %s (Lr %d): %d frames, %d ensembles, %.2f s, PSNR %.2f dB%s\n",
                        scene.name.c_str(), view.c_str(), modeName, request.render.ensembles, frame + 1, stats.ensembles,
                        elapsed, last, stats.refined ? "" : " (time budget reached before the target)");
            break;
          }
        }
        csv.flush();
        std::fflush(stdout);
      }
    }
  }
}

// ---------------------------------------------------------------------------------------------
// Parts 3 and 4 run on generated volumes in a fixed world box, so that changing the resolution
// changes the voxel count and nothing else (the same optical content, the same particle count).

struct Generated {
  std::unique_ptr<MemoryDataset> data;
  std::unique_ptr<BrickCache> cache;
  std::vector<FieldLayer> layers;
};

/// `fields` fields on an edge^3 grid spanning the world box [0, 1]^3, each a sum of Gaussian
/// blobs (shifted per field); the TF's dtRef is fixed in world units (1/64), so its optics do not
/// depend on the resolution. `sparse`: six small blobs, most bricks empty.
Generated generatedVolume(std::int64_t edge, int fields, std::int64_t brickSize, bool sparse, double alphaFloor = 0.0) {
  DatasetInfo info;
  info.name = "generated";
  info.grid.dims = {edge, edge, edge};
  info.grid.spacing = glm::dvec3(1.0 / double(edge));
  info.grid.origin = glm::dvec3(0.5 / double(edge)); // voxel centres at (i + 0.5) / edge
  info.brickSize = brickSize;
  for (int f = 0; f < fields; ++f) info.fields.push_back({"f" + std::to_string(f), ScalarType::Float32, 0.0, 1.0, {}, ""});
  Generated g;
  g.data = std::make_unique<MemoryDataset>(info);
  std::vector<glm::dvec3> centres;
  double width = 0.0;
  if (sparse) {
    centres = {{0.2, 0.2, 0.2}, {0.8, 0.2, 0.3}, {0.5, 0.5, 0.5}, {0.2, 0.8, 0.7}, {0.8, 0.8, 0.8}, {0.5, 0.2, 0.8}};
    width = 0.015;
  } else {
    centres = {{0.35, 0.4, 0.45}, {0.65, 0.55, 0.5}, {0.5, 0.6, 0.35}};
    width = 0.15;
  }
  for (int f = 0; f < fields; ++f) {
    const glm::dvec3 shift(0.03 * f, -0.02 * f, 0.01 * f);
    auto voxels = g.data->voxels(static_cast<std::size_t>(f), 0);
    auto* values = reinterpret_cast<float*>(voxels.data());
    std::size_t i = 0;
    for (std::int64_t z = 0; z < edge; ++z)
      for (std::int64_t y = 0; y < edge; ++y)
        for (std::int64_t x = 0; x < edge; ++x, ++i) {
          const glm::dvec3 p = (glm::dvec3(double(x), double(y), double(z)) + 0.5) / double(edge);
          double v = 0.0;
          for (const auto& c : centres) {
            const glm::dvec3 d = p - c - shift;
            v += std::exp(-glm::dot(d, d) / (2.0 * width * width));
          }
          // Sparse: exactly zero beyond 3.5 widths, so bricks away from the blobs are empty.
          values[i] = static_cast<float>(sparse && v < 2e-3 ? 0.0 : std::min(v, 1.0));
          // (exp(-3.5^2 / 2) = 2.2e-3: the cut is at about 3.5 widths, 6.7 voxels at 128^3.)
        }
  }
  g.data->updateValueRanges();
  g.cache = std::make_unique<BrickCache>(*g.data, std::int64_t{2} << 30);
  for (int f = 0; f < fields; ++f) {
    const glm::dvec3 colour = f % 2 ? glm::dvec3(0.3, 0.6, 1.0) : glm::dvec3(1.0, 0.5, 0.2);
    // alphaFloor > 0 makes every brick occupied (nothing to skip) while changing pixels by ~alphaFloor.
    g.layers.push_back({static_cast<std::size_t>(f),
                        TransferFunction({{0.0, colour}, {1.0, glm::dvec3(1.0)}},
                                         {{0.0, alphaFloor}, {0.1, alphaFloor}, {1.0, 0.25}}, 1.0 / 64.0)});
  }
  return g;
}

Camera generatedCamera(bool zoom = false) {
  Camera c = frameBox(glm::dvec3(0.0), glm::dvec3(1.0), 1.0);
  if (zoom) {
    c.target = glm::dvec3(0.5);
    c.eye = c.target + 0.25 * (c.eye - c.target);
    c.nearPlane = 1e-3;
  }
  return c;
}

struct Measure {
  double first = 0.0;
  double median = 0.0;
  GpuRenderStats stats;
};

Measure measure(GpuRenderer& renderer, Generated& g, const Camera& camera, GpuRenderSettings s, int repeats) {
  Measure m;
  std::vector<double> times;
  for (int r = 0; r <= repeats; ++r) {
    s.frame = static_cast<std::uint32_t>(r);
    const auto start = Clock::now();
    renderer.render(*g.cache, 0, g.layers, {}, camera, s, &m.stats);
    const double seconds = secondsSince(start);
    if (r == 0) m.first = seconds;
    else times.push_back(seconds);
  }
  m.median = percentile(times, 0.5);
  return m;
}

/// The scaling experiments' CSV and summary lines: one row per point, one fitted exponent per curve.
struct ScalingReport {
  std::ofstream csv;
  void operator()(const std::string& experiment, const std::string& rendererName, const std::string& xName,
                  const std::vector<double>& xs, const std::vector<double>& ys, const std::vector<double>& firsts,
                  const std::vector<std::int64_t>& particles, const std::string& note) {
    for (std::size_t i = 0; i < xs.size(); ++i)
      csv << quoted(experiment) << ',' << rendererName << ',' << xName << ',' << xs[i] << ',' << firsts[i] << ',' << ys[i]
          << ',' << particles[i] << ',' << quoted(note) << '\n';
    csv.flush();
    char line[256];
    std::snprintf(line, sizeof line, "%-34s %-6s time ~ %s^%.2f (first frame ~ %s^%.2f)  %s", experiment.c_str(),
                  rendererName.c_str(), xName.c_str(), fittedExponent(xs, ys), xName.c_str(), fittedExponent(xs, firsts),
                  note.c_str());
    std::printf("%s\n", line);
    std::fflush(stdout);
  }
};

/// Time against the voxel count (both methods, fixed particles).
void scaleWithVoxels(const Options& o, GpuRenderer& renderer, const Camera& camera, double radius, int repeats,
                     ScalingReport& report) {
  const int size = o.size;
  const std::vector<std::int64_t> edges = o.quick ? std::vector<std::int64_t>{16, 32} : std::vector<std::int64_t>{24, 32, 48, 64, 96, 128};
  {
    std::vector<double> xs, opbr, opbrFirst, ipbr, ipbrFirst;
    std::vector<std::int64_t> np, ni;
    for (auto edge : edges) {
      Generated g = generatedVolume(edge, 1, 32, false);
      GpuRenderSettings s;
      s.base.width = s.base.height = size;
      s.method = GpuMethod::Opbr;
      s.ensembles = 4;
      s.particles.radius = radius;
      const Measure mo = measure(renderer, g, camera, s, repeats);
      s.method = GpuMethod::Ipbr;
      s.ensembles = 4;
      const Measure mi = measure(renderer, g, camera, s, repeats);
      xs.push_back(double(edge * edge * edge));
      opbr.push_back(mo.median), opbrFirst.push_back(mo.first), np.push_back(mo.stats.particles);
      ipbr.push_back(mi.median), ipbrFirst.push_back(mi.first), ni.push_back(0);
    }
    report("time vs voxels (fixed particles)", "opbr", "voxels", xs, opbr, opbrFirst, np,
           "Lr 4; first frame includes generation, which visits every cell");
    report("time vs voxels", "ipbr", "voxels", xs, ipbr, ipbrFirst, ni, "N 4; step 0.5 voxel, so samples grow as edge");
  }
}

/// O-PBR's time against its particle count: more sets, then smaller particles.
void scaleWithParticles(const Options& o, GpuRenderer& renderer, Generated& g, const Camera& camera,
                        double radius, int repeats, ScalingReport& report) {
  const int size = o.size;
  {
    std::vector<double> xs, ys, firsts;
    std::vector<std::int64_t> np;
    for (int lr : o.quick ? std::vector<int>{1, 4} : std::vector<int>{1, 2, 4, 8, 16, 32, 64}) {
      GpuRenderSettings s;
      s.base.width = s.base.height = size;
      s.method = GpuMethod::Opbr;
      s.ensembles = lr;
      s.particles.radius = radius;
      const Measure m = measure(renderer, g, camera, s, repeats);
      xs.push_back(double(m.stats.particles)), ys.push_back(m.median), firsts.push_back(m.first), np.push_back(m.stats.particles);
    }
    report("time vs particles (Lr sets)", "opbr", "particles", xs, ys, firsts, np, "Lr 1..64 at a fixed radius");
  }
  {
    std::vector<double> xs, ys, firsts;
    std::vector<std::int64_t> np;
    for (double f : o.quick ? std::vector<double>{1.0, 0.5} : std::vector<double>{2.0, 1.41, 1.0, 0.71, 0.5}) {
      GpuRenderSettings s;
      s.base.width = s.base.height = size;
      s.method = GpuMethod::Opbr;
      s.ensembles = 1;
      s.particles.radius = f * radius;
      const Measure m = measure(renderer, g, camera, s, repeats);
      xs.push_back(double(m.stats.particles)), ys.push_back(m.median), firsts.push_back(m.first), np.push_back(m.stats.particles);
    }
    report("time vs particles (radius)", "opbr", "particles", xs, ys, firsts, np,
           "Lr 1, radius 2..0.5 x (smaller particles: more of them, fewer pixels each)");
  }
}

/// Time against the pixels, the samples per ray and the fused fields.
void scaleWithPixelsSamplesAndFields(const Options& o, GpuRenderer& renderer, Generated& g,
                                     const Camera& camera, double radius, int repeats, ScalingReport& report) {
  const int size = o.size;
  {
    std::vector<double> xs, yo, fo, yi, fi;
    std::vector<std::int64_t> np, ni;
    for (int side : o.quick ? std::vector<int>{32, 64} : std::vector<int>{32, 64, 128, 256}) {
      GpuRenderSettings s;
      s.base.width = s.base.height = side;
      s.method = GpuMethod::Opbr;
      s.ensembles = 4;
      s.particles.radius = radius;
      const Measure mo = measure(renderer, g, camera, s, repeats);
      s.method = GpuMethod::Ipbr;
      const Measure mi = measure(renderer, g, camera, s, repeats);
      xs.push_back(double(side) * side);
      yo.push_back(mo.median), fo.push_back(mo.first), np.push_back(mo.stats.particles);
      yi.push_back(mi.median), fi.push_back(mi.first), ni.push_back(0);
    }
    report("time vs pixels", "opbr", "pixels", xs, yo, fo, np, "Lr 4, fixed radius and particles");
    report("time vs pixels", "ipbr", "pixels", xs, yi, fi, ni, "N 4");
  }
  {
    std::vector<double> xs, ys, firsts;
    std::vector<std::int64_t> ni;
    for (double fraction : o.quick ? std::vector<double>{1.0, 0.5} : std::vector<double>{2.0, 1.0, 0.5, 0.25, 0.125}) {
      GpuRenderSettings s;
      s.base.width = s.base.height = size;
      s.base.stepFraction = fraction;
      s.method = GpuMethod::Ipbr;
      s.ensembles = 4;
      const Measure m = measure(renderer, g, camera, s, repeats);
      xs.push_back(1.0 / fraction), ys.push_back(m.median), firsts.push_back(m.first), ni.push_back(0);
    }
    report("time vs samples per ray", "ipbr", "samples_per_voxel", xs, ys, firsts, ni, "N 4, step 2..1/8 voxel");
  }
  {
    std::vector<double> xs, yo, fo, yi, fi;
    std::vector<std::int64_t> np, ni;
    for (int fields : o.quick ? std::vector<int>{1, 2} : std::vector<int>{1, 2, 4, 8}) {
      Generated gf = generatedVolume(o.quick ? 32 : 64, fields, 32, false);
      GpuRenderSettings s;
      s.base.width = s.base.height = size;
      s.method = GpuMethod::Opbr;
      s.ensembles = 4;
      s.particles.radius = radius;
      const Measure mo = measure(renderer, gf, camera, s, repeats);
      s.method = GpuMethod::Ipbr;
      const Measure mi = measure(renderer, gf, camera, s, repeats);
      xs.push_back(fields);
      yo.push_back(mo.median), fo.push_back(mo.first), np.push_back(mo.stats.particles);
      yi.push_back(mi.median), fi.push_back(mi.first), ni.push_back(0);
    }
    report("time vs fields", "opbr", "fields", xs, yo, fo, np, "Lr 4; particles grow with the fields");
    report("time vs fields", "ipbr", "fields", xs, yi, fi, ni, "N 4");
  }
}

void runScaling(const Options& o, GpuRenderer& renderer) {
  ScalingReport report{std::ofstream(o.out / "scaling.csv")};
  report.csv << "experiment,renderer,x_name,x,first_s,median_s,particles,note\n";
  const int repeats = o.quick ? 1 : 3;
  const Camera camera = generatedCamera();
  // A fixed radius for everything below: one pixel's footprint of the 64^3 volume at `size`.
  const double radius = defaultParticleRadius(camera, o.size, o.size, generatedVolume(8, 1, 8, false).data->info().grid);
  scaleWithVoxels(o, renderer, camera, radius, repeats, report);
  Generated g = generatedVolume(o.quick ? 32 : 64, 1, 32, false);
  scaleWithParticles(o, renderer, g, camera, radius, repeats, report);
  scaleWithPixelsSamplesAndFields(o, renderer, g, camera, radius, repeats, report);
}

void runSkipping(const Options& o, GpuContext& context, GpuMemoryAccount& account, GpuRenderer& renderer) {
  std::ofstream csv(o.out / "skipping.csv");
  csv << "what,with_skip,without_skip,unit,saving,note\n";
  auto line = [&](const std::string& what, double with, double without, const std::string& unit, const std::string& note) {
    const double saving = without > 0 ? 1.0 - with / without : NAN;
    csv << quoted(what) << ',' << with << ',' << without << ',' << unit << ',' << saving << ',' << quoted(note) << '\n';
    csv.flush();
    std::printf("%-44s %12.4g vs %12.4g %-8s saving %5.1f%%  %s\n", what.c_str(), with, without, unit.c_str(), 100.0 * saving,
                note.c_str());
    std::fflush(stdout);
  };
  const std::int64_t edge = o.quick ? 64 : 128;
  const int size = o.size;
  Generated sparse = generatedVolume(edge, 1, 8, true);
  // The same volume with a TF floor of alpha 1e-9: every brick occupied, so nothing is skipped,
  // and the image changes by about 1e-9 per sample.
  Generated dense = generatedVolume(edge, 1, 8, true, 1e-9);
  const Camera camera = generatedCamera();
  {
    const BrickOccupancy occupancy(*sparse.data, 0, sparse.layers);
    const double bricks = double(occupancy.grid().count());
    line("bricks occupied (empty-brick rule)", double(occupancy.occupiedCount()), bricks, "bricks",
         std::to_string(edge) + "^3 sparse blobs, bricks of 8");
  }
  {
    RenderSettings base;
    base.width = base.height = size;
    ReferenceStats on, off;
    renderReference(*sparse.cache, 0, sparse.layers, {}, camera, base, &on);
    base.skipEmptyBricks = false;
    renderReference(*sparse.cache, 0, sparse.layers, {}, camera, base, &off);
    line("reference: samples evaluated", double(on.samples), double(off.samples), "samples",
         "skipped fraction " + std::to_string(double(on.skippedSamples) / double(on.samples + on.skippedSamples)));
    line("reference: frame time", on.seconds, off.seconds, "s", "skipEmptyBricks on / off (bit-identical images)");
  }
  {
    GpuRenderSettings s;
    s.base.width = s.base.height = size;
    s.method = GpuMethod::Ipbr;
    s.ensembles = 4;
    const int repeats = o.quick ? 1 : 3;
    // Two rounds, the second one counted: the first I-PBR frames after other work also pay for
    // (re)allocating the atlas textures, which is not what skipping saves.
    Measure mOn, mOff;
    for (int round = 0; round < 2; ++round) {
      mOn = measure(renderer, sparse, camera, s, repeats);
      mOff = measure(renderer, dense, camera, s, repeats);
    }
    line("I-PBR: resident bricks", double(mOn.stats.residentBricks), double(mOff.stats.residentBricks), "bricks",
         "empty bricks never uploaded");
    line("I-PBR: brick bytes", double(mOn.stats.brickBytes), double(mOff.stats.brickBytes), "bytes", "");
    line("I-PBR: first frame (upload)", mOn.first, mOff.first, "s", "N 4");
    line("I-PBR: frame time", mOn.median, mOff.median, "s", "N 4; empty bricks' rays skip them");
    s.method = GpuMethod::Opbr;
    s.ensembles = 1;
    s.particles.radius = defaultParticleRadius(camera, size, size, sparse.data->info().grid);
    Measure gOn, gOff;
    for (int round = 0; round < 2; ++round) {
      s.seed = static_cast<std::uint32_t>(100 + round); // a new seed: the sets are generated again
      gOn = measure(renderer, sparse, camera, s, repeats);
      gOff = measure(renderer, dense, camera, s, repeats);
    }
    line("O-PBR: generation (first frame)", gOn.first, gOff.first, "s", "Lr 1; cells of empty bricks never visited");
  }
  {
    // Frustum culling: a zoomed view of the dense-lattice volume sees a fraction of its bricks.
    Generated g = generatedVolume(edge, 1, 16, false);
    const BrickOccupancy occupancy(*g.data, 0, g.layers);
    const Camera zoom = generatedCamera(true);
    const FrustumQuery full(camera, size, size, g.data->info().grid), near(zoom, size, size, g.data->info().grid);
    const auto fullBricks = full.visibleBricks(occupancy).size(), zoomBricks = near.visibleBricks(occupancy).size();
    line("frustum: visible occupied bricks, zoomed", double(zoomBricks), double(occupancy.occupiedCount()), "bricks",
         "full view sees " + std::to_string(fullBricks));
    const ResidencyEstimate eZoom = estimateResidency(g.data->info(), g.layers, occupancy, near, account);
    const ResidencyEstimate eFull = estimateResidency(g.data->info(), g.layers, occupancy, full, account);
    line("frustum: S_D, zoomed vs full view", double(eZoom.dataBytes), double(eFull.dataBytes), "bytes", "");
    // No time here: the public API cannot render one view without culling, and two views'
    // first frames differ by their own ray work as much as by the upload (measured: the zoomed
    // view's first frame is the slower one, every pixel's ray crossing the volume).
  }
  {
    // An unchanged frame: once refined, AdaptiveRenderer returns the same image without work.
    Generated g = generatedVolume(o.quick ? 32 : 64, 1, 16, false);
    AdaptiveRendererSettings settings;
    settings.refinement.targetEnsembles = 8;
    AdaptiveRenderer adaptive(context, account, *g.cache, settings);
    AdaptiveFrameRequest request;
    request.camera = camera;
    request.layers = g.layers;
    request.render.base.width = request.render.base.height = size;
    request.render.ensembles = 8;
    request.mode = ModeRequest::Ipbr;
    const auto start = Clock::now();
    std::vector<double> rendered, unchanged;
    for (int frame = 0; frame < 400 && unchanged.size() < 50; ++frame) {
      AdaptiveFrameStats stats;
      const auto t = Clock::now();
      adaptive.frame(request, secondsSince(start), &stats);
      (stats.unchanged ? unchanged : rendered).push_back(secondsSince(t));
    }
    line("unchanged frame: cost", percentile(unchanged, 0.5), percentile(rendered, 0.5), "s",
         std::to_string(unchanged.size()) + " unchanged frames vs median rendered refinement frame");
  }
}

} // namespace

int main(int argc, char** argv) {
  CLI::App app{"APBR run time against error: errors, progressive refinement, scaling, skipping"};
  Options o;
  std::string out, parts = "errors,progressive,scaling,skipping", sceneNames = "sample,brain,ocean";
  std::string data = "../shared/data", work = (fs::temp_directory_path() / "apbr-bench").string();
  app.add_option("--out", out, "Results folder (CSV files)")->required();
  app.add_option("--parts", parts, "errors, progressive, scaling, skipping");
  app.add_option("--scenes", sceneNames, "sample, brain, ocean");
  app.add_flag("--quick", o.quick, "A smoke run: few settings, small volumes");
  app.add_option("--size", o.size, "Square image side")->check(CLI::Range(8, 4096));
  app.add_option("--setting-cap", o.settingCap, "A sweep stops before a setting predicted to take longer (s)")
      ->check(CLI::PositiveNumber);
  app.add_option("--progressive-generation", o.progressiveGeneration,
                 "Particle generation budget of a progressive O-PBR run (s): it bounds Lr")
      ->check(CLI::PositiveNumber);
  app.add_option("--repeats", o.repeats, "Timed frames per setting after the warm-up")->check(CLI::Range(0, 100));
  app.add_option("--progressive-seconds", o.progressiveSeconds, "Time budget of one refinement run (s)")->check(CLI::PositiveNumber);
  app.add_option("--data", data, "The shared datasets folder");
  app.add_option("--work", work, "Where converted stores are kept between runs");
  CLI11_PARSE(app, argc, argv);
  try {
    o.out = out, o.data = data, o.work = work;
    fs::create_directories(o.out);
    fs::create_directories(o.work);
    GpuContext context;
    GpuMemoryAccount account("bench", std::int64_t{8} << 30);
    GpuRenderer renderer(context, account);
    {
      std::ofstream meta(o.out / "meta.txt");
      meta << "gl_renderer: " << context.info().renderer << "\ngl_version: " << context.info().version << "\nsize: " << o.size
           << "x" << o.size << "\nquick: " << (o.quick ? 1 : 0) << "\nsetting_cap_s: " << o.settingCap << "\nrepeats: " << o.repeats
           << "\n";
    }
    std::printf("GL renderer: %s (%s); images %dx%d\n\n", context.info().renderer.c_str(), context.info().version.c_str(),
                o.size, o.size);
    const auto wanted = splitNames(parts);
    auto has = [&](const char* part) { return std::find(wanted.begin(), wanted.end(), part) != wanted.end(); };
    for (const auto& p : wanted)
      if (p != "errors" && p != "progressive" && p != "scaling" && p != "skipping")
        throw RequestError("unknown part '" + p + "' (errors, progressive, scaling, skipping)");
    {
      // Compile every program once, so that no measured first frame includes shader compilation.
      Generated g = generatedVolume(8, 1, 8, false);
      GpuRenderSettings s;
      s.base.width = s.base.height = 8;
      for (const auto method : {GpuMethod::Opbr, GpuMethod::Ipbr})
        for (const auto estimator : {IpbrEstimator::Stochastic, IpbrEstimator::Expected}) {
          s.method = method, s.estimator = estimator, s.ensembles = 1;
          renderer.render(*g.cache, 0, g.layers, {}, generatedCamera(), s);
        }
    }
    if (o.quick && app.count("--scenes") == 0) sceneNames = "sample"; // the smoke run: one scene
    std::vector<Scene> scenes;
    if (has("errors") || has("progressive")) {
      std::ofstream sceneList(o.out / "scenes.txt");
      for (const auto& name : splitNames(sceneNames)) {
        scenes.push_back(openScene(name, o.work, o.data));
        sceneList << name << ": " << scenes.back().description << "\n";
      }
    }
    if (has("errors")) runErrors(o, renderer, scenes);
    if (has("progressive")) {
      std::printf("\n");
      runProgressive(o, context, account, scenes);
    }
    if (has("scaling")) {
      std::printf("\nScaling (fitted exponents, least squares on log-log):\n");
      runScaling(o, renderer);
    }
    if (has("skipping")) {
      std::printf("\nSkipping (with vs without):\n");
      runSkipping(o, context, account, renderer);
    }
    std::printf("\nCSV files: %s\n", fs::absolute(o.out).c_str());
  } catch (const std::exception& e) {
    std::fprintf(stderr, "apbr-bench-error-time: error: %s\n", e.what());
    return 1;
  }
  return 0;
}
