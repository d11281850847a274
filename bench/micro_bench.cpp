// apbr-bench-micro: Google Benchmark timings of the hot inner pieces (TF evaluation, opacity
// correction, the hash RNG, brick reads through the store and the cache, CPU particle
// generation, reference samples). Prints Google Benchmark's table; asserts nothing.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/particles.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "apbr/renderer/zarr_store.hpp"
#include "core/random.hpp"

#include <benchmark/benchmark.h>

#include <filesystem>

using namespace apbr::renderer;

namespace {

TransferFunction rampTf() {
  return TransferFunction({{0, glm::dvec3(0.1)}, {128, glm::dvec3(0.9, 0.5, 0.2)}, {255, glm::dvec3(1.0)}},
                          {{0, 0.0}, {60, 0.0}, {128, 0.4}, {200, 0.1}, {255, 0.8}}, 1.0);
}

MemoryDataset blob(std::int64_t n) {
  DatasetInfo info;
  info.grid.dims = {n, n, n};
  info.brickSize = 32;
  info.fields = {{"f", ScalarType::UInt8, 0, 255, std::nullopt, ""}};
  MemoryDataset data(info);
  for (std::int64_t z = 0; z < n; ++z)
    for (std::int64_t y = 0; y < n; ++y)
      for (std::int64_t x = 0; x < n; ++x) {
        const glm::dvec3 p = (glm::dvec3(double(x), double(y), double(z)) + 0.5) / double(n) - 0.5;
        data.set(0, 0, {x, y, z}, std::clamp(255.0 * (1.0 - 2.5 * glm::length(p)), 0.0, 255.0));
      }
  data.updateValueRanges();
  return data;
}

void tfEvaluation(benchmark::State& state) {
  const TransferFunction tf = rampTf();
  double v = 0.0, sum = 0.0;
  for (auto _ : state) {
    sum += tf.alpha(v) + tf.colour(v).x;
    v = v > 254.0 ? 0.0 : v + 0.37;
  }
  benchmark::DoNotOptimize(sum);
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(tfEvaluation);

void opacityCorrection(benchmark::State& state) {
  double a = 1e-4, sum = 0.0;
  for (auto _ : state) {
    sum += TransferFunction::correctOpacity(a, 0.37);
    a = a > 0.99 ? 1e-4 : a * 1.01;
  }
  benchmark::DoNotOptimize(sum);
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(opacityCorrection);

void hashRandom(benchmark::State& state) {
  std::uint32_t key = 0;
  float sum = 0.0f;
  for (auto _ : state) {
    RandomStream s(hashKey(key++, 7u, 3u, 1u));
    sum += s.uniform();
  }
  benchmark::DoNotOptimize(sum);
  state.SetItemsProcessed(state.iterations());
}
BENCHMARK(hashRandom);

void storeBrickRead(benchmark::State& state) {
  const auto path = std::filesystem::temp_directory_path() / "apbr-micro-bench.zarr";
  std::filesystem::remove_all(path);
  MemoryDataset data = blob(128);
  DatasetInfo info = data.info();
  info.brickSize = 64;
  StoreWriteOptions options;
  options.compressor = static_cast<Compressor>(state.range(0));
  options.checksums = state.range(1) != 0; // the CRC-32 checked on every read
  {
    ZarrStoreWriter writer(path, info, options);
    auto reader = data.slabReader(0, 0);
    writer.writeStep(0, 0, *reader);
    writer.commit();
  }
  const ZarrStore store(path);
  std::int64_t b = 0;
  for (auto _ : state) {
    benchmark::DoNotOptimize(store.readBrick(0, 0, store.info().brickGrid().fromLinear(b)));
    b = (b + 1) % store.info().brickGrid().count();
  }
  state.SetBytesProcessed(state.iterations() * 64 * 64 * 64);
  std::filesystem::remove_all(path);
}
// Args: compressor (None, BloscLz4, BloscZstd), checksums (0, 1).
BENCHMARK(storeBrickRead)->ArgsProduct({{int(Compressor::None), int(Compressor::BloscLz4), int(Compressor::BloscZstd)}, {0, 1}});

void cpuParticleGeneration(benchmark::State& state) {
  MemoryDataset data = blob(64);
  BrickCache cache(data, 64 << 20);
  const std::vector<FieldLayer> layers{{0, rampTf()}};
  const BrickOccupancy occupancy(data, 0, layers);
  ParticleGenerationSettings settings;
  settings.radius = 0.5;
  std::int64_t particles = 0;
  for (auto _ : state) particles += static_cast<std::int64_t>(generateParticles(cache, 0, layers, occupancy, 0, settings).particles.size());
  state.SetItemsProcessed(particles);
  state.counters["particles_per_set"] = double(particles) / double(state.iterations());
}
BENCHMARK(cpuParticleGeneration)->Unit(benchmark::kMillisecond)->UseRealTime(); // multi-threaded: CPU time of the main thread alone would mislead

void referenceFrame(benchmark::State& state) {
  MemoryDataset data = blob(64);
  BrickCache cache(data, 64 << 20);
  const std::vector<FieldLayer> layers{{0, rampTf()}};
  RenderSettings settings;
  settings.width = settings.height = static_cast<int>(state.range(0));
  const Camera camera = frameBox(glm::dvec3(-0.5), glm::dvec3(63.5), 1.0);
  ReferenceStats stats;
  for (auto _ : state) benchmark::DoNotOptimize(renderReference(cache, 0, layers, {}, camera, settings, &stats));
  state.counters["samples"] = double(stats.samples);
  state.SetItemsProcessed(state.iterations() * stats.samples);
}
BENCHMARK(referenceFrame)->Arg(64)->Arg(128)->Unit(benchmark::kMillisecond)->UseRealTime();

} // namespace

BENCHMARK_MAIN();
