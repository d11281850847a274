#include "apbr/server/frame_encoding.hpp"

#include <OpenImageIO/filesystem.h>
#include <OpenImageIO/imageio.h>
#include <algorithm>
#include <cmath>
#include <stdexcept>
#include <string>
#include <turbojpeg.h>

namespace apbr::server {

Rgb8Image compositeRgb8(const renderer::Image& image, const glm::dvec3& background) {
  Rgb8Image out;
  out.width = image.width;
  out.height = image.height;
  out.pixels.resize(image.pixelCount() * 3);
  for (std::size_t i = 0; i < image.pixelCount(); ++i) {
    const float alpha = std::clamp(image.rgba[4 * i + 3], 0.0f, 1.0f);
    for (int c = 0; c < 3; ++c) {
      // Premultiplied colour over the background: c + (1 - a) * bg.
      const double v = double(image.rgba[4 * i + c]) + (1.0 - alpha) * background[c];
      out.pixels[3 * i + c] = static_cast<unsigned char>(std::lround(std::clamp(v, 0.0, 1.0) * 255.0));
    }
  }
  return out;
}

std::vector<unsigned char> encodeJpeg(const Rgb8Image& image, int quality) {
  tjhandle handle = tjInitCompress();
  if (!handle) throw std::runtime_error(std::string("turbojpeg: ") + tjGetErrorStr());
  unsigned char* out = nullptr;
  unsigned long size = 0;
  const int rc = tjCompress2(handle, image.pixels.data(), image.width, 0, image.height, TJPF_RGB, &out, &size,
                             TJSAMP_420, quality, TJFLAG_FASTDCT);
  std::string error = rc != 0 ? tjGetErrorStr2(handle) : "";
  std::vector<unsigned char> jpeg;
  if (rc == 0) jpeg.assign(out, out + size);
  tjFree(out);
  tjDestroy(handle);
  if (rc != 0) throw std::runtime_error("turbojpeg: " + error);
  return jpeg;
}

std::vector<unsigned char> encodePng(const Rgb8Image& image) {
  std::vector<unsigned char> bytes;
  OIIO::Filesystem::IOVecOutput proxy(bytes);
  // The name only picks the format: the bytes go to the proxy, never to a file.
  auto out = OIIO::ImageOutput::create("frame.png");
  if (!out) throw std::runtime_error("png: " + OIIO::geterror());
  if (!out->supports("ioproxy")) throw std::runtime_error("png: this OpenImageIO cannot write PNG into memory");
  if (!out->set_ioproxy(&proxy)) throw std::runtime_error("png: " + out->geterror());
  OIIO::ImageSpec spec(image.width, image.height, 3, OIIO::TypeDesc::UINT8);
  // zlib level 3: close to the default's size at about half its time, for interactive frames.
  spec.attribute("png:compressionLevel", 3);
  if (!out->open("frame.png", spec) || !out->write_image(OIIO::TypeDesc::UINT8, image.pixels.data()) || !out->close())
    throw std::runtime_error("png: " + out->geterror());
  return bytes;
}

} // namespace apbr::server
