// apbr render --renderer reference|opbr|ipbr --dataset STORE [--step T] [--camera C.json]
//             [--tf TF]... [--size WxH] [--mesh FILE]... --out F.png|F.exr
//             [--script PATH.json --out DIR]   (a camera path: numbered frames in DIR)
#include "cli_support.hpp"

#include "apbr/renderer/backend_choice.hpp"
#include "apbr/renderer/camera_path.hpp"
#include "apbr/renderer/cpu_renderer.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/level_of_detail.hpp"
#include "apbr/renderer/particle_radius.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "apbr/renderer/renderer.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <sstream>

namespace apbr::cli {

namespace {

struct RenderOptions {
  std::string renderer = "reference";
  std::string dataset;
  std::int64_t step = 0;
  std::string camera;
  std::vector<std::string> tfs;
  std::string size = "512x512";
  std::string out;
  double stepFraction = 0.5;
  bool noShading = false;
  bool noMeshes = false;
  int threads = 0;
  std::int64_t cacheMegabytes = 1024;
  // GPU renderers
  int lr = 16;
  int ensembles = 64;
  std::string estimator = "stochastic";
  double radius = 0.0;
  std::uint32_t seed = 1;
  std::vector<std::string> meshFiles;
  std::string meshColour = "0.9,0.85,0.8";
  double meshOpacity = 0.3;
  std::string gpu = "any";
  std::string backend = "auto";
  std::int64_t budgetMegabytes = 4096;
  std::string script;
  std::string lod = "on";
  double lodPixels = 1.0;
};

glm::vec3 parseColour(const std::string& text) {
  const auto v = parseNumbers(text, "--mesh-colour");
  if (v.size() != 3 || std::any_of(v.begin(), v.end(), [](double c) { return !(c >= 0.0 && c <= 1.0); }))
    throw renderer::RequestError("--mesh-colour: expected R,G,B in [0, 1], got '" + text + "'");
  return {float(v[0]), float(v[1]), float(v[2])};
}

/// The back end --renderer and --backend name: the reference for "reference"; otherwise the rule
/// of renderer/backend_choice.hpp: the GL back end (gpu, on the device --gpu picks), the CPU one
/// (cpu), or auto: GL on a hardware GPU, else the CPU (llvmpipe only with --gpu software).
std::unique_ptr<renderer::Renderer> makeRenderer(const RenderOptions& o, std::unique_ptr<renderer::GpuContext>& context,
                                                 std::unique_ptr<renderer::GpuMemoryAccount>& account) {
  if (o.renderer == "reference") return std::make_unique<renderer::ReferenceRenderer>();
  account = std::make_unique<renderer::GpuMemoryAccount>("apbr render", o.budgetMegabytes << 20);
  context = renderer::contextForBackend(*renderer::parseBackendChoice(o.backend), *renderer::parseGpuPreference(o.gpu));
  if (!context) {
    std::fprintf(stderr, "CPU back end: %s SIMD\n", std::string(renderer::CpuRenderer::simdTarget()).c_str());
    return std::make_unique<renderer::CpuRenderer>(*account, o.threads);
  }
  std::fprintf(stderr, "GL renderer: %s\n", context->info().renderer.c_str());
  return std::make_unique<renderer::GpuRenderer>(*context, *account);
}

/// The request's settings from the options: the method, ensembles and estimator are ignored by
/// the reference.
renderer::FrameSettings frameSettings(const RenderOptions& o, const renderer::RenderSettings& base) {
  renderer::FrameSettings s;
  s.base = base;
  s.method = o.renderer == "opbr" ? renderer::Method::Opbr : renderer::Method::Ipbr;
  s.ensembles = s.method == renderer::Method::Opbr ? o.lr : o.ensembles;
  s.estimator = o.estimator == "expected" ? renderer::IpbrEstimator::Expected : renderer::IpbrEstimator::Stochastic;
  s.seed = o.seed;
  s.particles.radius = o.radius;
  return s;
}

void printStats(const RenderOptions& o, const renderer::FrameSettings& s, const renderer::FrameStats& stats) {
  const int width = s.base.width, height = s.base.height;
  if (stats.backend == renderer::Backend::Reference)
    std::fprintf(stderr, "reference %dx%d: %.3f s (%lld samples, %lld skipped in empty bricks)\n", width, height,
                 stats.seconds, (long long)stats.samples, (long long)stats.skippedSamples);
  else if (s.method == renderer::Method::Opbr)
    std::fprintf(stderr, "opbr %dx%d Lr %d: %.3f s (generation %.3f s, %lld particles, %.1f MB%s)\n", width, height,
                 stats.ensembles, stats.seconds, stats.generationSeconds, (long long)stats.particles,
                 stats.particleBytes / 1e6, stats.particleCapReached ? ", particle cap reached" : "");
  else
    std::fprintf(stderr, "ipbr %dx%d N %d (%s): %.3f s (%lld bricks resident, %.1f MB, %lld empty skipped)\n", width,
                 height, stats.ensembles, o.estimator.c_str(), stats.seconds, (long long)stats.residentBricks,
                 stats.brickBytes / 1e6, (long long)stats.skippedBricks);
}

/// Renders frames of one scene with one back end set up once (the GPU context and caches are
/// reused): per frame only the step, the camera and the frame number (an RNG key) change.
class FrameRenderer {
public:
  FrameRenderer(const RenderOptions& o, renderer::ZarrStore& store, std::vector<renderer::FieldLayer> layers,
                std::vector<renderer::TriangleMesh> meshes, const renderer::RenderSettings& base)
      : o_(o), cache_(store, o.cacheMegabytes << 20), renderer_(makeRenderer(o, context_, account_)) {
    request_.scene.bricks = &cache_;
    request_.scene.layers = std::move(layers);
    request_.scene.meshes = std::move(meshes);
    request_.settings = frameSettings(o, base);
  }

