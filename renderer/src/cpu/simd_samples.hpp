#pragma once
// The SIMD path of the ray caster (Google Highway, dynamic dispatch: one binary runs AVX-512,
// AVX2 or SSE4 as the CPU allows): a run of consecutive samples of one ray inside one brick, one
// sample per lane. The lanes hold samples rather than rays because consecutive samples of a ray
// in one brick read one block (one gather base, no divergence), while a packet of rays splits at
// every brick face and every early termination. The run comes from the cell walk (every sample
// lies inside one stretch of the brick's occupied skip cells), so the sample positions are
// exactly the rule's; only float rounding differs from the scalar path (ray_caster.cpp), which
// stays the reference for this one in the tests.
#include "cpu/dense_tf.hpp"
#include "cpu/resident_volume.hpp"

#include <glm/glm.hpp>

namespace apbr::renderer::cpu {

/// Samples per call: enough to fill a few vectors, few enough that the samples after an early
/// termination, which are computed and dropped, cost little.
inline constexpr int kSampleBatch = 32;

struct SampleBatch {
  // In: one layer in one block. A block with special voxels (block->special: NaN, +-Inf, the
  // missing value) takes the checked interpolation of the scalar path, lane by lane: missing
  // corners dropped and the rest renormalised, infinities as the TF's end values, the value
  // clamped to the valid corners, the opacity corrected for the valid weight, the gradient
  // one-sided where a side has no valid voxel.
  const VoxelBlock* block = nullptr;
  bool hasMissing = false; // the field's missing value, compared as the scalar path does (in float)
  float missing = 0.0f;
  const DenseTransferFunction* tf = nullptr;
  glm::dvec3 first{0.0}; // block-local index position of the first sample (grid index - origin)
  glm::dvec3 stride{0.0}; // between consecutive samples: h d
  int count = 0;          // 1..kSampleBatch
  float length = 0.0f;    // the segment length h (world)
  bool colour = false;    // compute colours (else only alphas)
  bool shading = false;
  float ambient = 0, diffuse = 0, specular = 0, shininess = 0;
  glm::mat3 gradientToWorld{1.0f};
  glm::vec3 direction{0.0f}; // the world ray direction
  // Out, per sample: the corrected alpha and the (shaded) colour.
  alignas(64) float alpha[kSampleBatch];
  alignas(64) float red[kSampleBatch];
  alignas(64) float green[kSampleBatch];
  alignas(64) float blue[kSampleBatch];
};

void sampleBatch(SampleBatch& batch);
/// Samples per vector of sampleBatch on this CPU (16 with AVX-512).
int sampleBatchLanes();
/// The instruction set the dispatch chose on this CPU (e.g. "AVX3" for AVX-512, "AVX2").
const char* simdTargetName();

} // namespace apbr::renderer::cpu
