// Brick residency for I-PBR (renderer/src/gl/brick_residency.hpp): the atlas slots hold each
// occupied brick with its two-voxel apron exactly as the reference reads the grid (neighbour
// bricks, clamped at the faces), and a pass spread over several atlases renders the same image.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "apbr/renderer/memory_dataset.hpp"
#include "apbr/renderer/reference_renderer.hpp"
#include "gl/brick_residency.hpp"
#include "gl/ensemble_accumulator.hpp"
#include "gl/ipbr_pass.hpp"
#include "gl/mesh_pass.hpp"
#include "gl/scene_buffers.hpp"
#include "estimator_bounds.hpp"
#include "test_support.hpp"
#include "require_gpu.hpp"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <iostream>
#include <memory>
#include <vector>

namespace apbr::renderer {
namespace {

/// One field of `type` on a 21 x 18 x 13 grid (bricks of 8: 3 x 3 x 2, partial at the far
/// faces) whose voxels all differ, so a texel read from the wrong place shows.
struct Grid {
  std::unique_ptr<MemoryDataset> data;
  std::unique_ptr<BrickCache> cache;
  explicit Grid(ScalarType type, std::optional<double> missing = {}) {
    DatasetInfo info;
    info.name.append("residency");
    info.grid.dims = {21, 18, 13};
    info.brickSize = 8;
    FieldInfo field;
    field.name.append("f");
    field.type = type;
    field.missingValue = missing;
    info.fields.push_back(field);
    data = std::make_unique<MemoryDataset>(info);
    for (std::int64_t z = 0; z < 13; ++z)
      for (std::int64_t y = 0; y < 18; ++y)
        for (std::int64_t x = 0; x < 21; ++x)
          data->set(0, 0, {x, y, z}, type == ScalarType::UInt8 ? std::fmod(value(x, y, z), 256.0) : value(x, y, z));
    data->updateValueRanges();
    cache = std::make_unique<BrickCache>(*data, std::int64_t{1} << 28);
  }
  static double value(std::int64_t x, std::int64_t y, std::int64_t z) { return double(x + 21 * y + 7 * z); }
};

TEST(IpbrResidency, SlotsHoldTheBrickAndItsApronClampedAtTheGridFaces) {
  REQUIRE_GPU();
  GpuContext context;
  GpuMemoryAccount account("residency", 64 << 20);
  for (ScalarType type : {ScalarType::UInt8, ScalarType::UInt16, ScalarType::Int16, ScalarType::Float32}) {
    Grid grid(type);
    // Every brick occupied: alpha > 0 for every value.
    const std::vector<FieldLayer> layers{{0, TransferFunction({{0.0, glm::dvec3(1.0)}}, {{0.0, 0.5}}, 1.0)}};
    const BrickOccupancy occupancy(*grid.data, 0, layers);
    gl::BrickResidency residency(account);
    residency.update(*grid.cache, 0, layers, occupancy);
    const BrickGrid bricks = grid.data->info().brickGrid();
    ASSERT_EQ(residency.residentBricks(), bricks.count());
    EXPECT_EQ(residency.bytes(), account.used(GpuMemoryUse::Bricks));
    // uint8 values wrap at 256 (the test's pattern), uint16/int16/float hold them exactly.
    const double scale = type == ScalarType::UInt8 ? 255.0 : type == ScalarType::UInt16 ? 65535.0 : 1.0;
    const auto& table = residency.table();
    const std::size_t headerEntries = sizeof(gl::BrickTableHeader) / sizeof(glm::ivec4);
    for (std::int64_t b = 0; b < bricks.count(); ++b) {
      const glm::ivec4 entry = table[headerEntries + static_cast<std::size_t>(bricks.count() + b)];
      ASSERT_EQ(entry.x, 0) << "one atlas";
      const Index3 brick = bricks.fromLinear(b);
      const glm::ivec3 extent(8 + 4);
      // The slot's texel of grid voxel v is entry.yzw + v; the slot starts at voxel brick*8 - 2.
      const glm::ivec3 first = glm::ivec3(int(brick[0]) * 8, int(brick[1]) * 8, int(brick[2]) * 8) - 2 + glm::ivec3(entry.y, entry.z, entry.w);
      std::vector<float> texels(static_cast<std::size_t>(extent.x * extent.y * extent.z));
      glGetTextureSubImage(residency.atlasTexture(0), 0, first.x, first.y, first.z, extent.x, extent.y, extent.z, GL_RED,
                           GL_FLOAT, static_cast<GLsizei>(texels.size() * sizeof(float)), texels.data());
      std::size_t i = 0;
      for (int lz = 0; lz < extent.z; ++lz)
        for (int ly = 0; ly < extent.y; ++ly)
          for (int lx = 0; lx < extent.x; ++lx, ++i) {
            const std::int64_t x = std::clamp<std::int64_t>(brick[0] * 8 - 2 + lx, 0, 20);
            const std::int64_t y = std::clamp<std::int64_t>(brick[1] * 8 - 2 + ly, 0, 17);
            const std::int64_t z = std::clamp<std::int64_t>(brick[2] * 8 - 2 + lz, 0, 12);
            double expected = Grid::value(x, y, z);
            if (type == ScalarType::UInt8) expected = std::fmod(expected, 256.0);
            ASSERT_EQ(std::round(texels[i] * scale), expected)
                << scalarTypeName(type) << " brick " << b << " texel " << lx << "," << ly << "," << lz;
          }
    }
    residency.release();
    EXPECT_EQ(account.used(GpuMemoryUse::Bricks), 0);
  }
}

TEST(IpbrResidency, IntegerMissingValuesBecomeNaN) {
  REQUIRE_GPU();
  GpuContext context;
  GpuMemoryAccount account("residency", 64 << 20);
  Grid grid(ScalarType::UInt16, 30.0); // voxel (9, 1, 0) holds 30
  EXPECT_EQ(gl::atlasFormatOf(grid.data->info().fields[0]), gl::AtlasFormat::R32F);
  const std::vector<FieldLayer> layers{{0, TransferFunction({{0.0, glm::dvec3(1.0)}}, {{0.0, 0.5}}, 1.0)}};
  gl::BrickResidency residency(account);
  residency.update(*grid.cache, 0, layers, BrickOccupancy(*grid.data, 0, layers));
  const std::size_t headerEntries = sizeof(gl::BrickTableHeader) / sizeof(glm::ivec4);
  const glm::ivec4 entry = residency.table()[headerEntries + 18 + 1]; // field run, brick (1, 0, 0)
  const glm::ivec3 texel = glm::ivec3(9, 1, 0) + glm::ivec3(entry.y, entry.z, entry.w);
  float v[2] = {0.0f, 0.0f};
  glGetTextureSubImage(residency.atlasTexture(entry.x), 0, texel.x, texel.y, texel.z, 2, 1, 1, GL_RED, GL_FLOAT, sizeof v, v);
  EXPECT_TRUE(std::isnan(v[0]));
  EXPECT_EQ(v[1], 31.0f);
}

/// The dispatcher's steps for one expected ensemble, with a pass of our own.
Image renderWith(gl::IpbrPass& pass, GpuMemoryAccount& account, BrickCache& cache, const std::vector<FieldLayer>& layers,
                 const Camera& camera, const RenderSettings& settings) {
  const GridGeometry& grid = cache.source().info().grid;
  gl::EnsembleAccumulator accumulator(account, settings.width, settings.height);
  const BrickOccupancy occupancy(cache.source(), 0, layers);
  gl::TransferFunctionBuffers tfBuffers(account, layers);
  gl::FrameUniformBuffer uniforms(account);
  gl::MeshPass meshes(account, {});
  GpuRenderStats stats;
  pass.prepare(cache, 0, layers, occupancy, stats);
  tfBuffers.bind();
  uniforms.update(gl::makeFrameUniforms(camera, grid, settings, static_cast<int>(layers.size()), {1u, 0u, 0u, 0}));
  uniforms.bind();
  meshes.render(settings.width, settings.height);
  pass.renderEnsemble(accumulator, meshes, IpbrEstimator::Expected);
  accumulator.addedEnsembles(1);
  return accumulator.resolve();
}

TEST(IpbrResidency, SeveralAtlasesRenderTheSameImageAndTooManyAreRefused) {
  REQUIRE_GPU();
  GpuContext context;
  GpuMemoryAccount account("residency", 64 << 20);
  // Two fields (float and uint8) of a smooth blob, so both format groups are used.
  DatasetInfo info;
  info.name.append("atlases");
  info.grid.dims = {24, 24, 24};
  info.grid.origin = glm::dvec3(-11.5);
  info.brickSize = 8;
  FieldInfo f0, f1;
  f0.name.append("a");
  f0.type = ScalarType::Float32;
  f1.name.append("b");
  f1.type = ScalarType::UInt8;
  info.fields = {f0, f1};
  MemoryDataset data(info);
  for (std::int64_t z = 0; z < 24; ++z)
    for (std::int64_t y = 0; y < 24; ++y)
      for (std::int64_t x = 0; x < 24; ++x) {
        const double r2 = double((x - 11) * (x - 11) + (y - 12) * (y - 12) + (z - 13) * (z - 13));
        data.set(0, 0, {x, y, z}, std::exp(-r2 / 40.0));
        data.set(1, 0, {x, y, z}, std::round(255.0 * std::exp(-double((x - 15) * (x - 15) + (y - 9) * (y - 9)) / 30.0)));
      }
  BrickCache cache(data, 1 << 28);
  const std::vector<FieldLayer> layers{
      {0, TransferFunction({{0.0, {1.0, 0.3, 0.1}}, {1.0, {1.0, 1.0, 0.3}}}, {{0.0, 0.0}, {0.1, 0.0}, {1.0, 0.4}}, 1.0)},
      {1, TransferFunction({{0.0, {0.1, 0.3, 1.0}}, {255.0, {0.3, 1.0, 1.0}}}, {{0.0, 0.0}, {40.0, 0.0}, {255.0, 0.3}}, 1.0)}};
  glm::dvec3 lo, hi;
  info.grid.worldBounds(lo, hi);
  const Camera camera = frameBox(lo, hi, 1.0);
  RenderSettings settings;
  settings.width = settings.height = 40;
  settings.threads = 2;
  const Image expected = renderReference(cache, 0, layers, {}, camera, settings);

  // A slot is 12^3 texels: 6,912 bytes as R32F, 1,728 as R8; the 27 bricks are all occupied.
  // At 16 kB per atlas two R32F slots fit one: 14 atlases for the float field, more than
  // kMaxAtlases, so the pass refuses and holds nothing.
  gl::IpbrPass tight(account, 16 << 10);
  EXPECT_THROW(renderWith(tight, account, cache, layers, camera, settings), GpuBudgetExceeded);
  EXPECT_EQ(account.used(GpuMemoryUse::Bricks), 0);

  // At 48 kB: seven R32F slots (4 atlases) and 28 R8 slots (1 atlas) per atlas.
  gl::IpbrPass split(account, 48 << 10);
  const Image floatOnly = renderWith(split, account, cache, {layers[0]}, camera, settings);
  EXPECT_EQ(split.atlasCount(), 4);
  const ImageDifference d = compareImages(floatOnly, renderReference(cache, 0, {layers[0]}, {}, camera, settings));
  std::cout << "  float field in " << split.atlasCount() << " atlases: PSNR " << d.psnr << " dB\n";
  EXPECT_GE(d.psnr, test::kExpectedEstimatorDb); // measured 135.1 dB
  const Image both = renderWith(split, account, cache, layers, camera, settings);
  EXPECT_EQ(split.atlasCount(), 5);
  const ImageDifference e = compareImages(both, expected);
  std::cout << "  both fields in " << split.atlasCount() << " atlases: PSNR " << e.psnr << " dB\n";
  EXPECT_GE(e.psnr, test::kExpectedEstimatorDb); // measured 133.1 dB
}

} // namespace
} // namespace apbr::renderer
