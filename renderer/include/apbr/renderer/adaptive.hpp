#pragma once
// The adaptive controller's decisions (DESIGN.md 2, APBR; issue 4), GL-free and clock-free: what
// I-PBR would need on the GPU (S_D) and what there is (S_GPU), when to switch between O-PBR and
// I-PBR, how many ensembles to render this frame, and which time step to show while playing.
// Every time is passed in by the caller (seconds on any monotonic clock), so tests are exact.
#include "apbr/renderer/brick_occupancy.hpp"
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/gpu_memory.hpp"
#include "apbr/renderer/gpu_renderer.hpp" // GpuMethod

#include <cmath>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <functional>
#include <optional>
#include <vector>

namespace apbr::renderer {

// ---------------------------------------------------------------------------------------------
// S_D and S_GPU

/// Voxels of apron on each side of a resident brick: trilinear reads at p touch floor(p) and
/// floor(p) + 1, the central differences at p -+ 1 touch floor(p) - 1 ... floor(p) + 2, and a
/// sample belongs to the brick of its lower corner (BrickOccupancy's rule) with floor(p) = -1 just
/// inside the low face; two voxels below and two above cover every read. This header is the one
/// place of the rule: the GL residency (gl::kBrickApron) is defined from it, so S_D is exactly what
/// I-PBR charges.
inline constexpr std::int64_t kResidentBrickApron = 2;

/// How a field's voxels are stored on the GPU for I-PBR (the GL back end maps it to a texture
/// format): uint8 -> R8 and uint16 -> R16 (normalised: exact, and a quarter or half the bytes of
/// R32F); int16 -> R32F, because R16_SNORM maps both -32768 and -32767 to -1 and an R16I texture
/// would need an integer sampler of its own; float32 -> R32F (NaN stays NaN). A field with a
/// missingValue goes to R32F whatever its type, so that missing voxels become NaN, the one "no
/// data" mark the shader knows.
enum class ResidentFormat : std::uint8_t { R8, R16, R32F };
inline constexpr int kResidentFormatCount = 3;
ResidentFormat residentFormatOf(const FieldInfo& field);
/// Bytes of one texel of a format: 1, 2, 4.
std::int64_t residentFormatBytes(ResidentFormat format);
/// Bytes of one texel of a field resident for I-PBR: residentFormatBytes(residentFormatOf(field)).
std::int64_t residentTexelBytes(const FieldInfo& field);
/// Texels per axis of one resident (field, brick) slot: the full brick edge (edge bricks too, as
/// the atlas slots are uniform), clipped to the grid on a grid smaller than a brick, plus the
/// apron on both sides.
Index3 residentSlotExtent(const BrickGrid& grid);
/// GPU bytes of one resident (field, brick) slot: the product of residentSlotExtent times the
/// texel bytes. The residency packs slots into atlases without spare slots when freshly
/// allocated, so a fresh residency of n slots charges exactly n times this (plus the table).
std::int64_t residentBrickBytes(const FieldInfo& field, const BrickGrid& grid);
/// Bytes of the brick table BrickResidency uploads with the bricks: an 800-byte header
/// (gl::BrickTableHeader, which static_asserts the same sum) and 16 bytes per brick for the layer
/// masks and per resident field.
std::int64_t brickTableBytes(std::int64_t brickCount, std::size_t residentFieldCount);

/// What I-PBR would hold on the GPU for one frame, and what the GPU has.
struct ResidencyEstimate {
  std::int64_t bricks = 0;             // in the grid
  std::int64_t occupiedBricks = 0;     // non-empty under the layers' TFs (any layer)
  std::int64_t intersectingBricks = 0; // meeting the view frustum
  std::int64_t visibleBricks = 0;      // both: what I-PBR samples
  std::int64_t residentSlots = 0;      // (field, brick) slots of the visible bricks
  std::int64_t brickBytes = 0;         // those slots, apron included
  std::int64_t tableBytes = 0;         // the brick table
  std::int64_t dataBytes = 0;          // S_D = brickBytes + tableBytes
  std::int64_t accountAvailable = 0;   // GpuMemoryAccount::available() now
  std::int64_t chargedBrickBytes = 0;  // charged to the account for bricks now (replaceable)
  std::int64_t deviceFreeBytes = -1;   // what the driver reports free; -1: unknown
  std::int64_t gpuBytes = 0;           // S_GPU
};

/// S_GPU: what a new brick residency may take. The bricks charged now count as available, since
/// a residency frees (or evicts) its old set before charging a new one: without that, a resident
/// I-PBR set would count against itself and the policy would switch back at once. Where the
/// driver reports free memory (deviceFreeBytes >= 0, GpuContext::freeDeviceMemory) the smaller
/// of the two. Exact unless an account above this one is over its limit (setLimit below use),
/// where it can overestimate; the upload then fails cleanly (SwitchPolicy::reportFailed).
std::int64_t gpuBytesForBricks(const GpuMemoryAccount& account, std::int64_t deviceFreeBytes = -1);

/// S_D for the visible occupied bricks of `layers` (one step, `occupancy` built from the same
/// layers) and S_GPU. A field's brick is counted once however many layers draw the field, and
/// only where a layer drawing it is occupied, as BrickResidency uploads.
ResidencyEstimate estimateResidency(const DatasetInfo& info, const std::vector<FieldLayer>& layers,
                                    const BrickOccupancy& occupancy, const FrustumQuery& frustum,
                                    const GpuMemoryAccount& account, std::int64_t deviceFreeBytes = -1);

// ---------------------------------------------------------------------------------------------
// Switching between O-PBR and I-PBR

/// What the user asked for: the paper's automatic rule, or one method forced.
enum class ModeRequest : std::uint8_t { Auto, Opbr, Ipbr };
enum class SwitchReason : std::uint8_t {
  Fits,       // auto: S_D below the entry threshold, I-PBR wanted
  DoesNotFit, // auto: S_D at or above S_GPU, O-PBR wanted
  Forced,     // the mode request names the other method
};
enum class SwitchOutcome : std::uint8_t { Pending, Completed, Cancelled, Failed };
const char* switchReasonName(SwitchReason reason);
const char* switchOutcomeName(SwitchOutcome outcome);

struct SwitchPolicySettings {
  /// Hysteresis: I-PBR is wanted only when S_D < (1 - margin) * S_GPU, O-PBR again only when
  /// S_D >= S_GPU; in between nothing changes. Margin 0 is the paper's rule exactly. In [0, 1).
  double margin = 0.1;
  /// Minimum dwell: after a completed switch, no automatic request until both have passed
  /// (frames = update() calls since). Forced requests do not wait for it: the user asked. After
  /// a failed preparation no request of any kind until both have passed again (the back-off).
  double minDwellSeconds = 0.5;
  std::int64_t minDwellFrames = 0;
  /// Most records kept in history(); older ones are dropped (switchCount() keeps counting).
  std::size_t historyLimit = 64;
  void validate() const; // throws RequestError naming the bad setting
};

/// One requested switch. latency() is the time from the request to the caller's report that
/// the new method's data was ready (bricks resident, particles restored).
struct SwitchRecord {
  GpuMethod from = GpuMethod::Opbr;
  GpuMethod to = GpuMethod::Ipbr;
  SwitchReason reason = SwitchReason::Fits;
  SwitchOutcome outcome = SwitchOutcome::Pending;
  double requestedAt = 0.0;
  double endedAt = 0.0; // completed, cancelled or failed; meaningless while pending
  double latency() const { return endedAt - requestedAt; }
};

/// What to do this frame.
struct SwitchDecision {
  GpuMethod render = GpuMethod::Opbr;  // the method in use: render with it
  std::optional<GpuMethod> prepare;    // a pending switch: make this method's data ready
  bool requested = false;              // that request began this frame: start preparing
  bool cancelled = false;              // a pending request was dropped this frame: stop preparing
};

/// The APBR switch as a state machine, asynchronous: update() says which method to render and
/// which one to prepare; the frames keep using the current method until the caller reports
/// (reportReady) that the prepared one is ready, and only then does the switch happen. Not
/// thread-safe: one session's frame loop owns it.
class SwitchPolicy {
public:
  explicit SwitchPolicy(const SwitchPolicySettings& settings = {}, GpuMethod initial = GpuMethod::Opbr);

