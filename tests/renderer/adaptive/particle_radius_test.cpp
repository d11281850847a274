// bucketParticleRadius (renderer/include/apbr/renderer/adaptive.hpp): the automatic radius
// rounded to a power of sqrt(2), so nearby zooms share particle sets.
#include "apbr/renderer/adaptive.hpp"
#include "apbr/renderer/errors.hpp"

#include <cmath>
#include <gtest/gtest.h>
#include <random>

namespace apbr::renderer {
namespace {

TEST(ParticleRadius, BucketsArePowersOfSqrtTwoWithinAQuarterOctave) {
  std::mt19937_64 rng(11);
  std::uniform_real_distribution<double> logRadius(-12.0, 12.0);
  for (int i = 0; i < 2000; ++i) {
    const double r = std::exp2(logRadius(rng));
    const double b = bucketParticleRadius(r);
    const double k = 2.0 * std::log2(b);
    EXPECT_NEAR(k, std::round(k), 1e-9) << r;
    EXPECT_LE(std::abs(std::log2(b / r)), 0.25 + 1e-12) << r;
    EXPECT_EQ(bucketParticleRadius(b), b) << "a bucket is its own bucket";
  }
}

TEST(ParticleRadius, NearbyRadiiShareABucketAndTheBucketsAreMonotone) {
  EXPECT_EQ(bucketParticleRadius(1.0), 1.0);
  EXPECT_EQ(bucketParticleRadius(1.05), 1.0);
  EXPECT_EQ(bucketParticleRadius(0.95), 1.0);
  EXPECT_EQ(bucketParticleRadius(1.4), std::sqrt(2.0));
  EXPECT_EQ(bucketParticleRadius(2.1), 2.0);
  double previous = 0.0;
  for (double r = 0.01; r < 100.0; r *= 1.01) {
    EXPECT_GE(bucketParticleRadius(r), previous);
    previous = bucketParticleRadius(r);
  }
}

TEST(ParticleRadius, RejectsRadiiThatAreNotPositive) {
  EXPECT_THROW(bucketParticleRadius(0.0), RequestError);
  EXPECT_THROW(bucketParticleRadius(-1.0), RequestError);
  EXPECT_THROW(bucketParticleRadius(std::nan("")), RequestError);
  EXPECT_THROW(bucketParticleRadius(INFINITY), RequestError);
}

} // namespace
} // namespace apbr::renderer
