#pragma once
// The transform and footprint test of O-PBR's projection (opbr_projector.cpp's splat) for many
// particles at once, in SIMD lanes through Highway with dynamic dispatch: the particles whose
// footprint is under a pixel (almost all at the automatic radius) come out as fragments; the
// rest are listed, and their pixel rectangles tested a row at a time (splatLarge).
#include "apbr/renderer/particles.hpp"

#include <cstddef>
#include <cstdint>

namespace apbr::renderer::cpu {

/// The camera terms of the footprint test, in float as the GL pass.
struct SplatCamera {
  float clipFromWorld[16]; // column-major, as glm
  float eye[3], forward[3];
  float nearPlane = 0.0f, focal = 0.0f, radius = 0.0f;
  bool perspective = true;
  int width = 0, height = 0;
  int tilesX = 0, tileShift = 6; // screen tiles of 2^tileShift pixels a side
  std::uint32_t ensemble = 0, seed = 0;
};

/// Fragments of one chunk, one array per field: the ray distance's float bits, the particle
/// index, the pixel (y * width + x) and its screen tile.
struct FragmentColumns {
  std::uint32_t* depthBits;
  std::uint32_t* index;
  std::uint32_t* pixel;
  std::uint32_t* tile;
};

/// Particles [begin, end) of `particles` (end - begin a multiple of splatLanes()): the ones
/// with a footprint under a pixel that land on the image are written as fragments (at most one
/// each, with probability equal to the footprint's area, as the scalar splat); the ones with a
/// larger footprint go into `large` for the scalar splat. Returns the fragments written and sets
/// `largeCount`. Lanes that the scalar splat would drop (NaN, behind the eye, clipped) write nothing.
std::size_t splatSubPixel(const SplatCamera& camera, const Particle* particles, std::uint32_t begin, std::uint32_t end,
                          const FragmentColumns& out, std::uint32_t* large, std::size_t& largeCount);

/// Particles per SIMD step of splatSubPixel.
std::size_t splatLanes();

/// The per-pixel rays of the image as columns (pixel y * width + x), each padded with
/// splatLanes() elements past the last pixel so that a SIMD step may read past a row's end.
struct PixelRayColumns {
  const float *originX, *originY, *originZ;
  const float *directionX, *directionY, *directionZ;
};

/// One particle of a footprint of a pixel or more, as the scalar splat has prepared it: its
/// position, the radius r of its test, the pixel rectangle [x0, x1] x [y0, y1] (inside the
/// image) and its depth key's two halves.
struct LargeFootprint {
  float position[3];
  float radius;
  int x0, x1, y0, y1;
  std::uint32_t depthBits, index;
};

/// The scalar splat's pixel loop for one large footprint, a row's pixels in SIMD lanes: every
/// pixel whose ray passes within the radius (|(p - origin) x direction| <= r, in the scalar
/// order of operations) is written as a fragment, in the scalar order. `out` must have room
/// for (x1 - x0 + 1) (y1 - y0 + 1) + splatLanes() fragments. Returns how many it wrote.
std::size_t splatLarge(const SplatCamera& camera, const PixelRayColumns& rays, const LargeFootprint& footprint,
                       const FragmentColumns& out);

} // namespace apbr::renderer::cpu
