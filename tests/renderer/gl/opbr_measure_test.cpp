// Measurements, not checks (DESIGN.md 7: time is measured by benchmarks, never by timed tests):
// O-PBR generation rate on the CPU and the GPU, projection rate at 512 x 512, and the particle
// count and bytes of a 181 x 217 x 181 volume at the default radius. Disabled; run with
//   test_renderer_gl --gtest_also_run_disabled_tests --gtest_filter='OpbrMeasurement.*'
// APBR_OPBR_RAW may name a raw 181 x 217 x 181 uint8 volume (e.g. brain/ch2 unpacked from its
// NIfTI file); without it, a synthetic volume of that size stands in.
#include "apbr/renderer/gpu_renderer.hpp"
#include "apbr/renderer/particles.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "gl/opbr_generator.hpp"
#include "gl/scene_buffers.hpp"
#include "opbr_test_scenes.hpp"

#include <gtest/gtest.h>

#include <chrono>
#include <cstdlib>
#include <fstream>
#include <iostream>

namespace apbr::renderer {
namespace {

using namespace opbr_test;
using Clock = std::chrono::steady_clock;

double since(Clock::time_point start) { return std::chrono::duration<double>(Clock::now() - start).count(); }

std::unique_ptr<MemoryDataset> brainSizedVolume(std::string& what) {
  DatasetInfo info;
  info.name = "brain-sized";
  info.grid.dims = {181, 217, 181};
  info.fields = {FieldInfo{"t1", ScalarType::UInt8, 0.0, 255.0, std::nullopt, ""}};
  info.brickSize = 64;
  auto data = std::make_unique<MemoryDataset>(info);
  std::span<std::byte> voxels = data->voxels(0, 0);
  if (const char* path = std::getenv("APBR_OPBR_RAW")) {
    std::ifstream in(path, std::ios::binary);
    in.read(reinterpret_cast<char*>(voxels.data()), static_cast<std::streamsize>(voxels.size()));
    if (in.gcount() != static_cast<std::streamsize>(voxels.size())) throw std::runtime_error("short raw file");
    what = path;
  } else {
    // An ellipsoidal shell of "tissue" with a brighter core: about the brain's occupancy.
    std::size_t i = 0;
    for (int z = 0; z < 181; ++z)
      for (int y = 0; y < 217; ++y)
        for (int x = 0; x < 181; ++x, ++i) {
          const double u = (x - 90.0) / 75.0, v = (y - 108.0) / 95.0, w = (z - 90.0) / 70.0;
          const double r = std::sqrt(u * u + v * v + w * w);
          const double value = r < 1.0 ? 80.0 + 120.0 * (1.0 - r) + 20.0 * std::sin(x * 0.3) * std::cos(y * 0.2) : 0.0;
          voxels[i] = static_cast<std::byte>(std::clamp(value, 0.0, 255.0));
        }
    what = "synthetic ellipsoid";
  }
  data->updateValueRanges();
  return data;
}

TEST(OpbrMeasurement, DISABLED_GenerationAndProjectionRates) {
  REQUIRE_GPU();
  std::string what;
  const auto data = brainSizedVolume(what);
  BrickCache cache(*data, std::int64_t{1} << 30);
  const FieldInfo& field = data->info().fields[0];
  const std::vector<FieldLayer> layers{
      FieldLayer{0, defaultTransferFunction(field.valueMin, field.valueMax, data->info().grid.smallestWorldSpacing())}};
  glm::dvec3 lo, hi;
  data->info().grid.worldBounds(lo, hi);
  const Camera camera = frameBox(lo, hi, 1.0);
  const double radius = defaultParticleRadius(camera, 512, 512, data->info().grid);
  const BrickOccupancy occupancy(*data, 0, layers);
  GpuContext context;
  std::cout << "[ measured ] " << what << ", GL renderer: " << context.info().renderer << ", default radius " << radius
            << "\n";

  ParticleGenerationSettings s;
  s.radius = radius;
  generateParticles(cache, 0, layers, occupancy, 0, s); // warm the brick cache
  auto start = Clock::now();
  const ParticleSet cpu = generateParticles(cache, 0, layers, occupancy, 1, s);
  const double cpuSeconds = since(start);
  std::cout << "[ measured ] one set: " << cpu.particles.size() << " particles, " << cpu.particles.size() * sizeof(Particle)
            << " bytes (" << double(cpu.particles.size() * sizeof(Particle)) / double(1 << 20) << " MiB), "
            << cpu.candidates << " candidates, " << cpu.cappedCells << " capped cells\n";
  std::cout << "[ measured ] CPU generation (" << std::thread::hardware_concurrency() << " threads): " << cpuSeconds
            << " s, " << double(cpu.particles.size()) / cpuSeconds << " particles/s\n";

  GpuMemoryAccount account("measure", std::int64_t{4} << 30);
  {
    const particles::GenerationPlan plan = particles::makeGenerationPlan(*data, 0, layers, occupancy, radius, s.maxPerCell, s.maxParticles);
    gl::TransferFunctionBuffers tf(account, layers);
    tf.bind();
    gl::OpbrGpuGenerator generator(account);
    gl::ParticleBuffer buffer;
    generator.generate(cache, 0, plan, 0, s.seed, buffer); // compile, allocate
    glFinish();
    start = Clock::now();
    const gl::SetLayout layout = generator.generate(cache, 0, plan, 1, s.seed, buffer);
    glFinish();
    const double gpuSeconds = since(start);
    std::cout << "[ measured ] GPU generation (brick conversion on the CPU included): " << gpuSeconds << " s, "
              << double(layout.count) / gpuSeconds << " particles/s (" << layout.count << " particles)\n";
  }

  GpuRenderSettings settings;
  settings.method = GpuMethod::Opbr;
  settings.base.width = settings.base.height = 512;
  settings.ensembles = 4;
  GpuRenderer renderer(context, account);
  GpuRenderStats stats;
  renderer.render(cache, 0, layers, {}, camera, settings, &stats); // generates 4 sets
  std::cout << "[ measured ] Lr = 4: " << stats.particles << " particles, " << stats.particleBytes << " bytes, generation "
            << stats.generationSeconds << " s (" << double(stats.particles) / stats.generationSeconds << " particles/s)\n";
  renderer.render(cache, 0, layers, {}, camera, settings, &stats); // the sets are kept
  const double withParticles = stats.seconds;
  // The same passes with no particles: the per-pixel part (mesh pass, clear, resolve, read-back).
  std::vector<FieldLayer> empty = layers;
  empty[0].tf = TransferFunction(layers[0].tf.colourPoints(), {{0.0, 0.0}}, layers[0].tf.dtRef());
  GpuRenderer emptyRenderer(context, account);
  emptyRenderer.render(cache, 0, empty, {}, camera, settings, &stats);
  emptyRenderer.render(cache, 0, empty, {}, camera, settings, &stats);
  const double without = stats.seconds;
  const double perSet = double(cpu.particles.size());
  std::cout << "[ measured ] projection at 512 x 512: " << withParticles / 4 << " s per ensemble (" << without / 4
            << " s of it per-pixel passes): " << 4.0 * perSet / withParticles << " particles/s whole ensembles, "
            << 4.0 * perSet / std::max(1e-9, withParticles - without) << " particles/s splatting alone\n";

  // Accuracy on this volume at 128 x 128 (default radius there: 4x the 512 one).
  settings.base.width = settings.base.height = 128;
  const Image expected = renderReference(cache, 0, layers, {}, camera, settings.base);
  for (int lr : {4, 16, 64}) {
    settings.ensembles = lr;
    const Image image = renderer.render(cache, 0, layers, {}, camera, settings, &stats);
    const ImageDifference d = compareImages(image, expected);
    std::cout << "[ measured ] 128 x 128, Lr = " << lr << ": RMSE " << d.rmse << ", PSNR " << d.psnr << " dB, "
              << stats.particles / lr << " particles per set\n";
    if (lr == 64) writeComparison("opbr_measure_128_lr64", image, expected);
  }
}

} // namespace
} // namespace apbr::renderer
