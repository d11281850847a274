#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/image.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>

#include <cmath>

using namespace apbr::renderer;

namespace {
Image gradientImage(int w, int h) {
  Image im(w, h);
  for (int y = 0; y < h; ++y)
    for (int x = 0; x < w; ++x) {
      float* p = &im.rgba[(static_cast<std::size_t>(y) * w + x) * 4];
      p[0] = float(x) / float(w - 1);
      p[1] = float(y) / float(h - 1);
      p[2] = 0.25f;
      p[3] = 1.0f;
      im.depth[static_cast<std::size_t>(y) * w + x] = float(x + y);
    }
  return im;
}
} // namespace

TEST(Image, ExrRoundTripIsExact) {
  apbr::test::TempDir dir;
  const Image a = gradientImage(17, 9);
  writeImage(a, (dir / "a.exr").string());
  Image withAlpha = a;
  for (std::size_t p = 0; p < withAlpha.pixelCount(); ++p) withAlpha.rgba[p * 4 + 3] = 0.125f * float(p % 8);
  writeImage(withAlpha, (dir / "a.exr").string()); // with its Z channel: 5 channels on disk
  const Image b = readImage((dir / "a.exr").string());
  ASSERT_EQ(b.width, 17);
  EXPECT_EQ(b.rgba, withAlpha.rgba);
}

TEST(Image, PngRoundTripIsWithinHalfAnEightBitStep) {
  apbr::test::TempDir dir;
  const Image a = gradientImage(33, 20);
  writeImage(a, (dir / "a.png").string());
  const auto d = compareImages(a, readImage((dir / "a.png").string()));
  EXPECT_LE(d.maxError, 0.5 / 255.0 + 1e-6);
  EXPECT_EQ(d.differingPixels, 0);
}

TEST(Image, CompareGivesRmseAndPsnrOfAKnownOffset) {
  Image a(8, 8), b(8, 8);
  for (std::size_t i = 0; i < b.rgba.size(); ++i) b.rgba[i] = (i % 4 == 0) ? 0.1f : 0.0f; // red off by 0.1
  const auto d = compareImages(a, b);
  EXPECT_NEAR(d.rmse, std::sqrt(0.01 / 4.0), 1e-6);
  EXPECT_NEAR(d.psnr, 20.0 * std::log10(1.0 / std::sqrt(0.01 / 4.0)), 1e-3);
  EXPECT_NEAR(d.maxError, 0.1, 1e-6);
  EXPECT_EQ(d.differingPixels, 64);
  EXPECT_TRUE(std::isinf(compareImages(a, a).psnr));
}

TEST(Image, NaNPixelIsTheWorstComparison) {
  Image a(4, 4), b(4, 4);
  b.rgba[5] = std::nanf("");
  EXPECT_TRUE(std::isinf(compareImages(a, b).rmse));
}

TEST(Image, MismatchedSizesAndUnwritablePathsAreErrors) {
  EXPECT_THROW(compareImages(Image(4, 4), Image(4, 5)), RequestError);
  EXPECT_THROW(writeImage(Image(4, 4), "/nonexistent-dir/x.png"), RequestError);
  EXPECT_THROW(readImage("/nonexistent-dir/x.png"), RequestError);
}
