#pragma once
// Float RGBA images with depth, their files and their error metrics.
#include <cstdint>
#include <string>
#include <vector>

namespace apbr::renderer {

/// Premultiplied-alpha float RGBA, row 0 at the top, plus a depth per pixel (ray distance of the
/// surface the pixel shows; +infinity where nothing was hit).
struct Image {
  int width = 0;
  int height = 0;
  std::vector<float> rgba;  // 4 * width * height
  std::vector<float> depth; // width * height

  Image() = default;
  Image(int w, int h);
  std::size_t pixelCount() const { return static_cast<std::size_t>(width) * height; }
};

/// Writes PNG (8-bit, sRGB-agnostic: values clamped to [0, 1]), EXR (float RGBA, plus a Z channel
/// where the image has depth) or anything else OpenImageIO writes, chosen by extension. Throws
/// RequestError with OpenImageIO's message on failure.
void writeImage(const Image& image, const std::string& path);
Image readImage(const std::string& path); // RGBA as float in [0, 1]; depth = +inf

struct ImageDifference {
  double rmse = 0.0;     // over RGB and alpha, in [0, 1] units
  double psnr = 0.0;     // dB, peak 1; +inf for identical images
  double maxError = 0.0;
  std::int64_t differingPixels = 0; // pixels with any channel differing by more than 1/255
};

/// Compares colour (RGBA) of two images of the same size; throws RequestError otherwise.
ImageDifference compareImages(const Image& a, const Image& b);
/// Per-pixel absolute difference, scaled by `gain`, for writing next to a failing test's output.
Image differenceImage(const Image& a, const Image& b, float gain = 4.0f);

} // namespace apbr::renderer