  /// Takes effect at the next update(); a forced mode cancels a pending request for the other
  /// method there.
  void setMode(ModeRequest mode) { mode_ = mode; }
  ModeRequest mode() const { return mode_; }

  /// Once per frame, with that frame's S_D and S_GPU (both >= 0) and time; `now` never decreases.
  SwitchDecision update(std::int64_t dataBytes, std::int64_t gpuBytes, double now);
  SwitchDecision update(const ResidencyEstimate& estimate, double now) {
    return update(estimate.dataBytes, estimate.gpuBytes, now);
  }
  /// The data of `method` is ready. Completes the pending switch to it and returns true; a
  /// report for anything else (a request cancelled meanwhile) is stale and ignored: false.
  bool reportReady(GpuMethod method, double now);
  /// Preparing `method` failed (GpuBudgetExceeded, a bad brick): the request ends as Failed, the
  /// current method stays, and the dwell restarts so that it is not retried every frame.
  /// Returns false, ignoring it, when no request for `method` is pending.
  bool reportFailed(GpuMethod method, double now);

  GpuMethod current() const { return current_; }
  std::optional<GpuMethod> pending() const;
  /// The most recent records, oldest first, at most settings.historyLimit; the pending one last.
  const std::deque<SwitchRecord>& history() const { return history_; }
  std::int64_t switchCount() const { return switchCount_; } // completed switches, all time

private:
  /// When something happened, and the update() calls (frames) since.
  struct Since {
    double at = 0.0;
    std::int64_t frames = 0;
  };
  bool waited(const std::optional<Since>& since, double now) const; // the dwell has passed
  void advanceClock(double now);
  void request(GpuMethod to, SwitchReason reason, double now);
  void endPending(SwitchOutcome outcome, double now);

