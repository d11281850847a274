// apbr info STORE [--json] [--tf TF]...: grid, fields, steps, bricks, bytes, the levels of detail
// (dims, bricks, bytes per level), and the fraction of bricks that are empty under each field's
// TF (the bricks every renderer skips).
#include "cli_support.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <nlohmann/json.hpp>

#include <cstdio>
#include <memory>

namespace apbr::cli {

namespace {

struct FieldBrickCounts {
  std::int64_t bricks = 0;
  std::int64_t empty = 0; // under the TF (includes all-missing bricks)
};

FieldBrickCounts countEmptyBricks(const renderer::ZarrStore& store, std::size_t field, std::int64_t step,
                                  const renderer::TransferFunction& tf) {
  FieldBrickCounts counts;
  const auto grid = store.info().brickGrid();
  for (std::int64_t b = 0; b < grid.count(); ++b) {
    const auto range = store.brickRange(field, step, grid.fromLinear(b));
    ++counts.bricks;
    if (range.allMissing() || tf.maxAlpha(range.min, range.max) <= 0.0) ++counts.empty;
  }
  return counts;
}

/// One entry per level: its grid, brick counts, bytes on disk and bytes of its bricks per step.
nlohmann::json levelsJson(const renderer::ZarrStore& store) {
  nlohmann::json levels = nlohmann::json::array();
  std::int64_t brickBytesPerStep = 0; // all fields: bytes of one brick of each
  for (std::size_t f = 0; f < store.info().fields.size(); ++f) brickBytesPerStep += store.brickBytes(f);
  for (int level = 0; level < store.levelCount(); ++level) {
    const auto grid = store.levelGrid(level);
    const auto bricks = store.levelBrickGrid(level);
    levels.push_back({{"level", level},
                      {"dims", {grid.dims[0], grid.dims[1], grid.dims[2]}},
                      {"spacing", {grid.spacing.x, grid.spacing.y, grid.spacing.z}},
                      {"brick_counts", {bricks.counts()[0], bricks.counts()[1], bricks.counts()[2]}},
                      {"bricks", bricks.count()},
                      {"brick_bytes_per_step", bricks.count() * brickBytesPerStep},
                      {"stored_bytes", store.storedBytes(level)}});
  }
  return levels;
}

} // namespace

Command infoCommand() {
  return [](CLI::App& app) -> std::function<void()> {
    auto* sub = app.add_subcommand("info", "Describe a dataset store");
    auto path = std::make_shared<std::string>();
    auto json = std::make_shared<bool>(false);
    auto tfs = std::make_shared<std::vector<std::string>>();
    auto step = std::make_shared<std::int64_t>(0);
    sub->add_option("STORE", *path, "Dataset store (a .zarr directory)")->required();
    sub->add_flag("--json", *json, "Print JSON");
    sub->add_option("--tf", *tfs, "TF file or preset per field, for the empty-brick fraction");
    sub->add_option("--step", *step, "Time step for the empty-brick fraction")->check(CLI::NonNegativeNumber);
    return [=] {
      if (!sub->parsed()) return;
      const renderer::ZarrStore store(*path);
      const auto& info = store.info();
      if (*step >= info.stepCount())
        throw renderer::RequestError("--step " + std::to_string(*step) + " is past the last step (" +
                                     std::to_string(info.stepCount() - 1) + ")");
      const auto tfList = transferFunctionsFor(info, *tfs);
      const auto bricks = info.brickGrid();
      nlohmann::json j = info;
      j["path"] = store.path().string();
      j["levels"] = levelsJson(store); // one walk of the chunk files per level, summed below
      std::int64_t storedBytes = 0;
      for (const auto& level : j["levels"]) storedBytes += level["stored_bytes"].get<std::int64_t>();
      j["stored_bytes"] = storedBytes;
      j["brick_counts"] = {bricks.counts()[0], bricks.counts()[1], bricks.counts()[2]};
      j["cell_volume"] = info.grid.cellVolume();
      for (std::size_t f = 0; f < info.fields.size(); ++f) {
        const auto counts = countEmptyBricks(store, f, *step, tfList[f]);
        j["fields"][f]["bricks"] = counts.bricks;
        j["fields"][f]["empty_bricks"] = counts.empty;
        j["fields"][f]["empty_fraction"] = counts.bricks ? double(counts.empty) / double(counts.bricks) : 0.0;
        j["fields"][f]["bytes_per_step"] = info.grid.voxelCount() * static_cast<std::int64_t>(renderer::bytesPerVoxel(info.fields[f].type));
      }
      if (*json) {
        std::printf("%s\n", j.dump(2).c_str());
        return;
      }
      const auto& g = info.grid;
      std::printf("dataset     %s%s%s\n", info.name.c_str(), info.description.empty() ? "" : " - ", info.description.c_str());
      std::printf("store       %s (%.1f MB on disk)\n", store.path().c_str(), static_cast<double>(storedBytes) / 1e6);
      std::printf("grid        %lld x %lld x %lld voxels, spacing %g %g %g, origin %g %g %g\n",
                  (long long)g.dims[0], (long long)g.dims[1], (long long)g.dims[2], g.spacing.x, g.spacing.y,
                  g.spacing.z, g.origin.x, g.origin.y, g.origin.z);
      std::printf("steps       %lld (t = %g .. %g)\n", (long long)info.stepCount(), info.timeValues.front(),
                  info.timeValues.back());
      std::printf("bricks      %lld^3: %lld x %lld x %lld = %lld per field and step\n", (long long)info.brickSize,
                  (long long)bricks.counts()[0], (long long)bricks.counts()[1], (long long)bricks.counts()[2],
                  (long long)bricks.count());
      for (std::size_t f = 0; f < info.fields.size(); ++f) {
        const auto& field = info.fields[f];
        const auto& jf = j["fields"][f];
        std::printf("field       %s: %s, values %g .. %g, %.1f MB per step, empty bricks at step %lld: %lld of %lld (%.1f%%)\n",
                    field.name.c_str(), std::string(renderer::scalarTypeName(field.type)).c_str(), field.valueMin,
                    field.valueMax, jf["bytes_per_step"].get<double>() / 1e6, (long long)*step,
                    jf["empty_bricks"].get<long long>(), jf["bricks"].get<long long>(),
                    100.0 * jf["empty_fraction"].get<double>());
      }
      for (const auto& level : j["levels"])
        std::printf("level %-5lld %lld x %lld x %lld voxels, %lld bricks (%lld x %lld x %lld), %.1f MB of bricks per step, %.1f MB on disk\n",
                    level["level"].get<long long>(), level["dims"][0].get<long long>(), level["dims"][1].get<long long>(),
                    level["dims"][2].get<long long>(), level["bricks"].get<long long>(),
                    level["brick_counts"][0].get<long long>(), level["brick_counts"][1].get<long long>(),
                    level["brick_counts"][2].get<long long>(), level["brick_bytes_per_step"].get<double>() / 1e6,
                    level["stored_bytes"].get<double>() / 1e6);
      for (const auto& mesh : info.meshes) std::printf("mesh        %s, opacity %g\n", mesh.name.c_str(), mesh.opacity);
    };
  };
}

} // namespace apbr::cli
