// The multiscale store (zarr_store.hpp): the pyramid's layout and geometry, the box-mean filter's
// values and error, conservative brick ranges per level, old-layout stores, and what a generic
// Zarr reader (python3-zarr, no APBR code) sees of the levels.
#include "store_test_util.hpp"

#include "test_support.hpp"

#include "store/box_mean.hpp"

#include <nlohmann/json.hpp>

#include <gtest/gtest.h>

#include <cmath>
#include <fstream>
#include <numbers>

namespace apbr::test {
namespace {

namespace fs = std::filesystem;
using renderer::BrickGrid;
using renderer::Compressor;
using renderer::StoreWriteOptions;
using renderer::ZarrStore;
using renderer::ZarrStoreWriter;

nlohmann::json readJson(const fs::path& file) {
  std::ifstream in(file);
  return nlohmann::json::parse(in);
}

/// Voxel (x, y, z) of level `level` read through the store's bricks.
double levelValue(const ZarrStore& store, std::size_t field, std::int64_t step, int level, const Index3& voxel) {
  const std::int64_t b = store.info().brickSize;
  const renderer::BrickData brick = store.readBrick(field, step, level, {voxel[0] / b, voxel[1] / b, voxel[2] / b});
  return brick.value(voxel[0] % b, voxel[1] % b, voxel[2] % b);
}

/// The box mean of the valid level-0 voxels under voxel `v` of `level`, rounded as documented
/// (box_mean.hpp storedMean), or the missing marker: computed voxel by voxel, without the store.
double expectedLevelValue(const MemoryDataset& data, std::size_t field, std::int64_t step, int level, const Index3& v) {
  const FieldInfo& f = data.info().fields[field];
  const Index3& d = data.info().grid.dims;
  const std::int64_t n = std::int64_t{1} << level;
  double sum = 0.0;
  double count = 0.0;
  for (std::int64_t z = v[2] * n; z < std::min((v[2] + 1) * n, d[2]); ++z)
    for (std::int64_t y = v[1] * n; y < std::min((v[1] + 1) * n, d[1]); ++y)
      for (std::int64_t x = v[0] * n; x < std::min((v[0] + 1) * n, d[0]); ++x) {
        const double value = data.get(field, step, {x, y, z});
        if (isMissing(f, value)) continue;
        sum += value;
        count += 1.0;
      }
  if (count == 0.0) return f.type == ScalarType::Float32 ? std::numeric_limits<double>::quiet_NaN() : *f.missingValue;
  return renderer::store::storedMean(f.type, sum / count, f.missingValue);
}

class MultiscaleStore : public testing::Test {
protected:
  void write(DatasetInfo info, StoreWriteOptions options = {}) {
    data_ = std::make_unique<MemoryDataset>(std::move(info));
    fillPattern(*data_);
    writeStore(*data_, path(), std::move(options));
  }
  fs::path path() const { return dir_ / "s.zarr"; }

