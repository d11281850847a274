#include "apbr/renderer/dataset.hpp"
#include "apbr/renderer/errors.hpp"

#include <gtest/gtest.h>
#include <glm/gtc/matrix_transform.hpp>
#include <nlohmann/json.hpp>

using namespace apbr::renderer;

namespace {

DatasetInfo sampleInfo() {
  DatasetInfo d;
  d.name = "sample";
  d.grid.dims = {70, 33, 5};
  d.grid.spacing = {0.5, 2.0, 3.0};
  d.grid.origin = {1.0, -2.0, 4.0};
  d.grid.transform = glm::rotate(glm::dmat4(1.0), 0.3, glm::dvec3(0, 0, 1));
  d.fields = {{"rbc", ScalarType::UInt8, 0, 255, std::nullopt, ""},
              {"temp", ScalarType::Float32, -2.5, 31.0, std::nullopt, "degC"},
              {"label", ScalarType::Int16, 0, 116, -1.0, ""}};
  d.timeValues = {0.0, 0.5, 1.0};
  d.brickSize = 16;
  d.meshes = {{"wall", {0.8f, 0.4f, 0.3f}, 0.3f}};
  return d;
}

} // namespace

TEST(DatasetInfo, JsonRoundTripKeepsEverything) {
  const DatasetInfo d = sampleInfo();
  const nlohmann::json j = d;
  const auto back = j.get<DatasetInfo>();
  EXPECT_EQ(back.name, d.name);
  EXPECT_EQ(back.grid.dims, d.grid.dims);
  EXPECT_EQ(back.grid.spacing, d.grid.spacing);
  EXPECT_EQ(back.grid.origin, d.grid.origin);
  EXPECT_EQ(back.grid.transform, d.grid.transform);
  ASSERT_EQ(back.fields.size(), 3u);
  EXPECT_EQ(back.fields[1].type, ScalarType::Float32);
  EXPECT_EQ(back.fields[1].units, "degC");
  EXPECT_EQ(back.fields[2].missingValue, std::optional<double>(-1.0));
  EXPECT_FALSE(back.fields[0].missingValue.has_value());
  EXPECT_EQ(back.timeValues, d.timeValues);
  EXPECT_EQ(back.brickSize, 16);
  ASSERT_EQ(back.meshes.size(), 1u);
  EXPECT_FLOAT_EQ(back.meshes[0].opacity, 0.3f);
}

TEST(DatasetInfo, RejectsMalformedMetadataWithAMessage) {
  nlohmann::json j = sampleInfo();
  auto expectError = [](nlohmann::json bad, const std::string& fragment) {
    try {
      (void)bad.get<DatasetInfo>();
      ADD_FAILURE() << "accepted: " << bad.dump();
    } catch (const DataError& e) {
      EXPECT_NE(std::string(e.what()).find(fragment), std::string::npos) << e.what();
    }
  };
  auto bad = j; bad["grid"]["dims"] = {0, 1, 1};           expectError(bad, "dims");
  bad = j; bad["grid"]["spacing"] = {1.0, -1.0, 1.0};      expectError(bad, "spacing");
  bad = j; bad["fields"][0]["type"] = "complex64";         expectError(bad, "complex64");
  bad = j; bad["fields"] = nlohmann::json::array();        expectError(bad, "no fields");
  bad = j; bad["time_values"] = nlohmann::json::array();   expectError(bad, "no time steps");
  bad = j; bad["version"] = 2;                             expectError(bad, "version");
  bad = j; bad.erase("grid");                              expectError(bad, "grid");
  bad = j; bad["brick_size"] = 0;                          expectError(bad, "brick_size");
}

TEST(DatasetInfo, FieldIndexNamesKnownFieldsWhenMissing) {
  const DatasetInfo d = sampleInfo();
  EXPECT_EQ(d.fieldIndex("temp"), 1u);
  try {
    (void)d.fieldIndex("pressure");
    FAIL();
  } catch (const RequestError& e) {
    EXPECT_NE(std::string(e.what()).find("rbc, temp, label"), std::string::npos) << e.what();
  }
}

TEST(GridGeometry, CellVolumeIsTheRealWorldVolume) {
  GridGeometry g;
  g.spacing = {0.5, 2.0, 3.0};
  EXPECT_DOUBLE_EQ(g.cellVolume(), 3.0);
  g.transform = glm::rotate(glm::dmat4(1.0), 0.7, glm::normalize(glm::dvec3(1, 2, 3)));
  EXPECT_NEAR(g.cellVolume(), 3.0, 1e-12); // rotation keeps volume
  EXPECT_NEAR(g.smallestWorldSpacing(), 0.5, 1e-12);
}

TEST(GridGeometry, WorldBoundsCoverTheCellCentredBox) {
  GridGeometry g;
  g.dims = {10, 20, 30};
  g.spacing = {1.0, 2.0, 0.5};
  g.origin = {100.0, 0.0, 0.0};
  glm::dvec3 lo, hi;
  g.worldBounds(lo, hi);
  EXPECT_DOUBLE_EQ(lo.x, 99.5);
  EXPECT_DOUBLE_EQ(hi.x, 109.5);
  EXPECT_DOUBLE_EQ(lo.y, -1.0);
  EXPECT_DOUBLE_EQ(hi.y, 39.0);
  EXPECT_DOUBLE_EQ(hi.z, 14.75);
}

TEST(BrickGrid, CountsAndExtentsClipAtTheGridEnd) {
  const BrickGrid b{{70, 33, 5}, 16};
  EXPECT_EQ(b.counts(), (Index3{5, 3, 1}));
  EXPECT_EQ(b.count(), 15);
  EXPECT_EQ(b.voxelEnd({4, 2, 0}), (Index3{70, 33, 5}));
  EXPECT_EQ(b.voxelBegin({4, 2, 0}), (Index3{64, 32, 0}));
  for (std::int64_t i = 0; i < b.count(); ++i) EXPECT_EQ(b.linear(b.fromLinear(i)), i);
}

TEST(ScalarType, ZarrDtypesRoundTripAndBigEndianIsRejected) {
  for (ScalarType t : {ScalarType::UInt8, ScalarType::UInt16, ScalarType::Int16, ScalarType::Float32})
    EXPECT_EQ(parseZarrDtype(zarrDtype(t)), t);
  EXPECT_THROW(parseZarrDtype(">f4"), DataError);
  EXPECT_THROW(parseZarrDtype("<f8"), DataError);
  EXPECT_THROW(parseScalarTypeName("int64"), DataError);
}
