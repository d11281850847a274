// Interoperability with python3-zarr in both directions (DESIGN.md 4: zarr-python is a real peer).
#include "store_test_util.hpp"

#include "test_support.hpp"

#include <gtest/gtest.h>

namespace apbr::test {
namespace {

using renderer::Compressor;
using renderer::ZarrStore;
using renderer::ZarrStoreWriter;

std::string interopScript() { return (sourceDir() / "tests/renderer/store/zarr_interop.py").string(); }

/// The mesh zarr_interop.py's mesh_arrays(n) builds.
renderer::TriangleMesh patternMesh(std::uint32_t n) {
  renderer::TriangleMesh mesh;
  mesh.name = "surface";
  for (std::uint32_t i = 0; i < n; ++i) {
    const auto f = static_cast<float>(i);
    mesh.positions.push_back({f * 0.5f, -f, f * f / 7.0f});
  }
  for (std::uint32_t i = 0; i + 2 < n; ++i) mesh.triangles.push_back({i, i + 1, i + 2});
  mesh.colour = {0.25f, 0.5f, 1.0f};
  mesh.opacity = 0.5f;
  return mesh;
}

std::string compressorName(const testing::TestParamInfo<Compressor>& p) {
  const char* names[] = {"None", "Lz4", "Zstd"};
  return names[static_cast<int>(p.param)];
}

class ZarrPythonReadsOurStore : public testing::TestWithParam<Compressor> {};

TEST_P(ZarrPythonReadsOurStore, EveryValueBrickRangeAndMeshExactly) {
  TempDir dir;
  MemoryDataset data(patternInfo({70, 33, 5}, 16, 3));
  fillPattern(data);
  renderer::StoreWriteOptions options;
  options.compressor = GetParam();
  ZarrStoreWriter writer(dir / "s.zarr", data.info(), options);
  for (std::size_t f = 0; f < data.info().fields.size(); ++f)
    for (std::int64_t t = 0; t < data.info().stepCount(); ++t) writer.writeStep(f, t, *data.slabReader(f, t));
  writer.addMesh(patternMesh(11));
  writer.commit();
  const CommandResult r = runCommand(python() + " " + interopScript() + " check " + (dir / "s.zarr").string());
  EXPECT_EQ(r.exitCode, 0) << r.output;
  EXPECT_NE(r.output.find("OK"), std::string::npos) << r.output;
}

INSTANTIATE_TEST_SUITE_P(Compressors, ZarrPythonReadsOurStore,
                         testing::Values(Compressor::None, Compressor::BloscLz4, Compressor::BloscZstd),
                         compressorName);

TEST(ZarrInterop, WeReadAStoreZarrPythonWroteExactly) {
  TempDir dir;
  const std::filesystem::path path = dir / "py.zarr";
  const CommandResult r = runCommand(python() + " " + interopScript() + " write " + path.string() + " 70 33 5 3 16");
  ASSERT_EQ(r.exitCode, 0) << r.output;

  const ZarrStore store(path);
  MemoryDataset expected(patternInfo({70, 33, 5}, 16, 3));
  fillPattern(expected);
  expected.updateValueRanges();
  const DatasetInfo& info = store.info();
  ASSERT_EQ(info.fields.size(), 4u);
  EXPECT_EQ(info.grid.dims, expected.info().grid.dims);
  EXPECT_EQ(info.timeValues, expected.info().timeValues);
  const renderer::BrickGrid grid = info.brickGrid();
  for (std::size_t f = 0; f < info.fields.size(); ++f) {
    EXPECT_EQ(info.fields[f].type, expected.info().fields[f].type);
    EXPECT_EQ(info.fields[f].missingValue, expected.info().fields[f].missingValue);
    EXPECT_EQ(info.fields[f].valueMin, expected.info().fields[f].valueMin) << info.fields[f].name;
    EXPECT_EQ(info.fields[f].valueMax, expected.info().fields[f].valueMax) << info.fields[f].name;
    for (std::int64_t t = 0; t < info.stepCount(); ++t)
      for (std::int64_t i = 0; i < grid.count(); ++i) {
        const Index3 b = grid.fromLinear(i);
        const renderer::BrickData brick = store.readBrick(f, t, b);
        const Index3 begin = grid.voxelBegin(b);
        const Index3 end = grid.voxelEnd(b);
        int mismatches = 0;
        for (std::int64_t z = begin[2]; z < end[2]; ++z)
          for (std::int64_t y = begin[1]; y < end[1]; ++y)
            for (std::int64_t x = begin[0]; x < end[0]; ++x) {
              const double stored = brick.value(x - begin[0], y - begin[1], z - begin[2]);
              const double want = patternValue(info, f, t, x, y, z);
              if (!sameValue(stored, want) && mismatches++ < 5)
                ADD_FAILURE() << info.fields[f].name << " step " << t << " voxel " << x << "," << y << "," << z << ": "
                              << stored << " != " << want;
            }
        const BrickRange range = store.brickRange(f, t, b);
        const BrickRange want = bruteForceRange(expected, f, t, b);
        EXPECT_TRUE(sameValue(range.min, want.min) && sameValue(range.max, want.max))
            << info.fields[f].name << " step " << t << " brick " << i;
      }
  }
  ASSERT_EQ(info.meshes.size(), 1u);
  const renderer::TriangleMesh mesh = store.readMesh(0);
  const renderer::TriangleMesh want = patternMesh(9);
  EXPECT_EQ(mesh.positions, want.positions);
  EXPECT_EQ(mesh.triangles, want.triangles);
  EXPECT_EQ(mesh.colour, want.colour);
  EXPECT_EQ(mesh.opacity, want.opacity);
}

} // namespace
} // namespace apbr::test