  TempDir dir_;
  std::unique_ptr<MemoryDataset> data_;
};

TEST(PyramidGeometry, HalvesEachAxisRoundingUpUntilOneBrickHoldsTheLevel) {
  EXPECT_EQ(renderer::levelDims({70, 33, 5}, 1), (Index3{35, 17, 3}));
  EXPECT_EQ(renderer::levelDims({70, 33, 5}, 3), (Index3{9, 5, 1}));
  EXPECT_EQ(renderer::fullLevelCount({70, 33, 5}, 16), 4); // 70, 35, 18, 9
  EXPECT_EQ(renderer::fullLevelCount({16, 16, 16}, 16), 1);
  EXPECT_EQ(renderer::fullLevelCount({768, 160, 160}, 64), 5); // 768, 384, 192, 96, 48
  EXPECT_EQ(renderer::fullLevelCount({3072, 640, 640}, 64), 7);
}

TEST(PyramidGeometry, ACoarseVoxelIsCentredOnTheFineVoxelsItAverages) {
  renderer::GridGeometry grid;
  grid.dims = {8, 8, 8};
  grid.spacing = {0.5, 1.0, 2.0};
  grid.origin = {1.0, -2.0, 3.0};
  const renderer::GridGeometry level2 = renderer::levelGrid(grid, 2);
  EXPECT_EQ(level2.dims, (Index3{2, 2, 2}));
  EXPECT_EQ(level2.spacing, glm::dvec3(2.0, 4.0, 8.0));
  // Coarse voxel 0 averages fine voxels 0..3: their centroid is fine index 1.5.
  EXPECT_EQ(level2.origin, grid.origin + grid.spacing * 1.5);
}

TEST_F(MultiscaleStore, WritesTheFullPyramidAndItsOmeZarrMetadata) {
  write(patternInfo({70, 33, 5}, 16, 2));
  const ZarrStore store(path());
  ASSERT_EQ(store.levelCount(), 4);
  EXPECT_EQ(store.levelBrickGrid(1).dims, (Index3{35, 17, 3}));
  EXPECT_EQ(store.levelBrickGrid(3).counts(), (Index3{1, 1, 1}));
  EXPECT_EQ(store.levelGrid(1).spacing, 2.0 * data_->info().grid.spacing);
  EXPECT_EQ(store.brickBytes(1), 16 * 16 * 16 * 2); // u16: the same at every level
  for (int level = 0; level < 4; ++level) EXPECT_GT(store.storedBytes(level), 0) << level;
  EXPECT_GT(store.storedBytes(0), store.storedBytes(1));

  const nlohmann::json ms = readJson(path() / "u8/.zattrs").at("multiscales");
  ASSERT_EQ(ms.size(), 1u);
  EXPECT_EQ(ms[0].at("version"), "0.4");
  EXPECT_EQ(ms[0].at("axes").size(), 4u);
  EXPECT_EQ(ms[0].at("axes")[0], nlohmann::json({{"name", "t"}, {"type", "time"}}));
  ASSERT_EQ(ms[0].at("datasets").size(), 4u);
  const nlohmann::json& level2 = ms[0].at("datasets")[2];
  EXPECT_EQ(level2.at("path"), "2");
  // spacing (0.5, 0.25, 2.0) and origin (1, -2, 3) of patternInfo, in t, z, y, x order.
  EXPECT_EQ(level2.at("coordinateTransformations")[0],
            nlohmann::json({{"type", "scale"}, {"scale", {1.0, 8.0, 1.0, 2.0}}}));
  EXPECT_EQ(level2.at("coordinateTransformations")[1],
            nlohmann::json({{"type", "translation"}, {"translation", {0.0, 6.0, -1.625, 1.75}}}));
  EXPECT_EQ(readJson(path() / "u8/2/.zarray").at("shape"), nlohmann::json({2, 2, 9, 18}));
  EXPECT_EQ(readJson(path() / "brick_range/u8/2/.zarray").at("shape"), nlohmann::json({2, 1, 1, 2, 2}));
}

TEST_F(MultiscaleStore, LevelsOptionWritesLevelZeroOnlyOrAShorterPyramid) {
  StoreWriteOptions one;
  one.levels = 1;
  write(singleFieldInfo(ScalarType::UInt8, {70, 33, 5}, 16, 1), one);
  EXPECT_EQ(ZarrStore(path()).levelCount(), 1);
  EXPECT_FALSE(fs::exists(path() / "u8/1"));
  expectRequestError([&] { (void)ZarrStore(path()).readBrick(0, 0, 1, {0, 0, 0}); }, "level 1 out of range");

  TempDir other;
  StoreWriteOptions many;
  many.levels = 99; // more than a full pyramid: the full pyramid
  writeStore(*data_, other / "s.zarr", many);
  EXPECT_EQ(ZarrStore(other / "s.zarr").levelCount(), 4);
}

TEST_F(MultiscaleStore, EveryCoarseVoxelIsTheBoxMeanOfTheValidLevelZeroVoxelsItCovers) {
  write(patternInfo({37, 19, 11}, 8, 2)); // odd on every axis at every level; the missing brick at step 0
  const ZarrStore store(path());
  ASSERT_EQ(store.levelCount(), 4);
  for (std::size_t f = 0; f < store.info().fields.size(); ++f)
    for (std::int64_t t = 0; t < 2; ++t)
      for (int level = 1; level < store.levelCount(); ++level) {
        const Index3 d = store.levelBrickGrid(level).dims;
        int mismatches = 0;
        for (std::int64_t z = 0; z < d[2]; ++z)
          for (std::int64_t y = 0; y < d[1]; ++y)
            for (std::int64_t x = 0; x < d[0]; ++x) {
              const double stored = levelValue(store, f, t, level, {x, y, z});
              const double want = expectedLevelValue(*data_, f, t, level, {x, y, z});
              if (!sameValue(stored, want) && mismatches++ < 5)
                ADD_FAILURE() << store.info().fields[f].name << " step " << t << " level " << level << " voxel " << x
                              << "," << y << "," << z << ": " << stored << " != " << want;
            }
      }
}

TEST_F(MultiscaleStore, ACoarseBrickRangeContainsEveryFinerValueItCovers) {
  write(patternInfo({37, 19, 11}, 4, 2));
  const ZarrStore store(path());
  const std::int64_t b = store.info().brickSize;
  ASSERT_GE(store.levelCount(), 4);
  for (std::size_t f = 0; f < store.info().fields.size(); ++f) {
    const FieldInfo& field = store.info().fields[f];
    for (std::int64_t t = 0; t < 2; ++t)
      for (int level = 1; level < store.levelCount(); ++level) {
        const BrickGrid coarse = store.levelBrickGrid(level);
        for (std::int64_t i = 0; i < coarse.count(); ++i) {
          const Index3 brick = coarse.fromLinear(i);
          const BrickRange range = store.brickRange(f, t, level, brick);
          // Every level from 0 to this one, every voxel under the brick: inside its range.
          double lo = std::numeric_limits<double>::infinity();
          double hi = -lo;
          for (int finer = 0; finer <= level; ++finer) {
            const std::int64_t n = std::int64_t{1} << (level - finer);
            const Index3 d = store.levelBrickGrid(finer).dims;
            for (std::int64_t z = brick[2] * b * n; z < std::min((brick[2] + 1) * b * n, d[2]); ++z)
              for (std::int64_t y = brick[1] * b * n; y < std::min((brick[1] + 1) * b * n, d[1]); ++y)
                for (std::int64_t x = brick[0] * b * n; x < std::min((brick[0] + 1) * b * n, d[0]); ++x) {
                  const double v = levelValue(store, f, t, finer, {x, y, z});
                  if (isMissing(field, v)) continue;
                  ASSERT_TRUE(v >= range.min && v <= range.max)
                      << field.name << " step " << t << " level " << level << " brick " << i << ": level " << finer
                      << " value " << v << " outside [" << range.min << ", " << range.max << "]";
                  if (finer == 0) {
                    lo = std::min(lo, v);
                    hi = std::max(hi, v);
                  }
                }
          }
          // And exact: the range is that of the level-0 voxels, not wider.
          if (lo > hi) EXPECT_TRUE(range.allMissing()) << field.name << " level " << level << " brick " << i;
          else EXPECT_TRUE(range.min == static_cast<float>(lo) && range.max == static_cast<float>(hi))
              << field.name << " level " << level << " brick " << i;
        }
      }
  }
}

TEST_F(MultiscaleStore, AllMissingRegionStaysMissingAtCoarseLevels) {
  // patternInfo's brick (1, 0, 0) of step 0 is all missing: at level 1 with bricks of 16 over
  // 64 x 16 x 16 voxels it is the coarse voxels [8, 16) x [0, 8) x [0, 8).
  write(patternInfo({64, 16, 16}, 16, 1));
  const ZarrStore store(path());
  for (std::size_t f : {std::size_t{0}, std::size_t{2}, std::size_t{3}}) { // u8, i16 (missing values), f32 (NaN)
    const FieldInfo& field = store.info().fields[f];
    EXPECT_TRUE(isMissing(field, levelValue(store, f, 0, 1, {8, 0, 0}))) << field.name;
    EXPECT_TRUE(isMissing(field, levelValue(store, f, 0, 1, {15, 7, 7}))) << field.name;
    EXPECT_FALSE(isMissing(field, levelValue(store, f, 0, 1, {16, 0, 0}))) << field.name;
  }
}

TEST(BoxMean, IntegerMeanThatRoundsOntoTheMissingMarkerMovesToTheSideOfTheMean) {
  using renderer::store::storedMean;
  EXPECT_EQ(storedMean(ScalarType::UInt8, 7.25, 7.0), 8.0); // inputs such as 6, 8, 8, 7.. cannot be 7
  EXPECT_EQ(storedMean(ScalarType::UInt8, 6.75, 7.0), 6.0);
  EXPECT_EQ(storedMean(ScalarType::UInt8, 7.0, 7.0), 6.0);
  EXPECT_EQ(storedMean(ScalarType::UInt8, 7.25, std::nullopt), 7.0);
  EXPECT_EQ(storedMean(ScalarType::Int16, -2.5, std::nullopt), -3.0); // half away from zero
}

/// A float32 field of `dims` whose level-0 voxel (x, y, z) is f(x, y, z) in index units.
template <typename F> MemoryDataset analyticField(Index3 dims, std::int64_t brickSize, F&& f) {
  DatasetInfo info = singleFieldInfo(ScalarType::Float32, dims, brickSize, 1);
  info.grid.spacing = glm::dvec3(1.0);
  info.grid.origin = glm::dvec3(0.0);
  MemoryDataset data(info);
  for (std::int64_t z = 0; z < dims[2]; ++z)
    for (std::int64_t y = 0; y < dims[1]; ++y)
      for (std::int64_t x = 0; x < dims[0]; ++x)
        data.set(0, 0, {x, y, z}, static_cast<float>(f(double(x), double(y), double(z))));
  return data;
}

TEST(BoxMean, ExactOnAConstantField) {
  TempDir dir;
  for (ScalarType type : {ScalarType::UInt8, ScalarType::Float32}) {
    DatasetInfo info = singleFieldInfo(type, {21, 10, 7}, 4, 1);
    info.fields[0].missingValue.reset();
    MemoryDataset data(info);
    for (std::int64_t z = 0; z < 7; ++z)
      for (std::int64_t y = 0; y < 10; ++y)
        for (std::int64_t x = 0; x < 21; ++x) data.set(0, 0, {x, y, z}, 37.0);
    const fs::path path = dir / (std::string(renderer::scalarTypeName(type)) + ".zarr");
    writeStore(data, path);
    const ZarrStore store(path);
    ASSERT_EQ(store.levelCount(), 4);
    for (int level = 1; level < 4; ++level) {
      const Index3 d = store.levelBrickGrid(level).dims;
      for (std::int64_t z = 0; z < d[2]; ++z)
        for (std::int64_t y = 0; y < d[1]; ++y)
          for (std::int64_t x = 0; x < d[0]; ++x)
            ASSERT_EQ(levelValue(store, 0, 0, level, {x, y, z}), 37.0) << "level " << level;
    }
  }
}

TEST(BoxMean, ExactOnALinearFieldAtTheCentroidOfTheVoxelsItAverages) {
  // The mean of a linear function over a box of samples is its value at their centroid: the
  // coarse voxel's centre (levelGrid) inside, and the centroid of the voxels that exist at an
  // odd edge. Values are multiples of 1/8 below 2^10, so every sum and mean is exact in float32.
  const auto f = [](double x, double y, double z) { return 3.0 + 0.5 * x - 0.25 * y + 2.0 * z; };
  TempDir dir;
  const MemoryDataset data = analyticField({21, 10, 7}, 4, f);
  writeStore(data, dir / "s.zarr");
  const ZarrStore store(dir / "s.zarr");
  const Index3 fine = data.info().grid.dims;
  for (int level = 1; level < store.levelCount(); ++level) {
    const std::int64_t n = std::int64_t{1} << level;
    const Index3 d = store.levelBrickGrid(level).dims;
    for (std::int64_t z = 0; z < d[2]; ++z)
      for (std::int64_t y = 0; y < d[1]; ++y)
        for (std::int64_t x = 0; x < d[0]; ++x) {
          // Centroid of fine indices [v n, min((v + 1) n, dims) - 1] on each axis.
          const auto centroid = [n](std::int64_t v, std::int64_t dims) {
            return 0.5 * static_cast<double>(v * n + std::min((v + 1) * n, dims) - 1);
          };
          const double want = f(centroid(x, fine[0]), centroid(y, fine[1]), centroid(z, fine[2]));
          ASSERT_EQ(levelValue(store, 0, 0, level, {x, y, z}), want) << "level " << level << " voxel " << x << "," << y << "," << z;
        }
    // Inside, the centroid is the voxel's centre in levelGrid: index (v + 1/2) n - 1/2 of level 0.
    const renderer::GridGeometry g = store.levelGrid(level);
    EXPECT_EQ(g.origin.x, 0.5 * static_cast<double>(n - 1));
    EXPECT_EQ(g.spacing.x, static_cast<double>(n));
  }
}

TEST(BoxMean, SmoothFieldAtLevelOneIsWithinTheSecondOrderBoundAndBeatsDecimation) {
  // f = sin(k x) sin(k y) sin(k z) at the level-0 voxel centres (unit spacing). Level-1 voxel c
  // averages the 8 samples at c +- 1/2 per axis, and mean(sin(k(c +- 1/2))) = sin(k c) cos(k / 2)
  // per axis, so the box mean is f(c) cos^3(k / 2): its error against the analytic field at the
  // level-1 sample position is |f(c)| (1 - cos^3(k / 2)) <= 1 - cos^3(k / 2) (~ 3 k^2 / 8, second
  // order). Decimation (fine voxel 2i for coarse voxel i) samples f at c - 1/2: first order,
  // up to ~ sqrt(3) k / 2. Float32 storage adds at most 2^-24 relative to each sample and mean.
  const double k = 2.0 * std::numbers::pi / 16.0; // 16 voxels a period: a smooth field
  const auto f = [k](double x, double y, double z) { return std::sin(k * x) * std::sin(k * y) * std::sin(k * z); };
  TempDir dir;
  const MemoryDataset data = analyticField({32, 32, 32}, 16, f);
  writeStore(data, dir / "s.zarr");
  const ZarrStore store(dir / "s.zarr");
  ASSERT_EQ(store.levelCount(), 2);
  const renderer::GridGeometry g = store.levelGrid(1);
  const double bound = 1.0 - std::pow(std::cos(k / 2.0), 3) + 4.0 * std::ldexp(1.0, -24);
  double worst = 0.0;
  double worstDecimation = 0.0;
  for (std::int64_t z = 0; z < 16; ++z)
    for (std::int64_t y = 0; y < 16; ++y)
      for (std::int64_t x = 0; x < 16; ++x) {
        const glm::dvec3 c = g.origin + g.spacing * glm::dvec3(double(x), double(y), double(z)); // level-0 index units
        const double analytic = f(c.x, c.y, c.z);
        worst = std::max(worst, std::abs(levelValue(store, 0, 0, 1, {x, y, z}) - analytic));
        worstDecimation = std::max(worstDecimation, std::abs(data.get(0, 0, {2 * x, 2 * y, 2 * z}) - analytic));
      }
  EXPECT_LE(worst, bound);
  EXPECT_GE(worst, 0.5 * bound); // the bound is the real size of the error, not a loose one
  EXPECT_GT(worstDecimation, 3.0 * worst);
  std::printf("level-1 error of a 16-voxel-period sine: box mean %.4g (bound %.4g), decimation %.4g\n", worst, bound,
              worstDecimation);
}

/// Turns a one-level store of this layout into the layout before levels: the field's level-0
/// array as the field's directory, its brick ranges likewise, no multiscales group.
void toLayoutBeforeLevels(const fs::path& store, const std::string& field) {
  for (const fs::path& group : {store / field, store / "brick_range" / field}) {
    fs::remove(group / ".zgroup");
    fs::remove(group / ".zattrs");
    for (const auto& entry : fs::directory_iterator(group / "0")) fs::rename(entry.path(), group / entry.path().filename());
    fs::remove(group / "0");
  }
}

TEST_F(MultiscaleStore, AStoreWrittenBeforeLevelsOpensAsOneLevel) {
  StoreWriteOptions one;
  one.levels = 1;
  write(singleFieldInfo(ScalarType::UInt16, {40, 20, 5}, 16, 2), one);
  toLayoutBeforeLevels(path(), "u16");
  ASSERT_TRUE(fs::exists(path() / "u16/.zarray"));
  ASSERT_FALSE(fs::exists(path() / "u16/.zattrs"));
  const ZarrStore store(path());
  EXPECT_EQ(store.levelCount(), 1);
  EXPECT_GT(store.storedBytes(), 0);
  const BrickGrid grid = store.info().brickGrid();
  for (std::int64_t t = 0; t < 2; ++t)
    for (std::int64_t i = 0; i < grid.count(); ++i) {
      const Index3 b = grid.fromLinear(i);
      const BrickRange range = store.brickRange(0, t, 0, b);
      const BrickRange want = bruteForceRange(*data_, 0, t, b);
      EXPECT_TRUE(sameValue(range.min, want.min) && sameValue(range.max, want.max)) << i;
      const Index3 begin = grid.voxelBegin(b);
      EXPECT_EQ(store.readBrick(0, t, 0, b).value(1, 2, 3), data_->get(0, t, {begin[0] + 1, begin[1] + 2, begin[2] + 3}));
    }
  expectRequestError([&] { (void)store.brickRange(0, 0, 1, {0, 0, 0}); }, "level 1 out of range");
}

TEST_F(MultiscaleStore, ZarrPythonSeesTheLevelsAsOmeZarrMultiscales) {
  write(patternInfo({37, 19, 11}, 8, 2));
  const std::string script = (sourceDir() / "tests/renderer/store/multiscale_interop.py").string();
  const CommandResult r = runCommand(python() + " " + script + " check " + path().string());
  EXPECT_EQ(r.exitCode, 0) << r.output;
  EXPECT_NE(r.output.find("OK"), std::string::npos) << r.output;
}

void editJson(const fs::path& file, const std::function<void(nlohmann::json&)>& edit) {
  nlohmann::json j = readJson(file);
  edit(j);
  std::ofstream(file, std::ios::trunc) << j.dump();
}

TEST_F(MultiscaleStore, DamagedMultiscalesMetadataIsADataErrorNamingTheFile) {
  write(singleFieldInfo(ScalarType::Float32, {40, 20, 5}, 8, 1)); // 4 levels: 40, 20, 10, 5 along x
  const fs::path attrs = path() / "f32/.zattrs";
  const nlohmann::json good = readJson(attrs);
  editJson(attrs, [](nlohmann::json& j) { j["multiscales"][0]["datasets"][1]["path"] = "../u8"; });
  expectDataError([&] { ZarrStore store(path()); }, "dataset 1 is not at path \"1\"");
  editJson(attrs, [&](nlohmann::json& j) {
    j = good;
    j["multiscales"][0]["version"] = "0.5";
  });
  expectDataError([&] { ZarrStore store(path()); }, "f32/.zattrs': multiscales version");
  editJson(attrs, [&](nlohmann::json& j) {
    j = good;
    for (int level = 4; level < 7; ++level) j["multiscales"][0]["datasets"].push_back(nlohmann::json::object({{"path", std::to_string(level)}}));
  });
  expectDataError([&] { ZarrStore store(path()); }, "more than the 4 of a full pyramid");
  fs::remove(attrs);
  expectDataError([&] { ZarrStore store(path()); }, "the levels of a multiscale field");
}

TEST_F(MultiscaleStore, CoarseLevelArrayOfTheWrongShapeOrAbsentIsADataError) {
  write(singleFieldInfo(ScalarType::Float32, {40, 20, 5}, 8, 1));
  editJson(path() / "f32/2/.zarray", [](nlohmann::json& j) { j["shape"] = {1, 2, 5, 11}; }); // level 2 is 10 x 5 x 2
  expectDataError([&] { ZarrStore store(path()); }, "f32/2/.zarray': shape [1, 2, 5, 11] does not match");
  editJson(path() / "f32/2/.zarray", [](nlohmann::json& j) { j["shape"] = {1, 2, 5, 10}; });
  ASSERT_NO_THROW(ZarrStore store(path()));
  fs::remove(path() / "brick_range/f32/1/0.0.0.0.0");
  expectDataError([&] { ZarrStore store(path()); }, "brick_range/f32/1/0.0.0.0.0' is missing");
}

} // namespace
} // namespace apbr::test
