#include "gl/ensemble_accumulator.hpp"

#include <limits>
#include <vector>

namespace apbr::renderer::gl {

EnsembleAccumulator::EnsembleAccumulator(GpuMemoryAccount& account, int width, int height)
    : width_(width), height_(height),
      sum_(Texture::create2D(account, GpuMemoryUse::RenderTargets, GL_RGBA32F, width, height)),
      depth_(Texture::create2D(account, GpuMemoryUse::RenderTargets, GL_R32F, width, height)) {
  clear();
}

void EnsembleAccumulator::clear() {
  const float zero[4] = {0.0f, 0.0f, 0.0f, 0.0f};
  const float far = std::numeric_limits<float>::infinity();
  glClearTexImage(sum_.get(), 0, GL_RGBA, GL_FLOAT, zero);
  glClearTexImage(depth_.get(), 0, GL_RED, GL_FLOAT, &far);
  ensembles_ = 0;
}

Image EnsembleAccumulator::resolve() const {
  glMemoryBarrier(GL_TEXTURE_UPDATE_BARRIER_BIT);
  Image image(width_, height_);
  std::vector<float> sum(image.pixelCount() * 4);
  glGetTextureImage(sum_.get(), 0, GL_RGBA, GL_FLOAT, static_cast<GLsizei>(sum.size() * sizeof(float)), sum.data());
  glGetTextureImage(depth_.get(), 0, GL_RED, GL_FLOAT, static_cast<GLsizei>(image.depth.size() * sizeof(float)),
                    image.depth.data());
  checkError("accumulator read-back");
  // GL rows run bottom-up in texture space only by convention; the passes write row 0 as the
  // image's top row, so no flip here.
  const double scale = ensembles_ > 0 ? 1.0 / ensembles_ : 0.0;
  for (std::size_t i = 0; i < sum.size(); ++i) image.rgba[i] = static_cast<float>(sum[i] * scale);
  return image;
}

} // namespace apbr::renderer::gl
