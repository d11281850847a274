#pragma once
// Every protocol message as a struct (README sections 5 to 7). Field names follow the wire names
// in camelCase; units and ranges are the README's and are checked by the parsers, not here.
#include "apbr/protocol/errors.hpp"
#include "apbr/protocol/limits.hpp"

#include <array>
#include <cstdint>
#include <optional>
#include <string>
#include <string_view>
#include <variant>
#include <vector>

namespace apbr::protocol {

using Vec3 = std::array<double, 3>;

enum class Projection : std::uint8_t { Perspective, Orthographic };
enum class TransferFunctionDomain : std::uint8_t { Data, Normalized };
enum class RenderMode : std::uint8_t { Auto, Opbr, Ipbr };
enum class RenderMethod : std::uint8_t { Opbr, Ipbr };   // what a frame was rendered with
enum class RenderBackend : std::uint8_t { Gl, Cpu };     // which back end renders the session's frames
enum class Estimator : std::uint8_t { Stochastic, Expected };
enum class Codec : std::uint8_t { Jpeg, Png };
enum class FieldType : std::uint8_t { UInt8, UInt16, Int16, Float32 };
enum class SwitchReason : std::uint8_t { Fits, DoesNotFit, Forced, Faster };
enum class ScriptStatus : std::uint8_t { Completed, Cancelled, Failed };

/// The wire spelling of each enum value ("perspective", "does_not_fit", ...).
std::string_view wireName(Projection value);
std::string_view wireName(TransferFunctionDomain value);
std::string_view wireName(RenderMode value);
std::string_view wireName(RenderMethod value);
std::string_view wireName(RenderBackend value);
std::string_view wireName(Estimator value);
std::string_view wireName(Codec value);
std::string_view wireName(FieldType value);
std::string_view wireName(SwitchReason value);
std::string_view wireName(ScriptStatus value);

// ---------------------------------------------------------------------------------------------
// Parts shared by several messages

/// CSS pixels; the server renders round(size * devicePixelRatio) (README 5.1).
struct Viewport {
  std::int64_t width = 1;
  std::int64_t height = 1;
  bool operator==(const Viewport&) const = default;
};

/// The renderer's camera-file form; the defaults are renderer::Camera's. A camera message is a
/// whole camera: what it omits takes these defaults, not the session's current values.
struct Camera {
  Vec3 eye{0.0, 0.0, 1.0};
  Vec3 target{0.0, 0.0, 0.0};
  Vec3 up{0.0, 1.0, 0.0};
  Projection projection = Projection::Perspective;
  double fovYDegrees = 30.0;
  double orthoHeight = 1.0;
  double nearPlane = 0.01;
  double farPlane = 1000.0;
  bool operator==(const Camera&) const = default;
};

struct ColourPoint {
  double value = 0.0;
  std::array<double, 3> colour{1.0, 1.0, 1.0};
  bool operator==(const ColourPoint&) const = default;
};

struct OpacityPoint {
  double value = 0.0;
  double alpha = 0.0; // over dtRef
  bool operator==(const OpacityPoint&) const = default;
};

/// Control points in the renderer's TF JSON form.
struct TransferFunctionPoints {
  std::optional<double> dtRef; // none: the grid's smallest world spacing
  TransferFunctionDomain domain = TransferFunctionDomain::Data;
  std::vector<ColourPoint> colour;
  std::vector<OpacityPoint> opacity;
  bool operator==(const TransferFunctionPoints&) const = default;
};

struct TransferFunctionPreset {
  std::string name;
  bool operator==(const TransferFunctionPreset&) const = default;
};

/// The refinement target once the view is still (README 5.7).
struct EnsembleTarget {
  std::int64_t ensembles = 256;
  bool operator==(const EnsembleTarget&) const = default;
};
struct PsnrTarget {
  double decibels = 40.0; // estimated PSNR of the noise, 20 log10(1 / RMSE_est)
  bool operator==(const PsnrTarget&) const = default;
};
using TargetQuality = std::variant<EnsembleTarget, PsnrTarget>;

// ---------------------------------------------------------------------------------------------
// Client to server (README section 5)

struct Hello {
  std::int64_t protocol = kProtocolVersion;
  Viewport viewport;
  double devicePixelRatio = 1.0;
  std::string client;
  bool operator==(const Hello&) const = default;
};

struct Resize {
  Viewport viewport;
  double devicePixelRatio = 1.0;
  bool operator==(const Resize&) const = default;
};

struct Open {
  std::string dataset;
  bool operator==(const Open&) const = default;
};

// Camera (above) is the camera message's payload as it is.

/// A partial update of Playback: what is empty stays as it is. At least one field is set.
struct Time {
  std::optional<std::int64_t> step;
  std::optional<bool> play;
  std::optional<double> rate;
  std::optional<bool> loop;
  bool operator==(const Time&) const = default;
};

/// One field's whole TF: points, or a preset for the server to resolve.
struct TransferFunction {
  std::string field;
  std::variant<TransferFunctionPoints, TransferFunctionPreset> definition;
  bool operator==(const TransferFunction&) const = default;
};

/// A partial update of RenderSettings: what is empty stays as it is. At least one field is set.
struct Render {
  std::optional<RenderMode> mode;
  std::optional<std::int64_t> lr;
  std::optional<std::int64_t> ensembles;
  std::optional<Estimator> estimator;
  std::optional<TargetQuality> targetQuality;
  std::optional<Codec> codec;
  std::optional<std::int64_t> jpegQualityMoving;
  std::optional<std::int64_t> jpegQualityStill;
  std::optional<double> resolutionScaleMoving;
  bool operator==(const Render&) const = default;
};

/// Acknowledges every frame with an id <= frame (README section 8).
struct Ack {
  std::int64_t frame = 1;
  bool operator==(const Ack&) const = default;
};

/// Script-only commands (README section 9).
struct Wait {
  double seconds = 0.0;
  bool operator==(const Wait&) const = default;
};
struct WaitUntilStill {
  double timeoutSeconds = 60.0;
  bool operator==(const WaitUntilStill&) const = default;
};

using ScriptCommand = std::variant<Open, Camera, Time, TransferFunction, Render, Resize, Wait, WaitUntilStill>;

struct Script {
  std::vector<ScriptCommand> commands;
  bool operator==(const Script&) const = default;
};

struct StatsRequest {
  bool operator==(const StatsRequest&) const = default;
};

struct HistogramRequest {
  std::string field;
  std::optional<std::int64_t> step; // none: the session's current step
  std::int64_t bins = 256;
  bool operator==(const HistogramRequest&) const = default;
};

struct Ping {
  bool operator==(const Ping&) const = default;
};

using ClientPayload = std::variant<Hello, Open, Camera, Time, TransferFunction, Render, Resize, Ack, Script,
                                   StatsRequest, HistogramRequest, Ping>;

/// A client message: the payload and the client's optional request id.
struct ClientMessage {
  RequestId id;
  ClientPayload payload;
  bool operator==(const ClientMessage&) const = default;
};

/// The wire "type" of a payload or script command ("camera", "wait_until_still", ...).
std::string_view wireName(const ClientPayload& payload);
std::string_view wireName(const ScriptCommand& command);

// ---------------------------------------------------------------------------------------------
// Session state: what the partial updates apply to, with the session defaults (README 5.5, 5.7)

struct Playback {
  std::int64_t step = 0;
  bool play = false;
  double rate = 10.0; // steps per second
  bool loop = true;
  bool operator==(const Playback&) const = default;
};

struct RenderSettings {
  RenderMode mode = RenderMode::Auto;
  std::int64_t lr = 2;        // O-PBR particle sets per frame while moving
  std::int64_t ensembles = 2; // I-PBR ensembles per frame while moving
  Estimator estimator = Estimator::Stochastic;
  TargetQuality targetQuality = EnsembleTarget{256};
  Codec codec = Codec::Jpeg;
  std::int64_t jpegQualityMoving = 75;
  std::int64_t jpegQualityStill = 95;
  double resolutionScaleMoving = 0.5;
  bool operator==(const RenderSettings&) const = default;
};

/// Copies the fields the update sets into the state.
void apply(const Time& update, Playback& state);
void apply(const Render& update, RenderSettings& settings);

// ---------------------------------------------------------------------------------------------
// Server to client (README section 6)

struct Welcome {
  std::int64_t protocol = kProtocolVersion;
  std::string server;
  std::string session;
  std::int64_t budgetBytes = 0;
  Limits limits;
  /// The names transfer_function.preset accepts (README 5.6), at most kMaxPresets.
  std::vector<std::string> transferFunctionPresets;
  /// Seconds without a message before the session is closed (README 4), warned before.
  double idleTimeoutSeconds = 300.0;
  /// The most pixels (width x height) a frame of this session may have before a dataset is
  /// open: what the session's budget leaves for the back end's per-pixel buffers (README 6.1).
  /// None while the server does not know its back end yet. `Opened` gives the dataset's own.
  std::optional<std::int64_t> maxImagePixels;
  bool operator==(const Welcome&) const = default;
};

struct FieldDescription {
  std::string name;
  FieldType type = FieldType::UInt8;
  std::optional<std::array<double, 2>> range; // none: the field holds no data
  std::string units;
  bool operator==(const FieldDescription&) const = default;
};

struct MeshDescription {
  std::string name;
  std::array<double, 3> colour{1.0, 1.0, 1.0};
  double opacity = 1.0;
  bool operator==(const MeshDescription&) const = default;
};

/// One level of detail of a multiscale store: level 0 is the full resolution, each next level
/// the 2 x 2 x 2 box mean of the one before (renderer/include/apbr/renderer/zarr_store.hpp).
struct LevelDescription {
  std::array<std::int64_t, 3> dims{1, 1, 1};
  Vec3 spacing{1.0, 1.0, 1.0};
  bool operator==(const LevelDescription&) const = default;
};

struct DatasetDescription {
  std::string name;
  std::string description;
  std::array<std::int64_t, 3> dims{1, 1, 1};
  Vec3 spacing{1.0, 1.0, 1.0};
  Vec3 boundsMin{0.0, 0.0, 0.0}; // axis-aligned world bounds of the volume
  Vec3 boundsMax{0.0, 0.0, 0.0};
  std::vector<FieldDescription> fields;
  std::int64_t steps = 1;
  std::vector<double> timeValues; // one per step
  std::vector<MeshDescription> meshes;
  /// The store's levels of detail, level 0 first (one entry for a single-level store). Optional
  /// on the wire (a message without it reads as no levels listed).
  std::vector<LevelDescription> levels;
  bool operator==(const DatasetDescription&) const = default;
};

struct DatasetList {
  std::vector<DatasetDescription> list;
  bool operator==(const DatasetList&) const = default;
};

/// The session's whole state after open.
struct Opened {
  std::string dataset;
  Camera camera;
  Playback time;
  std::vector<TransferFunction> transferFunctions;
  RenderSettings render;
  /// The most pixels (width x height) a frame of this dataset may have in this session: a
  /// larger one is budget_exceeded (README 6.3).
  std::int64_t maxImagePixels = 0;
  bool operator==(const Opened&) const = default;
};

struct RendererSwitch {
  RenderMethod from = RenderMethod::Opbr;
  RenderMethod to = RenderMethod::Ipbr;
  SwitchReason reason = SwitchReason::Fits;
  double seconds = 0.0; // from the request to the new method's data being ready
  std::int64_t atFrame = 0;
  bool operator==(const RendererSwitch&) const = default;
};

/// What the APBR rule wants for the newest frame and why, with each method's predicted seconds
/// to the target quality (none: too few frames measured, or the method stops short of it).
struct MethodChoice {
  RenderMethod method = RenderMethod::Ipbr;
  SwitchReason reason = SwitchReason::Fits;
  std::optional<double> opbrSeconds;
  std::optional<double> ipbrSeconds;
  bool operator==(const MethodChoice&) const = default;
};

/// The levels of detail of the last frame (README 6.4 `lod`).
struct LevelOfDetail {
  int level = 0;      // the image was drawn from this level (0: full resolution)
  int ipbrLevel = 0;  // I-PBR's level for the view: the one S_D counts
  int levels = 1;     // the dataset's levels
  bool operator==(const LevelOfDetail&) const = default;
};

struct Stats {
  std::optional<RenderMethod> renderer; // none before the first frame
  std::optional<RenderBackend> backend; // none before the first frame
  RenderMode mode = RenderMode::Auto;
  std::optional<RenderMethod> pendingSwitch;
  std::int64_t budgetBytes = 0;
  std::int64_t usedBytes = 0;
  std::optional<std::int64_t> frustumDataBytes; // S_D; none with no dataset open
  std::int64_t availableGpuBytes = 0;           // S_GPU
  std::int64_t particleBytes = 0;
  std::int64_t brickBytes = 0;
  std::optional<std::int64_t> deviceFreeBytes;  // none where the driver does not tell
  double fps = 0.0;
  std::optional<double> latencyMs;
  std::int64_t ensembles = 0;
  std::int64_t step = 0;
  bool still = false;
  std::int64_t framesSent = 0;
  std::int64_t framesDropped = 0;
  std::optional<RendererSwitch> lastSwitch;
  std::int64_t switches = 0;            // completed O-PBR / I-PBR switches of the session
  std::int64_t cacheHits = 0;           // host brick cache of the session's dataset
  std::int64_t cacheMisses = 0;
  std::int64_t particleCacheHits = 0;   // particle sets found in the renderer's cache
  std::int64_t particleCacheMisses = 0; // particle sets generated
  std::int64_t stepsSkipped = 0;        // playback steps passed and never shown
  std::optional<std::string> fallback;  // why the last frame did not do what was asked; none if it did
  std::optional<MethodChoice> choice;   // none before the first frame (or from a server without it)
  std::optional<LevelOfDetail> lod;     // none before the first frame (or from a server without it)
  bool operator==(const Stats&) const = default;
};

struct Histogram {
  std::string field;
  std::int64_t step = 0;
  std::vector<std::int64_t> bins;
  std::array<double, 2> range{0.0, 1.0};
  bool operator==(const Histogram&) const = default;
};

struct ErrorReply {
  ErrorCode code = ErrorCode::Internal;
  std::string message;
  bool fatal = false; // the server closes the connection after it
  bool operator==(const ErrorReply&) const = default;
};

struct Pong {
  bool operator==(const Pong&) const = default;
};

struct ScriptDone {
  ScriptStatus status = ScriptStatus::Completed;
  std::int64_t commandsRun = 0;
  std::int64_t frames = 0;
  bool operator==(const ScriptDone&) const = default;
};

using ServerPayload = std::variant<Welcome, DatasetList, Opened, Stats, Histogram, ErrorReply, Pong, ScriptDone>;

/// A server text message: the payload and the request it answers (empty: none).
struct ServerMessage {
  RequestId requestId;
  ServerPayload payload;
  bool operator==(const ServerMessage&) const = default;
};

std::string_view wireName(const ServerPayload& payload);

/// The JSON header of a binary frame (README section 7).
struct FrameHeader {
  std::int64_t frame = 1;
  RequestId requestId;
  std::int64_t step = 0;
  RenderMethod renderer = RenderMethod::Opbr;
  std::int64_t ensembles = 1;
  std::int64_t width = 1;
  std::int64_t height = 1;
  Codec codec = Codec::Jpeg;
  double renderMs = 0.0;
  double encodeMs = 0.0;
  bool still = false;
  std::int64_t imageBytes = 1; // encodeFrame sets it from the image it is given
  std::optional<std::int64_t> scriptCommand;
  bool operator==(const FrameHeader&) const = default;
};

} // namespace apbr::protocol
