#pragma once
// The automatic O-PBR particle radius, rounded so that zooming back finds the sets made before.
namespace apbr::renderer {

/// The automatic radius (ParticleSettings::radius = 0) rounded to a power of sqrt(2): the exact
/// value follows the camera distance, so every zoom step would make new particle sets; rounded,
/// a zoom in / out / in comes back to radii already generated (and cached). The step of sqrt(2)
/// keeps the radius within a factor 2^(1/4) (19 %) of the one-pixel footprint. Throws
/// RequestError unless `radius` is finite and > 0.
double bucketParticleRadius(double radius);

} // namespace apbr::renderer
