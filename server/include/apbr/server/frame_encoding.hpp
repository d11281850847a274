#pragma once
// Frame images for the wire (protocol/README.md section 7): the renderer's premultiplied float
// RGBA composited over the frame background into 8-bit RGB, then JPEG (libjpeg-turbo) or PNG
// (OpenImageIO's PNG writer into memory, lossless).
#include "apbr/renderer/image.hpp"

#include <cstdint>
#include <glm/vec3.hpp>
#include <vector>

namespace apbr::server {

/// The colour behind the volume in every frame (a dark blue-grey the client's page matches).
inline constexpr double kFrameBackground[3] = {0.08, 0.08, 0.1};

/// 8-bit RGB rows, top row first, as the codecs take them.
struct Rgb8Image {
  int width = 0;
  int height = 0;
  std::vector<unsigned char> pixels; // width * height * 3
};

/// c + (1 - a) * background per channel, clamped to [0, 1], rounded to 8 bits.
Rgb8Image compositeRgb8(const renderer::Image& image, const glm::dvec3& background);

/// A complete JPEG file; quality 1..100. Throws std::runtime_error with turbojpeg's message.
std::vector<unsigned char> encodeJpeg(const Rgb8Image& image, int quality);
/// A complete PNG file, lossless. Throws std::runtime_error with OpenImageIO's message.
std::vector<unsigned char> encodePng(const Rgb8Image& image);

} // namespace apbr::server
