// The GLSL random numbers are bit-identical to the C++ ones (CPU and GPU particle generation
// depend on it), and uniform enough for Monte Carlo.
#include "apbr/renderer/gpu_context.hpp"
#include "core/random.hpp"
#include "gl/gl_objects.hpp"
#include "gl/shader_sources.hpp"
#include "require_gpu.hpp"

#include <gtest/gtest.h>

#include <cmath>
#include <vector>

using namespace apbr::renderer;

TEST(Random, GlslStreamMatchesCpuBitForBit) {
  REQUIRE_GPU();
  GpuContext context;
  GpuMemoryAccount account("test", 1 << 20);
  constexpr int kKeys = 1024, kPerKey = 4;
  const auto program = gl::linkProgram(gl::composeShader({"random.glsl"}) + R"(
layout(local_size_x = 64) in;
layout(std430, binding = 0) writeonly buffer Out { uint bits[]; };
void main() {
  uint i = gl_GlobalInvocationID.x;
  RandomStream s = randomStream(hashKey(i, i * 7u, 3u, 12345u));
  for (int k = 0; k < 4; ++k) bits[i * 4u + uint(k)] = nextBits(s);
}
)");
  gl::Buffer out(account, GpuMemoryUse::Scratch, kKeys * kPerKey * 4);
  glUseProgram(program.get());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, 0, out.get());
  glDispatchCompute(kKeys / 64, 1, 1);
  glMemoryBarrier(GL_BUFFER_UPDATE_BARRIER_BIT);
  std::vector<std::uint32_t> gpu(kKeys * kPerKey);
  glGetNamedBufferSubData(out.get(), 0, static_cast<GLsizeiptr>(gpu.size() * 4), gpu.data());
  for (std::uint32_t i = 0; i < kKeys; ++i) {
    RandomStream s(hashKey(i, i * 7u, 3u, 12345u));
    for (int k = 0; k < kPerKey; ++k) ASSERT_EQ(gpu[i * kPerKey + k], s.nextBits()) << "key " << i << " draw " << k;
  }
}

TEST(Random, UniformHasTheMeanAndVarianceOfU01) {
  // Mean 1/2 and variance 1/12; with n draws the sample mean's standard error is sqrt(1/12/n):
  // a 5-sigma band fails by chance with probability < 1e-6.
  constexpr int n = 200000;
  double sum = 0.0, sumSquares = 0.0;
  for (std::uint32_t key = 0; key < n / 4; ++key) {
    RandomStream s(hashKey(key, 0u, 1u, 2u));
    for (int k = 0; k < 4; ++k) {
      const double u = s.uniform();
      ASSERT_GE(u, 0.0);
      ASSERT_LT(u, 1.0);
      sum += u;
      sumSquares += u * u;
    }
  }
  const double mean = sum / n, variance = sumSquares / n - mean * mean;
  EXPECT_NEAR(mean, 0.5, 5.0 * std::sqrt(1.0 / 12.0 / n));
  EXPECT_NEAR(variance, 1.0 / 12.0, 5.0 * std::sqrt(1.0 / 180.0 / n)); // Var of U^2 terms bounds this
}

TEST(Random, NeighbouringKeysAreUncorrelated) {
  // Lag-1 correlation between streams of adjacent cells: |r| < 5 / sqrt(n).
  constexpr int n = 100000;
  double sx = 0, sy = 0, sxy = 0, sxx = 0, syy = 0;
  for (std::uint32_t key = 0; key < n; ++key) {
    const double x = RandomStream(hashKey(key, 0u, 0u, 9u)).uniform();
    const double y = RandomStream(hashKey(key + 1, 0u, 0u, 9u)).uniform();
    sx += x; sy += y; sxy += x * y; sxx += x * x; syy += y * y;
  }
  const double r = (sxy / n - sx / n * sy / n) / std::sqrt((sxx / n - sx * sx / n / n) * (syy / n - sy * sy / n / n));
  EXPECT_LT(std::abs(r), 5.0 / std::sqrt(double(n)));
}
