// apbr-bench-switch: APBR's switching (issue 4) on the synthetic sample scene scaled up. Measures
// the O-PBR -> I-PBR latency (the zoom that crosses the threshold to the first I-PBR frame) and
// the longest gap between frames meanwhile, the I-PBR -> O-PBR latency, a cached zoom in / out /
// in (bricks and particle sets kept), and playback steps per second with background prefetch.
// Prints a Markdown table; nothing here asserts time.
//
//   apbr-bench-switch [--dims 1536,320,320] [--steps 8] [--size 256] [--lr 4] [--work DIR]
//                     [--budget-mb 0 (derived)] [--host-mb 1024] [--rate 10] [--play-seconds 10]
#include "apbr/renderer/adaptive_renderer.hpp"
#include "apbr/renderer/frustum.hpp"
#include "apbr/renderer/presets.hpp"
#include "apbr/renderer/synthetic_scene.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <CLI/CLI.hpp>
#include <algorithm>
#include <array>
#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <set>
#include <sstream>
#include <thread>

using namespace apbr::renderer;
namespace fs = std::filesystem;

namespace {

using Clock = std::chrono::steady_clock;
const Clock::time_point kStart = Clock::now();
double seconds() { return std::chrono::duration<double>(Clock::now() - kStart).count(); }

TransferFunction preset(const std::string& name, const FieldInfo& field, double dtRef) {
  return transferFunctionFromJson(nlohmann::json::parse(*transferFunctionPresetJson(name)), field.valueMin,
                                  field.valueMax, dtRef);
}

/// A frame sequence after a camera change: frames until `until(stats)`, timed from the change.
struct Transition {
  double latency = 0.0;    // camera change -> end of the first frame that satisfies `until`
  double longestGap = 0.0; // between consecutive frame ends (the change counts as one)
  int frames = 0;
  double policyLatency = -1.0; // the switch record's own (request -> ready), -1: none
  bool reached = false;
};

template <typename Until>
Transition run(AdaptiveRenderer& renderer, const AdaptiveFrameRequest& r, Until until, double limitSeconds,
               AdaptiveFrameStats& stats) {
  Transition t;
  const double start = seconds();
  double last = start;
  while (seconds() - start < limitSeconds) {
    renderer.frame(r, seconds(), &stats);
    const double end = seconds();
    t.longestGap = std::max(t.longestGap, end - last);
    last = end;
    ++t.frames;
    if (until(stats)) {
      t.reached = true;
      break;
    }
  }
  t.latency = last - start;
  if (stats.lastSwitch && stats.lastSwitch->outcome == SwitchOutcome::Completed)
    t.policyLatency = stats.lastSwitch->latency();
  return t;
}

/// Renders until the refinement target is reached (or `limit` frames): a settled view.
void settle(AdaptiveRenderer& renderer, const AdaptiveFrameRequest& r, AdaptiveFrameStats& stats, int limit = 64) {
  for (int i = 0; i < limit; ++i) {
    renderer.frame(r, seconds(), &stats);
    if (stats.unchanged || stats.refined) return;
  }
}

std::string mib(std::int64_t bytes) {
  char buf[32];
  std::snprintf(buf, sizeof buf, "%.1f", double(bytes) / double(1 << 20));
  return buf;
}

struct Options {
  std::vector<std::int64_t> dims{1536, 320, 320};
  std::int64_t steps = 8, hostMb = 1024;
  int size = 256, lr = 4;
  double budgetMb = 0.0, rate = 10.0, playSeconds = 10.0, limitSeconds = 60.0;
  std::string work = "bench-work";
};

/// The scaled-up sample scene's store under `work`, generated when absent; the seconds that took
/// (0: reused).
fs::path sceneStore(const Options& o, double& generateSeconds) {
  SynthOptions synth;
  synth.dims = {o.dims[0], o.dims[1], o.dims[2]};
  synth.steps = o.steps;
  const fs::path path = fs::path(o.work) / ("sample-" + std::to_string(o.dims[0]) + "x" + std::to_string(o.dims[1]) +
                                            "x" + std::to_string(o.dims[2]) + "x" + std::to_string(o.steps) + ".zarr");
  generateSeconds = 0.0;
  if (!fs::exists(path)) {
    fs::create_directories(o.work);
    const double t0 = seconds();
    writeSyntheticScene(path, synth, StoreWriteOptions{});
    generateSeconds = seconds() - t0;
  }
  return path;
}

/// What the zoomed-out view holds with O-PBR (particles + targets), plus the zoomed-in bricks
/// with the policy's margin and room to spare: both methods' data fit together, so I->O is
/// immediate, and the zoomed-out bricks do not (else there is no O-PBR view to switch from).
std::int64_t derivedBudget(GpuContext& context, BrickCache& bricks, const AdaptiveRendererSettings& settings,
                           AdaptiveFrameRequest r, std::int64_t sdIn, std::int64_t sdOut) {
  GpuMemoryAccount measure("measure", std::int64_t{1} << 40);
  AdaptiveRenderer m(context, measure, bricks, settings);
  r.mode = ModeRequest::Opbr;
  AdaptiveFrameStats s;
  m.frame(r, seconds(), &s);
  const std::int64_t budget = s.used + static_cast<std::int64_t>(double(sdIn) / (1.0 - settings.policy.margin) * 1.25);
  if (budget >= sdOut)
    std::fprintf(stderr,
                 "apbr-bench-switch: the derived budget (%lld B) holds the zoomed-out bricks too (S_D %lld B): "
                 "no O-PBR view to switch from; pass --budget-mb\n",
                 (long long)budget, (long long)sdOut);
  return budget;
}

using Row = std::array<std::string, 5>;

Row row(const std::string& what, const Transition& t, const std::string& note) {
  char a[32], b[32], c[32];
  std::snprintf(a, sizeof a, "%.3f", t.latency);
  std::snprintf(b, sizeof b, "%.3f", t.longestGap);
  std::snprintf(c, sizeof c, "%d", t.frames);
  return {what, a, b, c, (t.reached ? "" : "NOT REACHED; ") + note};
}

bool isIpbr(const AdaptiveFrameStats& s) { return s.method == GpuMethod::Ipbr; }
bool isOpbr(const AdaptiveFrameStats& s) { return s.method == GpuMethod::Opbr; }

/// O -> I from disk, I -> O, then a cached zoom in / out / in: one row each.
void measureZooms(AdaptiveRenderer& renderer, AdaptiveFrameRequest& r, const Camera& zoomedIn, const Camera& zoomedOut,
                  double limitSeconds, AdaptiveFrameStats& stats, std::vector<Row>& rows) {
  char note[160];
  // O -> I: bricks from disk (cold host cache).
  r.camera = zoomedIn;
  const std::int64_t uploadsBefore = renderer.uploadedBricks();
  Transition oi = run(renderer, r, isIpbr, limitSeconds, stats);
  std::snprintf(note, sizeof note, "cold: %lld bricks uploaded, policy latency %.3f s",
                (long long)(renderer.uploadedBricks() - uploadsBefore), oi.policyLatency);
  rows.push_back(row("O-PBR -> I-PBR (zoom in, bricks from disk)", oi, note));
  settle(renderer, r, stats);

  // I -> O: particle sets still resident (or cached).
  r.camera = zoomedOut;
  Transition io = run(renderer, r, isOpbr, limitSeconds, stats);
  std::snprintf(note, sizeof note, "particle cache hits %lld, misses %lld", (long long)stats.particleCacheHits,
                (long long)stats.particleCacheMisses);
  rows.push_back(row("I-PBR -> O-PBR (zoom out)", io, note));
  settle(renderer, r, stats);

  for (int i = 0; i < 2; ++i) {
    r.camera = zoomedIn;
    const std::int64_t before = renderer.uploadedBricks();
    Transition in = run(renderer, r, isIpbr, limitSeconds, stats);
    std::snprintf(note, sizeof note, "%lld bricks uploaded, resident %lld",
                  (long long)(renderer.uploadedBricks() - before), (long long)stats.residentBricks);
    rows.push_back(row("cached zoom in " + std::to_string(i + 1), in, note));
    settle(renderer, r, stats);
    if (i == 1) break;
    r.camera = zoomedOut;
    const std::int64_t misses = stats.particleCacheMisses;
    Transition out = run(renderer, r, isOpbr, limitSeconds, stats);
    std::snprintf(note, sizeof note, "%lld particle sets generated", (long long)(stats.particleCacheMisses - misses));
    rows.push_back(row("cached zoom out", out, note));
    settle(renderer, r, stats);
  }
}

/// O-PBR playback zoomed out at `rate` steps/s with prefetch (PlaybackClock picks the steps).
/// O-PBR forced: in mode auto a step whose bricks fit plays I-PBR, and this row measures the
/// background generation of the particle sets keeping up.
Row measurePlayback(AdaptiveRenderer& renderer, AdaptiveFrameRequest r, std::int64_t stepCount, double rate,
                    int prefetchSteps, double playSeconds, AdaptiveFrameStats& stats) {
  r.playing = true;
  r.mode = ModeRequest::Opbr;
  PlaybackSettings play;
  play.stepsPerSecond = rate;
  play.prefetchSteps = prefetchSteps;
  // The first playing frame waits for its step's sets: its time is the clock's estimate of one
  // step's preparation, so the prefetch window starts where the generator can catch up.
  AdaptiveFrameStats first;
  const double prepareStart = seconds();
  renderer.frame(r, seconds(), &first);
  const double prepareSeconds = seconds() - prepareStart;
  PlaybackClock clock(stepCount, 0, play);
  const double playStart = seconds();
  std::set<std::int64_t> distinct;
  std::int64_t shown = 0, lastStep = -1, frames = 0;
  const std::int64_t skippedBefore = stats.stepsSkipped;
  double longestGap = 0.0, last = playStart;
  while (seconds() - playStart < playSeconds) {
    const PlaybackFrame f = clock.advance(
        seconds() - playStart, [&](std::int64_t t) { return renderer.stepReady(r, t); }, prepareSeconds);
    r.step = f.dueStep;
    r.upcomingSteps = f.prefetch;
    renderer.frame(r, seconds(), &stats);
    const double end = seconds();
    longestGap = std::max(longestGap, end - last);
    last = end;
    ++frames;
    if (stats.step != lastStep) ++shown;
    lastStep = stats.step;
    distinct.insert(stats.step);
    if (f.finished) break;
    // Frames at most 30 per second, as a client would take them: an unpaced loop would spend a
    // core on unchanged frames that the background generator needs.
    const double next = end + 1.0 / 30.0;
    while (seconds() < next) std::this_thread::sleep_for(std::chrono::milliseconds(2));
  }
  const double played = seconds() - playStart;
  Transition playRow;
  playRow.latency = played;
  playRow.longestGap = longestGap;
  playRow.frames = static_cast<int>(frames);
  playRow.reached = true;
  std::printf("playback: first frame (one step's sets generated) %.3f s\n", prepareSeconds);
  char note[160];
  std::snprintf(note, sizeof note,
                "%.2f steps/s shown (%lld changes of step, %zu distinct; requested %.1f/s); %lld frames showed an older step",
                double(shown) / played, (long long)shown, distinct.size(), rate,
                (long long)(stats.stepsSkipped - skippedBefore));
  return row("playback with prefetch", playRow, note);
}

void printTable(const std::vector<Row>& rows, const AdaptiveFrameStats& stats, const GpuMemoryAccount& account) {
  std::printf("| transition | latency s | longest gap s | frames | notes |\n| --- | ---: | ---: | ---: | --- |\n");
  for (const auto& x : rows)
    std::printf("| %s | %s | %s | %s | %s |\n", x[0].c_str(), x[1].c_str(), x[2].c_str(), x[3].c_str(), x[4].c_str());
  std::printf("\nparticle cache: %lld hits, %lld misses, %s MiB in RAM; host brick cache %lld hits, %lld misses; "
              "peak GPU use within budget: %s\n",
              (long long)stats.particleCacheHits, (long long)stats.particleCacheMisses,
              mib(stats.particleCache.memoryBytes).c_str(), (long long)stats.cache.hits, (long long)stats.cache.misses,
              account.used() <= account.limit() ? "yes" : "NO");
}

void runBench(const Options& o) {
  double generateSeconds = 0.0;
  const fs::path path = sceneStore(o, generateSeconds);
  ZarrStore store(path);
  const DatasetInfo& info = store.info();
  BrickCache bricks(store, o.hostMb << 20);
  const double dtRef = info.grid.smallestWorldSpacing();
  std::vector<FieldLayer> layers{{0, preset("rbc", info.fields[0], dtRef)}, {1, preset("platelet", info.fields[1], dtRef)}};

  GpuContext context;
  glm::dvec3 lo, hi;
  info.grid.worldBounds(lo, hi);
  const Camera zoomedOut = frameBox(lo, hi, 1.0);
  // Zoomed in: the middle sixteenth of the vessel's length, framed from the same side.
  glm::dvec3 inLo = lo, inHi = hi;
  inLo.x = lo.x + (hi.x - lo.x) * 15.0 / 32.0;
  inHi.x = lo.x + (hi.x - lo.x) * 17.0 / 32.0;
  const Camera zoomedIn = frameBox(inLo, inHi, 1.0);
  AdaptiveFrameRequest r;
  r.layers = layers;
  r.render.base.width = r.render.base.height = o.size;
  r.render.base.threads = 0;
  r.render.ensembles = o.lr;
  r.render.estimator = IpbrEstimator::Stochastic; // the fast one on llvmpipe (bench/RESULTS.md, issue 3)
  r.render.particles.radius = 0.0;                // automatic, bucketed
  r.camera = zoomedOut;

  const BrickOccupancy occupancy(store, 0, layers);
  GpuMemoryAccount probe("probe", std::int64_t{1} << 40);
  auto sd = [&](const Camera& c) {
    return estimateResidency(info, layers, occupancy, FrustumQuery(c, o.size, o.size, info.grid), probe).dataBytes;
  };
  const std::int64_t sdOut = sd(zoomedOut), sdIn = sd(zoomedIn);

  AdaptiveRendererSettings settings;
  settings.policy.minDwellSeconds = 0.0; // latency of the switch itself, not of the dwell
  settings.refinement.movingEnsembles = 1;
  settings.refinement.stillEnsemblesPerFrame = 1;
  settings.refinement.targetEnsembles = o.lr;
  settings.prefetchSteps = 4;
  std::int64_t budget = static_cast<std::int64_t>(o.budgetMb * double(1 << 20));
  if (budget <= 0) budget = derivedBudget(context, bricks, settings, r, sdIn, sdOut);
  GpuMemoryAccount account("bench", budget);
  AdaptiveRenderer renderer(context, account, bricks, settings);
  AdaptiveFrameStats stats;

  std::printf("# apbr-bench-switch\n\nGL renderer: %s\n", context.info().renderer.c_str());
  std::printf("scene: %s, %lld x %lld x %lld, %lld steps, bricks of %lld (generated in %.1f s%s)\n", path.string().c_str(),
              (long long)info.grid.dims[0], (long long)info.grid.dims[1], (long long)info.grid.dims[2],
              (long long)o.steps, (long long)info.brickSize, generateSeconds, generateSeconds == 0.0 ? ", reused" : "");
  std::printf("image %dx%d, Lr %d, budget %s MiB, S_D zoomed out %s MiB, zoomed in %s MiB, host cache %lld MiB\n\n",
              o.size, o.size, o.lr, mib(budget).c_str(), mib(sdOut).c_str(), mib(sdIn).c_str(), (long long)o.hostMb);

  // Zoomed out first: O-PBR settled (the first frame generates the sets).
  const double firstStart = seconds();
  renderer.frame(r, seconds(), &stats);
  const double firstFrame = seconds() - firstStart;
  settle(renderer, r, stats);
  std::printf("first frame (O-PBR, particle generation): %.3f s, %lld particles, method %s\n", firstFrame,
              (long long)stats.particles, stats.method == GpuMethod::Opbr ? "O-PBR" : "I-PBR");
  std::vector<Row> rows;
  measureZooms(renderer, r, zoomedIn, zoomedOut, o.limitSeconds, stats, rows);
  r.camera = zoomedOut;
  rows.push_back(measurePlayback(renderer, r, info.stepCount(), o.rate, static_cast<int>(settings.prefetchSteps),
                                 o.playSeconds, stats));
  printTable(rows, stats, account);
}

} // namespace

int main(int argc, char** argv) {
  CLI::App app{"APBR switch latency, cached zooms and playback on the scaled-up sample scene"};
  Options o;
  app.add_option("--dims", o.dims, "volume size x,y,z")->expected(3)->delimiter(',');
  app.add_option("--steps", o.steps, "time steps");
  app.add_option("--size", o.size, "image edge in pixels");
  app.add_option("--lr", o.lr, "O-PBR particle sets (Lr)");
  app.add_option("--budget-mb", o.budgetMb,
                 "GPU budget in MiB; 0: derived so that the zoomed-out view is O-PBR and the zoomed-in one I-PBR");
  app.add_option("--host-mb", o.hostMb, "host brick cache limit in MiB");
  app.add_option("--rate", o.rate, "playback steps per second requested");
  app.add_option("--play-seconds", o.playSeconds, "playback duration");
  app.add_option("--limit-seconds", o.limitSeconds, "give up on a transition after this long");
  app.add_option("--work", o.work, "where the generated store goes (reused when present)");
  CLI11_PARSE(app, argc, argv);
  try {
    runBench(o);
    return 0;
  } catch (const std::exception& e) {
    std::fprintf(stderr, "apbr-bench-switch: %s\n", e.what());
    return 1;
  }
}
