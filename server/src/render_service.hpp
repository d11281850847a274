#pragma once
// What a session asks of the renderer and what comes back, and the interface of the one that
// renders (RenderWorker: the server's render threads; the controller's unit tests: a fake).
#include "apbr/bridge/image_budget.hpp"
#include "apbr/protocol/errors.hpp"
#include "apbr/protocol/messages.hpp"
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/renderer.hpp"
#include "open_dataset.hpp"

#include <algorithm>
#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace apbr::server {

/// How the session's AdaptiveRenderer refines; a change makes a new renderer (the old one's GPU
/// memory is freed first), which render messages do rarely.
struct RefinementKey {
  int movingEnsembles = 2; // I-PBR ensembles per frame while the view changes
  int targetEnsembles = 256;
  double targetRmse = 0.0; // 0: the ensemble target alone
  std::int64_t particleCacheBytes = 0;
  bool lod = true; // levels of detail (config key "lod")
  bool operator==(const RefinementKey&) const = default;
};

struct RenderJob {
  std::shared_ptr<OpenDataset> dataset;
  std::int64_t step = 0;
  std::vector<renderer::FieldLayer> layers;
  renderer::Camera camera;
  int width = 1; // of this frame: reduced while moving
  int height = 1;
  int fullWidth = 1;  // the session's full size: the O-PBR particle radius follows it, so
  int fullHeight = 1; // that moving and still frames share one particle set
  renderer::IpbrEstimator estimator = renderer::IpbrEstimator::Stochastic;
  int lr = 2; // O-PBR particle sets
  RefinementKey refinement;
  renderer::ModeRequest mode = renderer::ModeRequest::Auto;
  std::uint64_t sceneRevision = 0; // bumped by the session for render-setting changes
  std::uint32_t frameKey = 0;      // part of the RNG key, so successive frames differ
  bool playing = false;
  std::vector<std::int64_t> upcomingSteps;
  protocol::Codec codec = protocol::Codec::Jpeg;
  int jpegQuality = 75;
  /// The quality when the frame turns out to be the last of its view (reachesTarget) and
  /// `mayBeFinal`: a full-size frame not played may meet the target at once, and it then stays
  /// on screen, so it is encoded at the still quality whatever the job was asked as.
  int jpegQualityFinal = 95;
  bool mayBeFinal = false;
};

/// A frame is the last of its view when the refinement reached its target and no switch is
/// pending (the other method's frames are yet to come); the session also asks for full size.
inline bool reachesTarget(const renderer::AdaptiveFrameStats& stats) { return stats.refined && !stats.preparing; }

/// What comes back: an encoded frame, "unchanged" (refined and nothing changed: no image),
/// "cancelled" (a newer request of the session stopped it: no image, no error), or the error
/// that replaced it.
struct RenderResult {
  bool ok = false;
  bool cancelled = false;
  protocol::ErrorCode errorCode = protocol::ErrorCode::Internal;
  std::string errorMessage;
  bool unchanged = false;
  std::vector<unsigned char> image; // JPEG or PNG bytes, as `codec`
  protocol::Codec codec = protocol::Codec::Jpeg;
  int width = 0;
  int height = 0;
  protocol::RenderMethod method = protocol::RenderMethod::Opbr;
  renderer::AdaptiveFrameStats stats;
  double renderMs = 0.0;
  double encodeMs = 0.0;
};

using RenderCallback = std::function<void(RenderResult)>; // called on the renderer's thread

/// A session's share of the render time and what it was served (/metrics).
struct SessionService {
  double share = 1.0;
  double servedSeconds = 0.0; // render time; with a turn (GL, cpu_turn) the time its frames held it
};

/// The slices of the turn (GL, or the CPU turn): the time from one slice boundary (or the turn
/// taken) to the next (or the turn given up), the figure the slice deadline bounds.
struct SliceTimes {
  /// Upper bounds of the histogram's buckets, seconds (the last bucket, +Inf, is `count`).
  static constexpr double kBuckets[] = {0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0};
  static constexpr std::size_t kBucketCount = sizeof(kBuckets) / sizeof(kBuckets[0]);
  double deadlineSeconds = 0.0; // 0: no turn (the CPU back end without cpu_turn)
  std::int64_t count = 0;
  double secondsSum = 0.0;
  double longestSeconds = 0.0;
  std::array<std::int64_t, kBucketCount> atMost{}; // slices of at most kBuckets[i] seconds
  void add(double seconds) {
    ++count;
    secondsSum += seconds;
    longestSeconds = std::max(longestSeconds, seconds);
    for (std::size_t i = 0; i < kBucketCount; ++i) atMost[i] += seconds <= kBuckets[i] ? 1 : 0;
  }
};

class RenderService {
public:
  virtual ~RenderService() = default;
  /// Registers a session with its GPU budget and its share of the render time (> 0: sessions
  /// are served render time in proportion to their shares). False when the slots are full.
  virtual bool addSession(std::uint64_t session, std::int64_t budgetBytes, double share) = 0;
  /// Drops the session's pending job and frees its GPU memory.
  virtual void removeSession(std::uint64_t session) = 0;
  /// Replaces the session's pending job; `done` is called once for the job that runs, and never
  /// for one that was replaced or whose session was removed.
  virtual void submit(std::uint64_t session, RenderJob job, RenderCallback done) = 0;
  /// Asks the session's job in progress to stop at its next slice (tile, particle set or
  /// ensembles), and its job still waiting not to start: its `done` then gets a result with
  /// `cancelled`. Nothing when the session has no job. A later submit is not cancelled.
  virtual void cancel(std::uint64_t session) = 0;
  virtual std::int64_t usedBytes() const = 0;  // GPU bytes charged over all sessions
  virtual std::int64_t limitBytes() const = 0; // the server's GPU budget
  /// The back end rendering ("gl", "cpu"); empty while unknown.
  virtual std::string backendName() const { return {}; }
  /// The back end rendering, for the largest image a budget admits (bridge/image_budget.hpp);
  /// none while unknown.
  virtual std::optional<bridge::BackEnd> backEnd() const { return std::nullopt; }
  /// The session's share and render time served; none when unknown.
  virtual std::optional<SessionService> served(std::uint64_t) const { return std::nullopt; }
  /// The turn's slices so far (all zero where there is no turn).
  virtual SliceTimes sliceTimes() const { return {}; }
};

} // namespace apbr::server
