// apbr synth --out STORE [--dims X,Y,Z] [--steps T] [--seed S]: the blood-flow-like sample scene.
#include "cli_support.hpp"

#include "apbr/renderer/synthetic_scene.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <cstdio>
#include <memory>

namespace apbr::cli {

namespace {
struct SynthCliOptions {
  std::string out;
  std::string dims = "256,64,64";
  std::int64_t steps = 8;
  std::int64_t seed = 1;
  std::string compressor = "lz4";
  bool checksums = true;
  int threads = 0;
  int levels = 0;
};
} // namespace

Command synthCommand() {
  return [](CLI::App& app) -> std::function<void()> {
    auto* sub = app.add_subcommand("synth", "Generate the blood-flow-like sample scene into a store");
    auto o = std::make_shared<SynthCliOptions>();
    sub->add_option("--out", o->out, "Store to create (must not exist)")->required();
    sub->add_option("--dims", o->dims, "Grid X,Y,Z (up to the reference 3072,640,640)");
    sub->add_option("--steps", o->steps, "Time steps")->check(CLI::PositiveNumber);
    sub->add_option("--seed", o->seed, "Random seed")->check(CLI::NonNegativeNumber);
    sub->add_option("--compressor", o->compressor, "Brick compression")->check(CLI::IsMember({"none", "lz4", "zstd"}));
    sub->add_option("--checksums", o->checksums, "A CRC-32 behind every brick, checked on every read (true/false)");
    sub->add_option("--threads", o->threads, "Threads (0: all cores)")->check(CLI::Range(0, 1024));
    sub->add_option("--levels", o->levels, "Levels of detail (0: the full pyramid, 1: full resolution only)")
        ->check(CLI::Range(0, 64));
    return [=] {
      if (!sub->parsed()) return;
      renderer::SynthOptions options;
      options.dims = parseDims(o->dims, "--dims");
      options.steps = o->steps;
      options.seed = o->seed;
      options.threads = o->threads;
      renderer::StoreWriteOptions write;
      write.compressor = renderer::parseCompressorName(o->compressor);
      write.checksums = o->checksums;
      write.threads = o->threads;
      write.levels = o->levels;
      Progress progress("generating");
      write.progress = [&progress](std::int64_t done, std::int64_t total) { progress.update(done, total); };
      const auto report = renderer::writeSyntheticScene(o->out, options, write);
      std::fprintf(stderr, "%lld red cells (haematocrit %.3f), %lld platelets; %lld voxels in %.2f s (%.1f Mvoxel/s)\n",
                   (long long)report.redCells, report.haematocrit, (long long)report.platelets, (long long)report.voxels,
                   report.totalSeconds, report.totalSeconds > 0 ? report.voxels / 1e6 / report.totalSeconds : 0.0);
      std::printf("%s\n", o->out.c_str());
    };
  };
}

} // namespace apbr::cli
