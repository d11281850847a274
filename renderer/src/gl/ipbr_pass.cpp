#include "gl/ipbr_pass.hpp"

#include "gl/brick_residency.hpp"
#include "gl/shader_shared.hpp"
#include "gl/shader_sources.hpp"
#include "core/strip_planner.hpp"

#include <algorithm>
#include <array>
#include <chrono>
#include <limits>
#include <string>

namespace apbr::renderer::gl {

struct IpbrPass::Impl {
  Impl(GpuMemoryAccount& account, std::int64_t maxAtlasBytes, std::int64_t pixelsPerSlice, double sliceSeconds,
       StripClock stripClock)
      : residency(account, maxAtlasBytes), slicePixels(pixelsPerSlice > 0 ? pixelsPerSlice : kIpbrSlicePixels),
        planner(sliceSeconds, static_cast<int>(kPixelGroupSize)), clock(stripClock) {}
  BrickResidency residency;
  std::int64_t slicePixels;
  StripPlanner planner;
  StripClock clock;
  StripCost stripCost;
  Query timer; // made on the first timed strip

  /// Issues one strip and waits for it to finish; the seconds it took (StripClock).
  double timedDispatch(int width, int y, int rows, int height) {
    const auto dispatch = [&] { glDispatchCompute(pixelGroups(width), pixelGroups(std::min(rows, height - y)), 1); };
    double seconds = 0.0;
    if (clock == StripClock::TimerQuery) {
      if (!timer) {
        GLuint name = 0;
        glGenQueries(1, &name);
        timer = Query(name);
      }
      glBeginQuery(GL_TIME_ELAPSED, timer.get());
      dispatch();
      glEndQuery(GL_TIME_ELAPSED);
      GLuint64 nanoseconds = 0;
      glGetQueryObjectui64v(timer.get(), GL_QUERY_RESULT, &nanoseconds); // waits for the strip
      seconds = static_cast<double>(nanoseconds) * 1e-9;
    } else {
      const auto start = std::chrono::steady_clock::now();
      dispatch();
      waitForDevice();
      seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count();
    }
    return stripCost ? stripCost(y, rows, seconds) : seconds;
  }
  // Per estimator and atlas count (1 .. kMaxAtlases), linked on first use: a renderer that only
  // draws O-PBR never pays for them, and a program sized to its atlases tests no others.
  std::array<std::array<Program, kMaxAtlases>, 2> programs;

  const Program& program(IpbrEstimator estimator) {
    const int atlases = std::clamp(residency.atlasCount(), 1, kMaxAtlases);
    const bool expected = estimator == IpbrEstimator::Expected;
    Program& p = programs[expected ? 1 : 0][static_cast<std::size_t>(atlases - 1)];
    if (!p) {
      std::string defines = "#define IPBR_ATLAS_COUNT " + std::to_string(atlases) + "\n";
      if (expected) defines += "#define IPBR_EXPECTED 1\n";
      p = linkProgram(composeShader({"shared.glsl", "random.glsl", "shading.glsl", "ipbr.comp"}, defines));
    }
    return p;
  }
};

IpbrPass::IpbrPass(GpuMemoryAccount& account, std::int64_t maxAtlasBytes, std::int64_t slicePixels,
                   double sliceSeconds, StripClock clock)
    : impl_(std::make_unique<Impl>(account, maxAtlasBytes, slicePixels, std::max(sliceSeconds, 0.0), clock)) {}

IpbrPass::~IpbrPass() = default;

void IpbrPass::prepare(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                       const BrickOccupancy& occupancy, GpuRenderStats& stats) {
  impl_->residency.update(bricks, step, layers, occupancy);
  stats.residentBricks = impl_->residency.residentBricks();
  stats.brickBytes = impl_->residency.bytes();
}

std::int64_t IpbrPass::prepareVisible(BrickCache& bricks, std::int64_t step, const std::vector<FieldLayer>& layers,
                                      const BrickOccupancy& occupancy, const std::vector<std::int64_t>& visible,
                                      std::int64_t maxUploads, GpuRenderStats& stats) {
  const std::int64_t missing = impl_->residency.update(bricks, step, layers, occupancy, &visible,
                                                       maxUploads < 0 ? BrickResidency::kUnlimited : maxUploads);
  stats.residentBricks = impl_->residency.residentBricks();
  stats.brickBytes = impl_->residency.bytes();
  return missing;
}

bool IpbrPass::complete() const { return impl_->residency.complete(); }
std::int64_t IpbrPass::bytes() const { return impl_->residency.bytes(); }
std::int64_t IpbrPass::residentBricks() const { return impl_->residency.residentBricks(); }
std::int64_t IpbrPass::uploadedBricks() const { return impl_->residency.uploadedBricks(); }

int IpbrPass::sliceRows(int width) const {
  // Whole pixel groups, so that no group of a slice but the last one's is cut by the image.
  const auto group = static_cast<std::int64_t>(kPixelGroupSize);
  const std::int64_t rows = impl_->slicePixels / std::max(width, 1) / group * group;
  return static_cast<int>(std::clamp<std::int64_t>(rows, group, std::numeric_limits<int>::max() / 2));
}

double IpbrPass::sliceSeconds() const { return impl_->planner.deadline(); }

void IpbrPass::setStripCost(StripCost cost) { impl_->stripCost = std::move(cost); }

void IpbrPass::renderEnsemble(EnsembleAccumulator& accumulator, const MeshPass& meshes, IpbrEstimator estimator,
                              const std::function<void()>& betweenSlices) {
  const Program& program = impl_->program(estimator);
  const int width = accumulator.width(), height = accumulator.height();
  // Timed strips only where a frame may hand over: without a boundary there is no one to be
  // fair to, and waiting for each strip would only stall the device's queue.
  const bool timed = impl_->planner.deadline() > 0.0 && betweenSlices;
  if (timed) impl_->planner.begin(width, height);
  for (int y = 0, rows = 0; y < height; y += rows) {
    if (y > 0 && betweenSlices) betweenSlices(); // another frame may have bound its own state since
    rows = timed ? impl_->planner.rows(y) : sliceRows(width);
    glUseProgram(program.get());
    impl_->residency.bind(kBrickTable);
    bindFusionImages(accumulator, meshes);
    glUniform2i(static_cast<GLint>(kIpbrTileOrigin), 0, y);
    if (timed)
      impl_->planner.measured(y, rows, impl_->timedDispatch(width, y, rows, height));
    else
      glDispatchCompute(pixelGroups(width), pixelGroups(std::min(rows, height - y)), 1);
  }
  // The slices write disjoint pixels, so none waits for another. The next ensemble's pass reads
  // the sum, the mesh pass overwrites the textures read here, and the accumulator reads back
  // with glGetTextureImage.
  glMemoryBarrier(GL_SHADER_IMAGE_ACCESS_BARRIER_BIT | GL_TEXTURE_FETCH_BARRIER_BIT | GL_FRAMEBUFFER_BARRIER_BIT |
                  GL_TEXTURE_UPDATE_BARRIER_BIT);
  checkError("I-PBR ensemble");
}

void IpbrPass::release() { impl_->residency.release(); }

int IpbrPass::atlasCount() const { return impl_->residency.atlasCount(); }

} // namespace apbr::renderer::gl
