#include "apbr/renderer/image.hpp"

#include "apbr/renderer/errors.hpp"

#include <OpenImageIO/imagebuf.h>
#include <OpenImageIO/imagebufalgo.h>
#include <OpenImageIO/imageio.h>

#include <algorithm>
#include <cmath>
#include <filesystem>
#include <limits>

namespace apbr::renderer {

namespace OIIO_NS = OIIO;

Image::Image(int w, int h)
    : width(w), height(h), rgba(static_cast<std::size_t>(w) * h * 4, 0.0f),
      depth(static_cast<std::size_t>(w) * h, std::numeric_limits<float>::infinity()) {
  APBR_CHECK(w > 0 && h > 0, "image size must be positive");
}

namespace {

std::string lowerExtension(const std::string& path) {
  std::string ext = std::filesystem::path(path).extension().string();
  std::transform(ext.begin(), ext.end(), ext.begin(), [](unsigned char c) { return static_cast<char>(std::tolower(c)); });
  return ext;
}

OIIO_NS::ImageBuf toImageBuf(const Image& image, bool withDepth) {
  const int channels = withDepth ? 5 : 4;
  OIIO_NS::ImageSpec spec(image.width, image.height, channels, OIIO_NS::TypeDesc::FLOAT);
  spec.channelnames = {"R", "G", "B", "A"};
  if (withDepth) spec.channelnames.push_back("Z");
  spec.alpha_channel = 3;
  if (withDepth) spec.z_channel = 4;
  OIIO_NS::ImageBuf buf(spec);
  std::vector<float> pixels(image.pixelCount() * channels);
  for (std::size_t p = 0; p < image.pixelCount(); ++p) {
    for (int c = 0; c < 4; ++c) pixels[p * channels + c] = image.rgba[p * 4 + c];
    if (withDepth) pixels[p * channels + 4] = image.depth[p];
  }
  buf.set_pixels(OIIO_NS::ROI::All(), OIIO_NS::TypeDesc::FLOAT, pixels.data());
  return buf;
}

} // namespace

void writeImage(const Image& image, const std::string& path) {
  APBR_CHECK(image.rgba.size() == image.pixelCount() * 4, "image rgba size mismatch");
  const std::string ext = lowerExtension(path);
  const bool isFloat = ext == ".exr" || ext == ".hdr" || ext == ".tif" || ext == ".tiff";
  const bool withDepth = ext == ".exr" && image.depth.size() == image.pixelCount();
  OIIO_NS::ImageBuf buf = toImageBuf(image, withDepth);
  if (!isFloat) {
    // 8-bit formats: clamp to [0, 1] and round (OIIO converts on write).
    buf = OIIO_NS::ImageBufAlgo::clamp(buf, 0.0f, 1.0f);
    buf.set_write_format(OIIO_NS::TypeDesc::UINT8);
  }
  if (!buf.write(path)) throw RequestError("cannot write image '" + path + "': " + buf.geterror());
}

Image readImage(const std::string& path) {
  OIIO_NS::ImageBuf buf(path);
  if (!buf.read(0, 0, true, OIIO_NS::TypeDesc::FLOAT))
    throw RequestError("cannot read image '" + path + "': " + buf.geterror());
  const auto& spec = buf.spec();
  Image image(spec.width, spec.height);
  std::vector<float> pixels(static_cast<std::size_t>(spec.width) * spec.height * spec.nchannels);
  buf.get_pixels(OIIO_NS::ROI::All(), OIIO_NS::TypeDesc::FLOAT, pixels.data());
  const int n = spec.nchannels;
  for (std::size_t p = 0; p < image.pixelCount(); ++p) {
    const float* px = &pixels[p * n];
    float r = px[0], g = n >= 3 ? px[1] : px[0], b = n >= 3 ? px[2] : px[0];
    float a = n >= 4 ? px[3] : (n == 2 ? px[1] : 1.0f);
    image.rgba[p * 4 + 0] = r;
    image.rgba[p * 4 + 1] = g;
    image.rgba[p * 4 + 2] = b;
    image.rgba[p * 4 + 3] = a;
  }
  return image;
}

ImageDifference compareImages(const Image& a, const Image& b) {
  if (a.width != b.width || a.height != b.height)
    throw RequestError("images differ in size: " + std::to_string(a.width) + "x" + std::to_string(a.height) + " vs " +
                       std::to_string(b.width) + "x" + std::to_string(b.height));
  ImageDifference d;
  // A NaN pixel is a defect, not a small error: report it as the worst possible comparison.
  auto hasNaN = [](const Image& im) { return std::any_of(im.rgba.begin(), im.rgba.end(), [](float v) { return std::isnan(v); }); };
  if (hasNaN(a) || hasNaN(b)) {
    d.rmse = d.maxError = std::numeric_limits<double>::infinity();
    d.psnr = -std::numeric_limits<double>::infinity();
    d.differingPixels = static_cast<std::int64_t>(a.pixelCount());
    return d;
  }
  // OpenImageIO's comparison: RMS over all four channels, PSNR with peak 1, and the count of
  // pixels with any channel off by more than one 8-bit step.
  // (result.error is also set when any pixel fails the threshold, so it is not checked here.)
  const auto result = OIIO_NS::ImageBufAlgo::compare(toImageBuf(a, false), toImageBuf(b, false), 1.0f / 255.0f, 1.0f / 255.0f);
  d.rmse = result.rms_error;
  d.psnr = d.rmse > 0.0 ? 20.0 * std::log10(1.0 / d.rmse) : std::numeric_limits<double>::infinity();
  d.maxError = result.maxerror;
  d.differingPixels = static_cast<std::int64_t>(result.nfail);
  return d;
}

Image differenceImage(const Image& a, const Image& b, float gain) {
  compareImages(a, b); // size check
  Image out(a.width, a.height);
  for (std::size_t p = 0; p < a.pixelCount(); ++p) {
    for (int c = 0; c < 3; ++c) out.rgba[p * 4 + c] = std::abs(a.rgba[p * 4 + c] - b.rgba[p * 4 + c]) * gain;
    out.rgba[p * 4 + 3] = 1.0f;
  }
  return out;
}

} // namespace apbr::renderer
