#include "gl/ipbr_pass.hpp"

#include "gl/brick_residency.hpp"
#include "gl/shader_shared.hpp"
#include "gl/shader_sources.hpp"

#include <algorithm>
#include <array>
#include <limits>
#include <string>

namespace apbr::renderer::gl {

struct IpbrPass::Impl {
  Impl(GpuMemoryAccount& account, std::int64_t maxAtlasBytes, std::int64_t pixelsPerSlice)
      : residency(account, maxAtlasBytes), slicePixels(pixelsPerSlice > 0 ? pixelsPerSlice : kIpbrSlicePixels) {}
  BrickResidency residency;
  std::int64_t slicePixels;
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

IpbrPass::IpbrPass(GpuMemoryAccount& account, std::int64_t maxAtlasBytes, std::int64_t slicePixels)
    : impl_(std::make_unique<Impl>(account, maxAtlasBytes, slicePixels)) {}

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

void IpbrPass::renderEnsemble(EnsembleAccumulator& accumulator, const MeshPass& meshes, IpbrEstimator estimator,
                              const std::function<void()>& betweenSlices) {
  const Program& program = impl_->program(estimator);
  const int width = accumulator.width(), height = accumulator.height(), rows = sliceRows(width);
  for (int y = 0; y < height; y += rows) {
    if (y > 0 && betweenSlices) betweenSlices(); // another frame may have bound its own state since
    glUseProgram(program.get());
    impl_->residency.bind(kBrickTable);
    bindFusionImages(accumulator, meshes);
    glUniform2i(static_cast<GLint>(kIpbrTileOrigin), 0, y);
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
