// The bridge's conversions between protocol and renderer types, and its one exception ->
// error-code map. No sockets, no GL.
#include "apbr/bridge/errors.hpp"
#include "apbr/bridge/render.hpp"
#include "apbr/bridge/translate.hpp"
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/gpu_memory.hpp"
#include "apbr/renderer/presets.hpp"

#include <cmath>
#include <gtest/gtest.h>
#include <stdexcept>

namespace apbr::bridge {
namespace {

TEST(BridgeCamera, RoundTripsThroughTheRendererUnchanged) {
  protocol::Camera camera;
  camera.eye = {3.0, -2.0, 7.5};
  camera.target = {0.5, 0.25, -1.0};
  camera.up = {0.0, 0.0, 1.0};
  camera.projection = protocol::Projection::Orthographic;
  camera.fovYDegrees = 45.0;
  camera.orthoHeight = 2.5;
  camera.nearPlane = 0.5;
  camera.farPlane = 50.0;
  const auto converted = toRenderer(camera);
  EXPECT_EQ(converted.projection, renderer::Projection::Orthographic);
  EXPECT_DOUBLE_EQ(converted.eye.y, -2.0);
  EXPECT_EQ(toProtocol(converted), camera);
}

TEST(BridgeCamera, ImpossibleCameraIsARequestError) {
  protocol::Camera camera;
  camera.eye = {0.0, 0.0, 1.0};
  camera.target = {0.0, 0.0, 0.0};
  camera.up = {0.0, 0.0, 1.0}; // parallel to the view direction
  EXPECT_THROW((void)toRenderer(camera), renderer::RequestError);
}

TEST(BridgeTransferFunction, PointsMessageRoundTripsInDataValues) {
  renderer::FieldInfo field;
  field.name = "density";
  field.valueMin = 10.0;
  field.valueMax = 20.0;
  protocol::TransferFunctionPoints points;
  points.dtRef = 0.5;
  points.colour = {{10.0, {1.0, 0.0, 0.0}}, {20.0, {0.0, 0.0, 1.0}}};
  points.opacity = {{10.0, 0.0}, {15.0, 0.25}, {20.0, 1.0}};
  const auto tf = toRenderer(protocol::TransferFunction{"density", points}, field, 9.0);
  EXPECT_DOUBLE_EQ(tf.dtRef(), 0.5);
  EXPECT_DOUBLE_EQ(tf.alpha(15.0), 0.25);
  const auto back = toProtocol("density", tf);
  EXPECT_EQ(back.field, "density");
  EXPECT_EQ(std::get<protocol::TransferFunctionPoints>(back.definition), points);
}

TEST(BridgeTransferFunction, MissingDtRefTakesTheDefault) {
  renderer::FieldInfo field;
  field.valueMax = 1.0;
  protocol::TransferFunctionPoints points;
  points.colour = {{0.0, {1.0, 1.0, 1.0}}};
  points.opacity = {{0.0, 0.5}};
  EXPECT_DOUBLE_EQ(toRenderer(protocol::TransferFunction{"f", points}, field, 0.125).dtRef(), 0.125);
}

TEST(BridgeTransferFunction, EveryBuiltInPresetResolvesAndAnUnknownOneIsARequestError) {
  renderer::FieldInfo field;
  field.valueMax = 255.0;
  for (const auto& name : renderer::transferFunctionPresetNames())
    EXPECT_NO_THROW(
        (void)toRenderer(protocol::TransferFunction{"f", protocol::TransferFunctionPreset{name}}, field, 1.0))
        << name;
  EXPECT_THROW(
      (void)toRenderer(protocol::TransferFunction{"f", protocol::TransferFunctionPreset{"no-such-preset"}}, field, 1.0),
      renderer::RequestError);
}

TEST(BridgeDataset, DescriptionCarriesGridBoundsFieldsStepsAndMeshes) {
  renderer::DatasetInfo info;
  info.description = "two fields";
  info.grid.dims = {4, 5, 6};
  info.grid.spacing = {0.5, 1.0, 2.0};
  info.grid.origin = {1.0, 0.0, 0.0};
  info.fields = {{"rbc", renderer::ScalarType::UInt8, 0.0, 255.0, std::nullopt, "a.u."},
                 {"p", renderer::ScalarType::Float32, -1.0, 1.0, std::nullopt, ""}};
  info.timeValues = {0.0, 0.5, 1.0};
  renderer::MeshInfo mesh;
  mesh.name = "wall";
  mesh.colour = {1.0f, 0.5f, 0.25f};
  mesh.opacity = 0.5f;
  info.meshes = {mesh};
  const auto d = describe("vessel", info);
  EXPECT_EQ(d.name, "vessel");
  EXPECT_EQ(d.description, "two fields");
  EXPECT_EQ(d.dims, (std::array<std::int64_t, 3>{4, 5, 6}));
  glm::dvec3 lo, hi;
  info.grid.worldBounds(lo, hi);
  EXPECT_EQ(d.boundsMin, (protocol::Vec3{lo.x, lo.y, lo.z}));
  EXPECT_EQ(d.boundsMax, (protocol::Vec3{hi.x, hi.y, hi.z}));
  ASSERT_EQ(d.fields.size(), 2u);
  EXPECT_EQ(d.fields[0].type, protocol::FieldType::UInt8);
  EXPECT_EQ(d.fields[1].type, protocol::FieldType::Float32);
  EXPECT_EQ(d.fields[1].range, (std::array<double, 2>{-1.0, 1.0}));
  EXPECT_EQ(d.fields[0].units, "a.u.");
  EXPECT_EQ(d.steps, 3);
  ASSERT_EQ(d.meshes.size(), 1u);
  EXPECT_EQ(d.meshes[0].colour, (std::array<double, 3>{1.0, 0.5, 0.25}));
  EXPECT_DOUBLE_EQ(d.meshes[0].opacity, 0.5);
}

TEST(BridgeDataset, LevelsListEachLevelsGridHalvedAndTwiceAsCoarse) {
  renderer::DatasetInfo info;
  info.grid.dims = {5, 8, 1};
  info.grid.spacing = {0.5, 1.0, 2.0};
  EXPECT_TRUE(describe("one", info).levels.size() == 1u) << "a single-level store lists level 0";
  const auto d = describe("three", info, 3);
  ASSERT_EQ(d.levels.size(), 3u);
  EXPECT_EQ(d.levels[0].dims, (std::array<std::int64_t, 3>{5, 8, 1}));
  EXPECT_EQ(d.levels[1].dims, (std::array<std::int64_t, 3>{3, 4, 1})); // odd lengths round up, 1 stays 1
  EXPECT_EQ(d.levels[2].dims, (std::array<std::int64_t, 3>{2, 2, 1}));
  EXPECT_EQ(d.levels[0].spacing, (protocol::Vec3{0.5, 1.0, 2.0}));
  EXPECT_EQ(d.levels[2].spacing, (protocol::Vec3{2.0, 4.0, 8.0}));
}

TEST(BridgeDataset, EveryScalarTypeHasItsOwnFieldType) {
  EXPECT_EQ(toProtocol(renderer::ScalarType::UInt8), protocol::FieldType::UInt8);
  EXPECT_EQ(toProtocol(renderer::ScalarType::UInt16), protocol::FieldType::UInt16);
  EXPECT_EQ(toProtocol(renderer::ScalarType::Int16), protocol::FieldType::Int16);
  EXPECT_EQ(toProtocol(renderer::ScalarType::Float32), protocol::FieldType::Float32);
}

TEST(BridgeDataset, HistogramMessageCarriesFieldStepBinsAndRange) {
  renderer::FieldHistogram histogram;
  histogram.bins = {1, 0, 5};
  histogram.range = {2.0, 8.0};
  histogram.voxels = 6;
  const auto message = toProtocol("rbc", 4, histogram);
  EXPECT_EQ(message, (protocol::Histogram{"rbc", 4, {1, 0, 5}, {2.0, 8.0}}));
}

TEST(BridgeRender, ModesEstimatorsMethodsAndReasonsMapOneToOne) {
  EXPECT_EQ(toRenderer(protocol::RenderMode::Auto), renderer::ModeRequest::Auto);
  EXPECT_EQ(toRenderer(protocol::RenderMode::Opbr), renderer::ModeRequest::Opbr);
  EXPECT_EQ(toRenderer(protocol::RenderMode::Ipbr), renderer::ModeRequest::Ipbr);
  EXPECT_EQ(toRenderer(protocol::Estimator::Stochastic), renderer::IpbrEstimator::Stochastic);
  EXPECT_EQ(toRenderer(protocol::Estimator::Expected), renderer::IpbrEstimator::Expected);
  EXPECT_EQ(toProtocol(renderer::Method::Opbr), protocol::RenderMethod::Opbr);
  EXPECT_EQ(toProtocol(renderer::Method::Ipbr), protocol::RenderMethod::Ipbr);
  EXPECT_EQ(toProtocol(renderer::SwitchReason::Fits), protocol::SwitchReason::Fits);
  EXPECT_EQ(toProtocol(renderer::SwitchReason::DoesNotFit), protocol::SwitchReason::DoesNotFit);
  EXPECT_EQ(toProtocol(renderer::SwitchReason::Forced), protocol::SwitchReason::Forced);
  EXPECT_EQ(toProtocol(renderer::SwitchReason::Faster), protocol::SwitchReason::Faster);
}

TEST(BridgeRender, EnsembleTargetLeavesTheRmseTargetOff) {
  protocol::RenderSettings settings;
  settings.mode = protocol::RenderMode::Ipbr;
  settings.estimator = protocol::Estimator::Expected;
  settings.lr = 6;
  settings.ensembles = 3;
  settings.targetQuality = protocol::EnsembleTarget{64};
  const auto r = toRenderer(settings);
  EXPECT_EQ(r.mode, renderer::ModeRequest::Ipbr);
  EXPECT_EQ(r.estimator, renderer::IpbrEstimator::Expected);
  EXPECT_EQ(r.lr, 6);
  EXPECT_EQ(r.movingEnsembles, 3);
  EXPECT_EQ(r.targetEnsembles, 64);
  EXPECT_EQ(r.targetRmse, 0.0);
}

TEST(BridgeRender, PsnrTargetBecomesTheRmseOfReadme57) {
  protocol::RenderSettings settings;
  settings.targetQuality = protocol::PsnrTarget{40.0};
  const auto r = toRenderer(settings);
  EXPECT_EQ(r.targetEnsembles, 0);
  EXPECT_NEAR(r.targetRmse, 0.01, 1e-15); // 20 log10(1 / 0.01) = 40 dB
}

TEST(BridgeStats, CarryTheRendererFiguresAndTheNewestCompletedSwitch) {
  renderer::AdaptiveFrameStats frame;
  frame.method = renderer::Method::Ipbr;
  frame.preparing = renderer::Method::Opbr;
  frame.used = 100;
  frame.dataBytes = 200;
  frame.gpuBytes = 300;
  frame.particleBytes = 40;
  frame.brickBytes = 60;
  frame.deviceFreeBytes = -1;
  frame.ensembles = protocol::kMaxEnsembles + 10;
  frame.switchCount = 3;
  frame.cache.hits = 7;
  frame.cache.misses = 8;
  frame.particleCacheHits = 9;
  frame.particleCacheMisses = 10;
  frame.fallback = "bricks refused";
  renderer::SwitchRecord record;
  record.from = renderer::Method::Opbr;
  record.to = renderer::Method::Ipbr;
  record.reason = renderer::SwitchReason::DoesNotFit;
  record.outcome = renderer::SwitchOutcome::Completed;
  record.requestedAt = 2.0;
  record.endedAt = 2.5;
  frame.lastSwitch = record;
  frame.choice.method = renderer::Method::Opbr;
  frame.choice.reason = renderer::SwitchReason::Faster;
  frame.choice.predicted.opbr = 0.125;
  protocol::Stats stats;
  stats.fps = 12.0; // the session's own figures stay
  fillStats(frame, 42, stats);
  EXPECT_EQ(stats.renderer, protocol::RenderMethod::Ipbr);
  EXPECT_EQ(stats.pendingSwitch, protocol::RenderMethod::Opbr);
  EXPECT_EQ(stats.usedBytes, 100);
  EXPECT_EQ(stats.frustumDataBytes, 200);
  EXPECT_EQ(stats.availableGpuBytes, 300);
  EXPECT_EQ(stats.particleBytes, 40);
  EXPECT_EQ(stats.brickBytes, 60);
  EXPECT_FALSE(stats.deviceFreeBytes.has_value()); // -1: the driver does not say
  EXPECT_EQ(stats.ensembles, protocol::kMaxEnsembles);
  EXPECT_EQ(stats.switches, 3);
  EXPECT_EQ(stats.cacheHits, 7);
  EXPECT_EQ(stats.cacheMisses, 8);
  EXPECT_EQ(stats.particleCacheHits, 9);
  EXPECT_EQ(stats.particleCacheMisses, 10);
  EXPECT_EQ(stats.fallback, "bricks refused");
  ASSERT_TRUE(stats.lastSwitch.has_value());
  EXPECT_EQ(*stats.lastSwitch, (protocol::RendererSwitch{protocol::RenderMethod::Opbr, protocol::RenderMethod::Ipbr,
                                                         protocol::SwitchReason::DoesNotFit, 0.5, 42}));
  EXPECT_EQ(stats.choice, (protocol::MethodChoice{protocol::RenderMethod::Opbr, protocol::SwitchReason::Faster,
                                                   0.125, std::nullopt}));
  EXPECT_EQ(stats.fps, 12.0);
}

TEST(BridgeStats, PendingOrFailedSwitchIsNotTheLastSwitch) {
  for (const auto outcome :
       {renderer::SwitchOutcome::Pending, renderer::SwitchOutcome::Failed, renderer::SwitchOutcome::Cancelled}) {
    renderer::AdaptiveFrameStats frame;
    frame.lastSwitch = renderer::SwitchRecord{};
    frame.lastSwitch->outcome = outcome;
    frame.deviceFreeBytes = 5;
    protocol::Stats stats;
    fillStats(frame, 1, stats);
    EXPECT_FALSE(stats.lastSwitch.has_value());
    EXPECT_EQ(stats.deviceFreeBytes, 5);
    EXPECT_FALSE(stats.fallback.has_value());
  }
}

template <typename E> protocol::ProtocolError mapped(const E& thrown, const protocol::RequestId& id) {
  try {
    throw thrown;
  } catch (...) {
    return toProtocolError(std::current_exception(), id);
  }
}

TEST(BridgeErrors, ProtocolErrorKeepsItsCodeAndItsOwnRequestId) {
  const auto e = mapped(protocol::ProtocolError(protocol::ErrorCode::OutOfRange, "time.step: past", std::int64_t{7}),
                        std::int64_t{9});
  EXPECT_EQ(e.code(), protocol::ErrorCode::OutOfRange);
  EXPECT_STREQ(e.what(), "time.step: past");
  EXPECT_EQ(e.requestId(), protocol::RequestId(std::int64_t{7}));
}

TEST(BridgeErrors, ProtocolErrorWithoutIdAnswersTheGivenOne) {
  const auto e = mapped(protocol::ProtocolError(protocol::ErrorCode::BadJson, "bad"), std::string("req"));
  EXPECT_EQ(e.requestId(), protocol::RequestId(std::string("req")));
}

TEST(BridgeErrors, RendererErrorsMapToTheirCodes) {
  const protocol::RequestId id = std::int64_t{3};
  EXPECT_EQ(mapped(renderer::GpuBudgetExceeded("over"), id).code(), protocol::ErrorCode::BudgetExceeded);
  EXPECT_EQ(mapped(renderer::DataError("corrupt"), id).code(), protocol::ErrorCode::DataError);
  EXPECT_EQ(mapped(renderer::RequestError("bad camera"), id).code(), protocol::ErrorCode::BadValue);
  EXPECT_EQ(mapped(renderer::InvariantError("defect"), id).code(), protocol::ErrorCode::Internal);
  EXPECT_EQ(mapped(std::runtime_error("io"), id).code(), protocol::ErrorCode::Internal);
  const auto e = mapped(renderer::DataError("brick 3 truncated"), id);
  EXPECT_STREQ(e.what(), "brick 3 truncated");
  EXPECT_EQ(e.requestId(), id);
}

TEST(BridgeErrors, SomethingNotAnExceptionIsInternal) {
  try {
    throw 42;
  } catch (...) {
    EXPECT_EQ(toProtocolError(std::current_exception()).code(), protocol::ErrorCode::Internal);
  }
}

} // namespace
} // namespace apbr::bridge
