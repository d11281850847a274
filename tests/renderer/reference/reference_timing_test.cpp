// Times the reference renderer on the MRI-sized case of DESIGN.md 6 (181 x 217 x 181 uint8,
// 512 x 512, shading on). Disabled: time is measured by benchmarks, never by tests (DESIGN.md 7);
// run it with --gtest_also_run_disabled_tests --gtest_filter='*Timing*'.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <cstdio>
#include <ctime>
#include <cstdlib>
#include <thread>

namespace apbr::renderer {
namespace {

TEST(ReferenceTiming, DISABLED_Blob181x217x181At512) {
  DatasetInfo info;
  info.name = "blob";
  info.grid.dims = {181, 217, 181};
  info.grid.spacing = glm::dvec3(1.0); // 1 mm, as the Colin27 brain
  info.fields.push_back({"blob", ScalarType::UInt8, 0.0, 255.0, {}, ""});
  MemoryDataset data(info);
  // A smooth blob with a gentle ripple, so the gradient (shading) and the TF both vary.
  const auto voxels = data.voxels(0, 0);
  for (std::int64_t z = 0; z < 181; ++z)
    for (std::int64_t y = 0; y < 217; ++y)
      for (std::int64_t x = 0; x < 181; ++x) {
        const double dx = x - 90.0, dy = y - 108.0, dz = z - 90.0;
        const double envelope = std::exp(-(dx * dx + dy * dy + dz * dz) / (2.0 * 45.0 * 45.0));
        const double ripple = 0.75 + 0.25 * std::sin(x / 7.0) * std::sin(y / 9.0) * std::sin(z / 8.0);
        voxels[static_cast<std::size_t>((z * 217 + y) * 181 + x)] = static_cast<std::byte>(std::lround(255.0 * envelope * ripple));
      }
  BrickCache cache(data, std::int64_t{1} << 30);
  const std::vector<FieldLayer> layers{
      {0, TransferFunction({{0.0, glm::dvec3(0.2)}, {255.0, glm::dvec3(1.0)}}, {{0.0, 0.0}, {25.5, 0.0}, {255.0, 0.3}}, 1.0)}};
  RenderSettings settings; // 512 x 512, step 0.5 voxel, shading on, all hardware threads
  if (const char* threads = std::getenv("APBR_REFERENCE_THREADS")) settings.threads = std::atoi(threads);
  const Camera camera = frameBox(glm::dvec3(-0.5), glm::dvec3(180.5, 216.5, 180.5), 1.0);
  ReferenceStats stats;
  renderReference(cache, 0, layers, {}, camera, settings, &stats); // warm the brick cache
  // Process CPU time as well as wall time: on a shared machine the wall time depends on the load.
  const std::clock_t cpuStart = std::clock();
  const Image image = renderReference(cache, 0, layers, {}, camera, settings, &stats);
  const double cpuSeconds = static_cast<double>(std::clock() - cpuStart) / CLOCKS_PER_SEC;
  writeImage(image, (test::testOutputDir() / "reference-timing-blob.png").string()); // to look at
  const unsigned threads = settings.threads > 0 ? static_cast<unsigned>(settings.threads) : std::thread::hardware_concurrency();
  std::printf("reference 512x512, 181x217x181 uint8, shading on, %u threads: %.3f s wall, %.3f s CPU, %lld samples, "
              "%lld skipped\n",
              threads, stats.seconds, cpuSeconds, static_cast<long long>(stats.samples),
              static_cast<long long>(stats.skippedSamples));
  EXPECT_GT(stats.samples, 0);
}

} // namespace
} // namespace apbr::renderer