  SwitchPolicySettings settings_;
  ModeRequest mode_ = ModeRequest::Auto;
  GpuMethod current_;
  bool pending_ = false;              // the newest record of history_ is the pending request
  std::optional<Since> lastSwitch_;   // none: no dwell to wait for
  std::optional<Since> lastFailure_;  // none: no back-off
  double lastNow_ = -INFINITY;
  std::deque<SwitchRecord> history_;
  std::int64_t switchCount_ = 0;
};

// ---------------------------------------------------------------------------------------------
// Progressive refinement

/// What the refined image depends on. Any difference restarts the accumulation; the caller
/// bumps sceneRevision for everything not listed (a TF, a field, a mesh, a render setting).
struct RefinementView {
  Camera camera;
  int width = 0;
  int height = 0;
  std::int64_t step = 0;
  GpuMethod method = GpuMethod::Ipbr;
  std::uint64_t sceneRevision = 0;
  bool operator==(const RefinementView& other) const; // exact: every camera field compared
};

struct RefinementSettings {
  int movingEnsembles = 2;          // per frame while the view changes: quick, noisy frames
  /// Once still, the ensembles added per frame double from 2 * movingEnsembles up to this, so
  /// the first refined frames come as quickly as the moving ones and later ones cost less
  /// overhead per ensemble. At most kMaxEnsemblesPerFrame (GpuRenderSettings' bound).
  int stillEnsemblesPerFrame = 32;
  int targetEnsembles = 256;        // done once this many are accumulated; 0: no count target
  double targetRmse = 0.0;          // done once the estimated RMSE is at most this; 0: off
  int maxEnsembles = 4096;          // done at this many whatever the targets: the bound
  void validate() const;            // throws RequestError naming the bad setting

  static constexpr int kMaxEnsemblesPerFrame = 4096;
};

/// This frame's work.
struct RefinementStep {
  int ensembles = 0;      // to render and add; 0 when done
  bool restart = false;   // clear the accumulator first: the view changed
  int accumulated = 0;    // ensembles in the accumulator after this frame
  /// The target is reached with this frame: its image is the final one, and later plans render
  /// nothing (ensembles 0, done) until the view changes.
  bool done = false;
};

/// Decides, per frame, how many ensembles to add to the accumulator, and when to stop.
///
/// Error estimate: with per-pixel variance s^2 of one ensemble, the mean of N ensembles has
/// error variance s^2 / N, so RMSE = sqrt(mean_pixels(s^2) / N). After the caller adds k
/// ensembles to N - k, the refined images M_N and M_{N-k} differ by (k / N)(B_k - M_{N-k}),
/// B_k the mean of the k new ones, independent of M_{N-k}; so E[mean (M_N - M_{N-k})^2] =
/// mean(s^2) k / (N (N - k)), and D N (N - k) / k estimates mean(s^2) without a second buffer.
/// The estimates of one still period are averaged (each is unbiased) and reset on restart.
class ProgressiveRefinement {
public:
  explicit ProgressiveRefinement(const RefinementSettings& settings = {});

