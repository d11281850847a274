// apbr render --renderer reference --dataset STORE [--step T] [--camera C.json] [--tf TF]...
//             [--size WxH] --out F.png|F.exr
#include "cli_support.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <cstdio>
#include <memory>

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
};
} // namespace

Command renderCommand() {
  return [](CLI::App& app) -> std::function<void()> {
    auto* sub = app.add_subcommand("render", "Render one time step of a dataset to an image");
    auto o = std::make_shared<RenderOptions>();
    sub->add_option("--renderer", o->renderer, "Renderer")->check(CLI::IsMember({"reference"}));
    sub->add_option("--dataset", o->dataset, "Dataset store")->required();
    sub->add_option("--step", o->step, "Time step")->check(CLI::NonNegativeNumber);
    sub->add_option("--camera", o->camera, "Camera JSON (default: frame the whole dataset)");
    sub->add_option("--tf", o->tfs, "TF file or preset, one per field in field order");
    sub->add_option("--size", o->size, "Image size WxH");
    sub->add_option("--out", o->out, "Output image (.png 8-bit, .exr float with depth)")->required();
    sub->add_option("--step-fraction", o->stepFraction, "Sample spacing / smallest voxel spacing")
        ->check(CLI::Range(1e-3, 16.0));
    sub->add_flag("--no-shading", o->noShading, "Emission-absorption only, no Blinn-Phong");
    sub->add_flag("--no-meshes", o->noMeshes, "Leave out the dataset's meshes");
    sub->add_option("--threads", o->threads, "Threads (0: all cores)")->check(CLI::Range(0, 1024));
    sub->add_option("--cache-mb", o->cacheMegabytes, "Host brick cache limit in MB")->check(CLI::Range(1, 1 << 20));
    return [=] {
      if (!sub->parsed()) return;
      const auto store = std::make_shared<renderer::ZarrStore>(o->dataset);
      const auto& info = store->info();
      if (o->step >= info.stepCount())
        throw renderer::RequestError("--step " + std::to_string(o->step) + " is past the last step (" +
                                     std::to_string(info.stepCount() - 1) + ")");
      const auto [width, height] = parseSize(o->size, "--size");
      const double aspect = double(width) / double(height);
      const auto camera = o->camera.empty() ? defaultCamera(info, aspect) : loadCamera(o->camera);
      const auto tfs = transferFunctionsFor(info, o->tfs);
      std::vector<renderer::FieldLayer> layers;
      for (std::size_t f = 0; f < info.fields.size(); ++f) layers.push_back({f, tfs[f]});
      std::vector<renderer::TriangleMesh> meshes;
      if (!o->noMeshes)
        for (std::size_t m = 0; m < info.meshes.size(); ++m) meshes.push_back(store->readMesh(m));
      renderer::RenderSettings settings;
      settings.width = width;
      settings.height = height;
      settings.stepFraction = o->stepFraction;
      settings.shading.enabled = !o->noShading;
      settings.threads = o->threads;
      renderer::BrickCache cache(*store, o->cacheMegabytes << 20);
      renderer::ReferenceStats stats;
      const auto image = renderer::renderReference(cache, o->step, layers, meshes, camera, settings, &stats);
      renderer::writeImage(image, o->out);
      std::printf("%s\n", o->out.c_str());
      std::fprintf(stderr, "rendered %dx%d in %.2f s (%lld samples, %lld skipped in empty bricks)\n", width, height,
                   stats.seconds, (long long)stats.samples, (long long)stats.skippedSamples);
    };
  };
}

} // namespace apbr::cli
