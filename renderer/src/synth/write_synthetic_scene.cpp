// writeSyntheticScene: kept apart from the scene so that code using only the scene's readers
// does not link the store writer.
#include "apbr/renderer/synthetic_scene.hpp"

#include "apbr/renderer/errors.hpp"

#include <chrono>

namespace apbr::renderer {

namespace {

// Times the inner reader, for SynthReport::generationSeconds (the rest is the store's work).
class TimedSlabReader final : public SlabReader {
public:
  TimedSlabReader(SlabReader& inner, double& seconds) : inner_(inner), seconds_(seconds) {}
  ScalarType type() const override { return inner_.type(); }
  Index3 dims() const override { return inner_.dims(); }
  void readSlab(std::int64_t z0, std::int64_t count, std::span<std::byte> out) override {
    const auto start = std::chrono::steady_clock::now();
    inner_.readSlab(z0, count, out);
    seconds_ += std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  }

private:
  SlabReader& inner_;
  double& seconds_;
};

} // namespace

SynthReport writeSyntheticScene(const std::filesystem::path& path, const SynthOptions& options,
                                const StoreWriteOptions& storeOptions) {
  const auto start = std::chrono::steady_clock::now();
  validateSynthOptions(options);
  // ZarrStoreWriter::commit() refuses an existing path too, but only after all the work.
  if (std::filesystem::exists(path)) throw RequestError("output '" + path.string() + "' exists; no store is overwritten");

  const SyntheticScene scene(options);
  SynthReport report;
  report.redCells = scene.redCellCount();
  report.targetRedCells = scene.targetRedCellCount();
  report.platelets = scene.plateletCount();
  report.haematocrit = scene.placedHaematocrit();

  ZarrStoreWriter writer(path, scene.datasetInfo(), storeOptions);
  for (SceneField field : {SceneField::RedCells, SceneField::Platelets}) {
    for (std::int64_t step = 0; step < options.steps; ++step) {
      const std::unique_ptr<SlabReader> reader = scene.slabReader(field, step);
      TimedSlabReader timed(*reader, report.generationSeconds);
      writer.writeStep(static_cast<std::size_t>(field), step, timed);
      report.voxels += scene.grid().voxelCount();
    }
  }
  writer.addMesh(scene.vesselWall());
  writer.commit();
  report.totalSeconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
  return report;
}

} // namespace apbr::renderer