  /// Once per frame. The ensembles returned count as accumulated (the caller renders them).
  RefinementStep plan(const RefinementView& view);
  /// After rendering a frame that was not a restart: the mean, over pixels and channels, of the
  /// squared difference between this frame's refined image and the previous one.
  void reportDifference(double meanSquaredDifference);
  /// Or, where the accumulator keeps squares: the mean over pixels of one ensemble's variance.
  void reportVariance(double meanPixelVariance);
  /// Forces a restart at the next plan() (a failed frame, a fallback the view does not show).
  void restart() { view_.reset(); }

  int accumulated() const { return accumulated_; }
  std::optional<double> estimatedRmse() const;
  bool done() const;

private:
  RefinementSettings settings_;
  std::optional<RefinementView> view_;
  int accumulated_ = 0;
  int ramp_ = 0;                // ensembles per still frame before the target clips them
  int lastEnsembles_ = 0;       // added by the last plan()
  bool lastWasRestart_ = false;
  double varianceSum_ = 0.0;    // of the per-ensemble variance estimates since the restart
  std::int64_t varianceCount_ = 0;
};

// ---------------------------------------------------------------------------------------------
// Automatic particle radius

/// The automatic radius (ParticleSettings::radius = 0) rounded to a power of sqrt(2): the exact
/// value follows the camera distance, so every zoom step would make new particle sets; rounded,
/// a zoom in / out / in comes back to radii already generated (and cached). The step of sqrt(2)
/// keeps the radius within a factor 2^(1/4) (19 %) of the one-pixel footprint. Throws
/// RequestError unless `radius` is finite and > 0.
double bucketParticleRadius(double radius);

// ---------------------------------------------------------------------------------------------
// Time-series playback

struct PlaybackSettings {
  double stepsPerSecond = 10.0;
  /// Bound of the prefetch list: steps prepared ahead of the one shown. In [0, kMaxPrefetch].
  int prefetchSteps = 2;
  bool loop = true;
  void validate() const; // throws RequestError naming the bad setting

  static constexpr int kMaxPrefetch = 64;
};

struct PlaybackFrame {
  std::int64_t dueStep = 0;     // the step the clock is at
  /// What to display: the due step if ready, else the newest ready step the clock has passed
  /// since the last one shown, else the last one shown again; -1 while none has been ready.
  std::int64_t shownStep = -1;
  bool fresh = false;           // shownStep was not shown by the previous frame: send a frame
  bool behind = false;          // the due step is not ready
  bool finished = false;        // not looping and past the last step's time
  std::int64_t skippedSteps = 0;// so far: passed by the clock and never shown
  /// Steps to prepare now, soonest first, at most prefetchSteps: the steps not yet ready among
  /// the prefetchSteps ones starting where the clock will be when they could be ready.
  std::vector<std::int64_t> prefetch;
};

/// Which step of a time series to show at a requested rate. Never waits: when particle sets are
/// not ready in time the clock goes on, the steps it passes are skipped and counted.
class PlaybackClock {
public:
  /// Play from `firstStep` (position 0) of `stepCount` steps.
  PlaybackClock(std::int64_t stepCount, std::int64_t firstStep, const PlaybackSettings& settings = {});

  /// `secondsSincePlay` never decreases; `ready(step)` says whether a step's particle sets are
  /// ready to render; `prepareSeconds` is the caller's estimate of how long preparing one step
  /// takes (0: unknown), which moves the prefetch window to steps that can still be on time.
  PlaybackFrame advance(double secondsSincePlay, const std::function<bool(std::int64_t)>& ready,
                        double prepareSeconds = 0.0);

  std::int64_t skippedSteps() const { return skipped_; }
  std::int64_t shownSteps() const { return shown_; } // distinct steps displayed

private:
  std::int64_t positionAt(double seconds) const;
  std::int64_t stepAt(std::int64_t position) const;

  std::int64_t stepCount_;
  std::int64_t firstStep_;
  PlaybackSettings settings_;
  std::int64_t lastPosition_ = -1; // play position of the step shown last; -1: none yet
  double lastSeconds_ = 0.0;
  std::int64_t skipped_ = 0;
  std::int64_t shown_ = 0;
};

} // namespace apbr::renderer