  /// Along a path the automatic O-PBR radius follows the camera distance, so every frame would
  /// make new particle sets: rounded as the adaptive controller rounds it (particle_radius.hpp),
  /// the frames of one step and radius bucket reuse the back end's sets.
  void bucketAutomaticRadius() { bucketRadius_ = true; }

  renderer::Image render(std::int64_t step, const renderer::Camera& camera) {
    request_.scene.step = step;
    request_.camera = camera;
    if (bucketRadius_ && o_.radius <= 0.0)
      request_.settings.particles.radius = renderer::bucketParticleRadius(renderer::defaultParticleRadius(
          camera, request_.settings.base.width, request_.settings.base.height, cache_.source().info().grid));
    request_.settings.frame = frame_++;
    // Levels of detail: the level the view needs (the reference draws level 0, the exact image).
    renderer::LevelOfDetailSettings lod;
    lod.enabled = o_.lod == "on" && o_.renderer != "reference";
    lod.pixelsPerVoxel = o_.lodPixels;
    request_.scene.bricks = &cache_;
    const int level = renderer::frameLevel(cache_, request_, lod);
    request_.scene.bricks = &cache_.level(level);
    renderer::FrameStats stats;
    renderer::Image image = renderer_->render(request_, &stats);
    printStats(o_, request_.settings, stats);
    if (cache_.levelCount() > 1)
      std::fprintf(stderr, "level of detail %d of 0..%d (--lod %s)\n", level, cache_.levelCount() - 1, o_.lod.c_str());
    return image;
  }

private:
  const RenderOptions& o_;
  renderer::BrickCache cache_;
  std::unique_ptr<renderer::GpuContext> context_;
  std::unique_ptr<renderer::GpuMemoryAccount> account_;
  std::unique_ptr<renderer::Renderer> renderer_; // after the context and account: destroyed before them
  renderer::FrameRequest request_;
  std::uint32_t frame_ = 0;
  bool bucketRadius_ = false;
};

} // namespace

Command renderCommand() {
  return [](CLI::App& app) -> std::function<void()> {
    auto* sub = app.add_subcommand("render", "Render a dataset to an image (or a camera path to numbered images)");
    auto o = std::make_shared<RenderOptions>();
    sub->add_option("--renderer", o->renderer, "reference (CPU, exact), opbr or ipbr (GPU)")
        ->check(CLI::IsMember({"reference", "opbr", "ipbr"}));
    sub->add_option("--dataset", o->dataset, "Dataset store")->required();
    sub->add_option("--step", o->step, "Time step")->check(CLI::NonNegativeNumber);
    sub->add_option("--camera", o->camera, "Camera JSON (default: frame the whole dataset)");
    sub->add_option("--tf", o->tfs, "TF file or preset, one per field in field order");
    sub->add_option("--size", o->size, "Image size WxH");
    sub->add_option("--out", o->out, "Output image (.png 8-bit, .exr float with depth); with --script a directory")->required();
    sub->add_option("--step-fraction", o->stepFraction, "Sample spacing / smallest voxel spacing")->check(CLI::Range(1e-3, 16.0));
    sub->add_flag("--no-shading", o->noShading, "Emission-absorption only, no Blinn-Phong");
    sub->add_flag("--no-meshes", o->noMeshes, "Leave out the dataset's own meshes");
    sub->add_option("--threads", o->threads, "CPU threads (0: all cores)")->check(CLI::Range(0, 1024));
    sub->add_option("--cache-mb", o->cacheMegabytes, "Host brick cache limit in MB")->check(CLI::Range(1, 1 << 20));
    sub->add_option("--lr", o->lr, "O-PBR repetition level (particle sets)")->check(CLI::Range(1, 4096));
    sub->add_option("--ensembles", o->ensembles, "I-PBR ensembles N")->check(CLI::Range(1, 4096));
    sub->add_option("--estimator", o->estimator, "I-PBR estimator")->check(CLI::IsMember({"stochastic", "expected"}));
    sub->add_option("--radius", o->radius, "O-PBR particle radius in world units (0: about one pixel)")->check(CLI::NonNegativeNumber);
    sub->add_option("--seed", o->seed, "Random seed of the stochastic renderers");
    sub->add_option("--mesh", o->meshFiles, "Extra triangle mesh (OBJ, PLY, STL), drawn semi-transparent");
    sub->add_option("--mesh-colour", o->meshColour, "Colour R,G,B of the --mesh meshes");
    sub->add_option("--mesh-opacity", o->meshOpacity, "Opacity of the --mesh meshes")->check(CLI::Range(0.0, 1.0));
    sub->add_option("--gpu", o->gpu, "GL device: any, hardware, or software (llvmpipe, which auto takes only when named)")->check(CLI::IsMember({"any", "hardware", "software"}));
    sub->add_option("--backend", o->backend,
                    "Back end of opbr/ipbr: gpu (GL, --gpu picks the device), cpu (SIMD + threads), "
                    "auto (the default: GL on a hardware GPU, else cpu)")
        ->check(CLI::IsMember({"auto", "gpu", "cpu"}));
    sub->add_option("--budget-mb", o->budgetMegabytes, "GPU memory budget in MB")->check(CLI::Range(1, 1 << 24));
    sub->add_option("--lod", o->lod, "Levels of detail: on (the coarsest level whose voxel is about a pixel; O-PBR: the particle's size) or off (level 0)")
        ->check(CLI::IsMember({"on", "off"}));
    sub->add_option("--lod-pixels", o->lodPixels, "I-PBR: the largest size in pixels of a voxel of the level drawn (default 1)")
        ->check(CLI::Range(1e-3, 1e3));
    sub->add_option("--script", o->script, "Camera path JSON (keyframes); renders numbered frames into --out DIR");
    return [=] {
      if (!sub->parsed()) return;
      renderer::ZarrStore store(o->dataset);
      const auto& info = store.info();
      const auto [width, height] = parseSize(o->size, "--size");
      const double aspect = double(width) / double(height);
      const auto tfs = transferFunctionsFor(info, o->tfs);
      std::vector<renderer::FieldLayer> layers;
      for (std::size_t f = 0; f < info.fields.size(); ++f) layers.push_back({f, tfs[f]});
      std::vector<renderer::TriangleMesh> meshes;
      if (!o->noMeshes)
        for (std::size_t m = 0; m < info.meshes.size(); ++m) meshes.push_back(store.readMesh(m));
      const glm::vec3 extraColour = parseColour(o->meshColour);
      for (const auto& file : o->meshFiles) {
        auto mesh = renderer::loadMeshFile(file);
        mesh.colour = extraColour;
        mesh.opacity = float(o->meshOpacity);
        meshes.push_back(std::move(mesh));
      }
      renderer::RenderSettings base;
      base.width = width;
      base.height = height;
      base.stepFraction = o->stepFraction;
      base.shading.enabled = !o->noShading;
      base.threads = o->threads;
      auto checkStep = [&](std::int64_t step) {
        if (step >= info.stepCount())
          throw renderer::RequestError("step " + std::to_string(step) + " is past the last step (" +
                                       std::to_string(info.stepCount() - 1) + ")");
      };
      FrameRenderer frames(*o, store, std::move(layers), std::move(meshes), base);
      if (o->script.empty()) {
        checkStep(o->step);
        const auto camera = o->camera.empty() ? defaultCamera(info, aspect) : loadCamera(o->camera);
        renderer::writeImage(frames.render(o->step, camera), o->out);
        std::printf("%s\n", o->out.c_str());
        return;
      }
      std::ifstream in(o->script);
      if (!in) throw renderer::RequestError("cannot open --script '" + o->script + "'");
      nlohmann::json j;
      try {
        j = nlohmann::json::parse(in);
      } catch (const nlohmann::json::exception& e) {
        throw renderer::RequestError("--script '" + o->script + "' is not valid JSON: " + e.what());
      }
      const auto path = renderer::cameraPathFromJson(j);
      for (const auto& key : path.keyframes) checkStep(key.step);
      std::filesystem::create_directories(o->out);
      frames.bucketAutomaticRadius();
      for (std::int64_t i = 0; i < path.frames; ++i) {
        const auto frame = path.frame(i);
        char name[32];
        std::snprintf(name, sizeof name, "frame_%05lld.png", (long long)i);
        const auto file = (std::filesystem::path(o->out) / name).string();
        renderer::writeImage(frames.render(frame.step, frame.camera), file);
        std::printf("%s\n", file.c_str());
      }
    };
  };
}

} // namespace apbr::cli
