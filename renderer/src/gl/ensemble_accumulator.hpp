#pragma once
// The float ensemble accumulator of DESIGN.md 2: every ensemble adds its RGBA into an RGBA32F
// sum (no 8-bit running average, which stops changing after a few hundred passes) and the image
// is the sum divided once, at read-back.
#include "apbr/renderer/image.hpp"
#include "gl/gl_objects.hpp"

namespace apbr::renderer::gl {

class EnsembleAccumulator {
public:
  EnsembleAccumulator(GpuMemoryAccount& account, int width, int height);

  int width() const { return width_; }
  int height() const { return height_; }
  /// Zeroes the sum and the count (a new view).
  void clear();
  /// The RGBA32F sum, bound by ensemble passes as image2D with read-write access (one invocation
  /// per pixel, so no atomics are needed).
  GLuint sumTexture() const { return sum_.get(); }
  /// The R32F depth of the latest ensemble's nearest hit (+inf where none), written by the passes.
  GLuint depthTexture() const { return depth_.get(); }
  /// Counts ensembles added since clear(); the passes add into sumTexture() themselves.
  void addedEnsembles(int count) { ensembles_ += count; }
  int ensembles() const { return ensembles_; }
  /// Reads the sum back and divides by the ensemble count, in double.
  Image resolve() const;

private:
  int width_;
  int height_;
  int ensembles_ = 0;
  Texture sum_;
  Texture depth_;
};

} // namespace apbr::renderer::gl
