#pragma once
// The protocol version, the limits a server announces and enforces (README section 11), and
// the fixed bounds of every message (README sections 5 to 7).
#include <cstddef>
#include <cstdint>

namespace apbr::protocol {

/// hello.protocol and welcome.protocol. Any change to a message changes it (README section 12):
/// strict parsing makes even an added optional field a breaking change.
inline constexpr int kProtocolVersion = 1;

/// The largest integer a JavaScript number holds exactly: the bound of ids, frame ids and byte
/// counts, so that the browser client never rounds one.
inline constexpr std::int64_t kMaxSafeInteger = (std::int64_t{1} << 53) - 1;
/// Bound of world coordinates and lengths: squared distances stay finite in double precision.
inline constexpr double kMaxCoordinate = 1e15;
inline constexpr std::int64_t kMaxImageSide = 16384;     // viewport and frame sides, pixels
inline constexpr double kMaxDevicePixelRatio = 16.0;
inline constexpr std::int64_t kMaxEnsembles = 4096;      // the renderer's bound per render call
inline constexpr std::int64_t kMaxSteps = 1'000'000;
inline constexpr std::int64_t kMaxHistogramBins = 4096;
inline constexpr double kMaxRate = 1000.0;               // steps per second
inline constexpr double kMaxWaitSeconds = 3600.0;        // script waits
inline constexpr std::int64_t kMaxTextLength = 4096;     // descriptions and error messages
inline constexpr std::int64_t kMaxObjectMembers = 64;    // any JSON object: the largest message (stats) has 27
inline constexpr std::int64_t kMaxDatasets = 1000;
inline constexpr std::int64_t kMaxFieldsPerDataset = 256;
inline constexpr std::int64_t kMaxMeshesPerDataset = 256;
/// Levels of detail listed per dataset: 2^31 voxels halved 31 times is one voxel.
inline constexpr std::int64_t kMaxLevelsPerDataset = 32;
inline constexpr std::int64_t kMaxPresets = 256; // welcome.transfer_function_presets
/// Server messages are read with fixed bounds: the server is trusted more than clients, and a
/// datasets list with a million time values is about 20 MB.
inline constexpr std::size_t kMaxServerMessageBytes = std::size_t{64} << 20;

/// What a session enforces, announced in welcome.limits. The parser uses the first five; the
/// rest are the server's. Each may be configured within the range validate() checks; for the
/// string, point and command counts the default is also the ceiling, which the schema states.
struct Limits {
  std::int64_t maxMessageBytes = std::int64_t{1} << 20;  // checked before parsing
  std::int64_t maxStringLength = 256;                    // names and ids, in code points
  std::int64_t maxTransferFunctionPoints = 4096;         // = renderer TransferFunction::kMaxPoints
  std::int64_t maxScriptCommands = 10000;
  std::int64_t maxJsonDepth = 32;                        // our messages need 6 levels
  std::int64_t maxUnackedFrames = 2;
  std::int64_t maxImageSize = 4096;                      // largest frame width or height
  std::int64_t maxMessagesPerSecond = 240;

  /// Throws std::invalid_argument naming the first limit outside its range (README section 11).
  /// For the server's configuration loader: a bad limit is a configuration error, not a message.
  void validate() const;
  bool operator==(const Limits&) const = default;
};

} // namespace apbr::protocol
