#pragma once
// One instance of every message, with values away from the defaults and every optional part
// present in at least one of them, for the round-trip, schema and fuzz tests.
#include "apbr/protocol/messages.hpp"

#include <vector>

namespace apbr::protocol::test {

inline Camera sampleCamera() {
  Camera camera;
  camera.eye = {128.0, -40.0, 190.0};
  camera.target = {128.0, 32.0, 32.0};
  camera.up = {0.0, 0.0, 1.0};
  camera.projection = Projection::Orthographic;
  camera.fovYDegrees = 45.5;
  camera.orthoHeight = 210.25;
  camera.nearPlane = 0.125;
  camera.farPlane = 2000.0;
  return camera;
}

inline TransferFunction samplePointsTransferFunction() {
  TransferFunctionPoints points;
  points.dtRef = 0.75;
  points.domain = TransferFunctionDomain::Normalized;
  points.colour = {{0.0, {0.55, 0.05, 0.05}}, {0.5, {0.85, 0.12, 0.1}}, {1.0, {0.95, 0.3, 0.25}}};
  points.opacity = {{0.0, 0.0}, {0.25, 0.0}, {0.25, 0.1}, {1.0, 0.6}};
  return {"rbc", points};
}

inline TransferFunction sampleDataTransferFunction() {
  TransferFunctionPoints points; // no dt_ref: the server's default
  points.colour = {{-3.5e12, {0.0, 0.0, 1.0}}, {1e-300, {1.0, 1.0, 1.0}}};
  points.opacity = {{-1.0, 1.0}};
  return {"platelets", points};
}

inline TransferFunction samplePresetTransferFunction() { return {"platelets", TransferFunctionPreset{"platelet"}}; }

inline Render sampleRender() {
  Render render;
  render.mode = RenderMode::Ipbr;
  render.lr = 15;
  render.ensembles = 50;
  render.estimator = Estimator::Expected;
  render.targetQuality = PsnrTarget{38.5};
  render.codec = Codec::Png;
  render.jpegQualityMoving = 60;
  render.jpegQualityStill = 99;
  render.resolutionScaleMoving = 0.25;
  return render;
}

inline RenderSettings sampleRenderSettings() {
  RenderSettings settings;
  apply(sampleRender(), settings);
  settings.targetQuality = EnsembleTarget{1024};
  return settings;
}

/// Every client message type, several forms of the ones with variants.
inline std::vector<ClientMessage> sampleClientMessages() {
  Hello hello;
  hello.viewport = {1280, 720};
  hello.devicePixelRatio = 2.25;
  hello.client = "apbr-web 0.1.0 \u00e9";
  Time time;
  time.step = 12;
  time.play = true;
  time.rate = 7.5;
  time.loop = false;
  Time playOnly;
  playOnly.play = false;
  Render oneField;
  oneField.targetQuality = EnsembleTarget{64};
  Script script;
  script.commands = {Open{"bloodflow"},     Resize{{320, 240}, 1.0},  sampleRender(),
                     samplePresetTransferFunction(), samplePointsTransferFunction(), sampleCamera(),
                     WaitUntilStill{30.0},  time,                     Wait{0.5},
                     WaitUntilStill{}};
  HistogramRequest histogram;
  histogram.field = "rbc";
  histogram.step = 4;
  histogram.bins = 128;
  HistogramRequest histogramDefaults;
  histogramDefaults.field = "platelets";
  return {
      {std::int64_t{1}, hello},
      {std::string("o-1"), Open{"bloodflow"}},
      {std::int64_t{-kMaxSafeInteger}, sampleCamera()},
      {{}, Camera{}},
      {std::int64_t{kMaxSafeInteger}, time},
      {{}, playOnly},
      {std::string("tf"), samplePointsTransferFunction()},
      {{}, sampleDataTransferFunction()},
      {{}, samplePresetTransferFunction()},
      {std::int64_t{5}, sampleRender()},
      {{}, oneField},
      {std::int64_t{6}, Resize{{800, 600}, 1.5}},
      {{}, Ack{17}},
      {std::string("path-\u20ac"), script},
      {std::int64_t{7}, StatsRequest{}},
      {std::int64_t{8}, histogram},
      {{}, histogramDefaults},
      {std::int64_t{9}, Ping{}},
  };
}

inline Stats sampleStats() {
  Stats stats;
  stats.renderer = RenderMethod::Ipbr;
  stats.backend = RenderBackend::Cpu;
  stats.mode = RenderMode::Auto;
  stats.pendingSwitch = RenderMethod::Opbr;
  stats.budgetBytes = std::int64_t{1} << 30;
  stats.usedBytes = 52428800;
  stats.frustumDataBytes = 41943040;
  stats.availableGpuBytes = 1021313024;
  stats.particleBytes = 123;
  stats.brickBytes = 41943040;
  stats.deviceFreeBytes = kMaxSafeInteger;
  stats.fps = 9.5;
  stats.latencyMs = 84.25;
  stats.ensembles = 64;
  stats.step = 99;
  stats.still = true;
  stats.framesSent = 120;
  stats.framesDropped = 3;
  stats.lastSwitch = RendererSwitch{RenderMethod::Opbr, RenderMethod::Ipbr, SwitchReason::DoesNotFit, 0.41, 97};
  stats.switches = 2;
  stats.cacheHits = 420;
  stats.cacheMisses = 37;
  stats.particleCacheHits = 6;
  stats.particleCacheMisses = 2;
  stats.stepsSkipped = 5;
  stats.fallback = "I-PBR bricks refused, this frame in O-PBR";
  stats.choice = MethodChoice{RenderMethod::Opbr, SwitchReason::Faster, 0.25, std::nullopt};
  return stats;
}

/// Every server message type; stats with and without its nullable fields.
inline std::vector<ServerMessage> sampleServerMessages() {
  Welcome welcome;
  welcome.server = "apbr-server 0.1.0";
  welcome.session = "s-3f9a";
  welcome.budgetBytes = std::int64_t{1} << 30;
  welcome.limits.maxUnackedFrames = 3;
  welcome.limits.maxStringLength = 128;
  welcome.transferFunctionPresets = {"ct-bone", "rbc"};
  welcome.idleTimeoutSeconds = 120.5;
  welcome.maxImagePixels = std::int64_t{13421772};
  Welcome welcomeBeforeTheBackEnd = welcome; // the back end not known yet: max_image_pixels null
  welcomeBeforeTheBackEnd.maxImagePixels.reset();

  DatasetDescription dataset;
  dataset.name = "bloodflow";
  dataset.description = "synthetic vessel, two fields";
  dataset.dims = {384, 80, 80};
  dataset.spacing = {1.0, 0.5, 0.25};
  dataset.boundsMin = {-0.5, -0.25, -0.125};
  dataset.boundsMax = {383.5, 39.75, 19.875};
  dataset.fields = {{"rbc", FieldType::UInt8, std::array<double, 2>{0.0, 255.0}, ""},
                    {"pressure", FieldType::Float32, std::array<double, 2>{-1.5, 2.5e5}, "Pa"},
                    {"empty", FieldType::Int16, std::nullopt, "mol/l"}};
  dataset.steps = 3;
  dataset.timeValues = {0.0, 0.1, 0.2};
  dataset.meshes = {{"wall", {0.8, 0.7, 0.6}, 0.3}};
  DatasetDescription bare;
  bare.name = "bare";
  bare.timeValues = {0.0};

  Opened opened;
  opened.dataset = "bloodflow";
  opened.camera = sampleCamera();
  opened.time = {3, true, 12.5, false};
  opened.transferFunctions = {samplePointsTransferFunction(), sampleDataTransferFunction(), samplePresetTransferFunction()};
  opened.render = sampleRenderSettings();
  opened.maxImagePixels = 3276800;

  Stats empty; // a fresh session: nothing known yet

  Histogram histogram{"rbc", 4, {10, 0, 3, kMaxSafeInteger}, {0.0, 255.0}};
  return {
      {std::int64_t{1}, welcome},
      {std::int64_t{2}, welcomeBeforeTheBackEnd},
      {std::int64_t{1}, DatasetList{{dataset, bare}}},
      {{}, DatasetList{}},
      {std::string("o1"), opened},
      {{}, sampleStats()},
      {std::int64_t{7}, empty},
      {std::int64_t{8}, histogram},
      {std::int64_t{4}, ErrorReply{ErrorCode::OutOfRange, "camera.fov_y_deg: 200 is outside (0, 180)", false}},
      {{}, ErrorReply{ErrorCode::ServerFull, "", true}},
      {std::int64_t{9}, Pong{}},
      {std::string("path-1"), ScriptDone{ScriptStatus::Cancelled, 4, 31}},
  };
}

inline std::vector<FrameHeader> sampleFrameHeaders() {
  FrameHeader moving;
  moving.frame = 42;
  moving.requestId = std::int64_t{12};
  moving.step = 3;
  moving.renderer = RenderMethod::Ipbr;
  moving.ensembles = 16;
  moving.width = 640;
  moving.height = 360;
  moving.codec = Codec::Jpeg;
  moving.renderMs = 35.25;
  moving.encodeMs = 2.125;
  moving.imageBytes = 48211;
  FrameHeader still = moving;
  still.frame = kMaxSafeInteger;
  still.requestId = std::string("path-1");
  still.codec = Codec::Png;
  still.still = true;
  still.scriptCommand = 9999;
  still.renderer = RenderMethod::Opbr;
  FrameHeader first; // all defaults, no request id
  return {moving, still, first};
}

} // namespace apbr::protocol::test
