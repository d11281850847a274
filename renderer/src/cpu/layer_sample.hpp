#pragma once
// One I-PBR sample of the CPU back end's layers: one layer's field read and interpolated from its
// resident block, classified by its dense TF and shaded (rules 4 and 5 of
// renderer/src/reference/reference_renderer.cpp, in float), and all layers fused. Used by the
// ray caster (cpu/ray_caster.cpp) for the samples its SIMD batches do not take.
#include "cpu/ray_caster.hpp"

#include <glm/glm.hpp>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <optional>

namespace apbr::renderer::cpu {

/// A layer's contribution at one sample.
struct LayerSample {
  float a = 0.0f;
  float sigma = 0.0f;
  glm::vec3 colour{0.0f};
};

/// Reads and interpolates one layer's field at one index point from its block.
class LayerReader {
public:
  LayerReader(const FrameSetup& s, const VoxelBlock& block, std::size_t layer)
      : setup_(s), block_(block), tf_(s.tfs[layer]), missing_(s.missingValues[layer]) {}

  /// Rule 4 and 5 at p for a segment of length h: false where the layer adds nothing.
  bool sample(const glm::dvec3& p, float h, bool withSigma, bool withColour, const glm::vec3& direction,
              LayerSample& out) const {
    switch (block_.type) {
    case ScalarType::UInt8: return sampleTyped<std::uint8_t>(p, h, withSigma, withColour, direction, out);
    case ScalarType::UInt16: return sampleTyped<std::uint16_t>(p, h, withSigma, withColour, direction, out);
    case ScalarType::Int16: return sampleTyped<std::int16_t>(p, h, withSigma, withColour, direction, out);
    case ScalarType::Float32: return sampleTyped<float>(p, h, withSigma, withColour, direction, out);
    }
    return false;
  }

private:
  std::int64_t offsetOf(const std::array<std::int64_t, 3>& lo) const {
    const std::int64_t e = block_.edge;
    return ((lo[2] - block_.origin[2]) * e + (lo[1] - block_.origin[1])) * e + (lo[0] - block_.origin[0]);
  }

  template <typename T> void corners(std::int64_t offset, float v[8]) const {
    const T* d = static_cast<const T*>(block_.data()) + offset;
    const std::int64_t e = block_.edge, e2 = e * e;
    v[0] = static_cast<float>(d[0]);
    v[1] = static_cast<float>(d[1]);
    v[2] = static_cast<float>(d[e]);
    v[3] = static_cast<float>(d[e + 1]);
    v[4] = static_cast<float>(d[e2]);
    v[5] = static_cast<float>(d[e2 + 1]);
    v[6] = static_cast<float>(d[e2 + e]);
    v[7] = static_cast<float>(d[e2 + e + 1]);
  }

  template <typename T> float voxel(std::int64_t offset) const {
    return static_cast<float>(static_cast<const T*>(block_.data())[offset]);
  }

  /// reference::interpolate for a block holding special voxels: missing corners dropped and the
  /// rest renormalised, infinities as the TF's end values, the result clamped to the corners.
  template <typename T> bool interpolateChecked(const glm::dvec3& p, float& value, float& weight, float v[8]) const {
    const std::array<std::int64_t, 3> lo{static_cast<std::int64_t>(std::floor(p.x)), static_cast<std::int64_t>(std::floor(p.y)),
                                         static_cast<std::int64_t>(std::floor(p.z))};
    const float fx = static_cast<float>(p.x - static_cast<double>(lo[0]));
    const float fy = static_cast<float>(p.y - static_cast<double>(lo[1]));
    const float fz = static_cast<float>(p.z - static_cast<double>(lo[2]));
    const std::int64_t offset = offsetOf(lo);
    const std::int64_t e = block_.edge, e2 = e * e;
    const std::int64_t at[8] = {0, 1, e, e + 1, e2, e2 + 1, e2 + e, e2 + e + 1};
    bool allValid = true;
    float low = std::numeric_limits<float>::infinity(), high = -low;
    for (int c = 0; c < 8; ++c) {
      const T raw = static_cast<const T*>(block_.data())[offset + at[c]];
      float x = static_cast<float>(raw);
      if (std::isnan(x) || (missing_ && static_cast<float>(raw) == *missing_)) {
        x = std::numeric_limits<float>::quiet_NaN();
        allValid = false;
      } else {
        if (std::isinf(x)) x = x > 0.0f ? tf_.infHigh() : tf_.infLow();
        low = std::min(low, x);
        high = std::max(high, x);
      }
      v[c] = x;
    }
    if (allValid) {
      value = trilinear(v, fx, fy, fz);
      weight = 1.0f;
    } else {
      float sum = 0.0f;
      weight = 0.0f;
      for (int c = 0; c < 8; ++c) {
        if (std::isnan(v[c])) continue;
        const float w = ((c & 1) ? fx : 1.0f - fx) * ((c & 2) ? fy : 1.0f - fy) * ((c & 4) ? fz : 1.0f - fz);
        sum += w * v[c];
        weight += w;
      }
      if (!(weight > 0.0f)) return false;
      value = sum / weight;
      weight = std::min(weight, 1.0f);
    }
    value = std::clamp(value, low, high);
    return true;
  }

  static float lerp(float a, float b, float t) { return a + t * (b - a); }
  /// The reference's nested lerps: equal corners give exactly their value.
  static float trilinear(const float v[8], float fx, float fy, float fz) {
    const float c00 = lerp(v[0], v[1], fx), c10 = lerp(v[2], v[3], fx);
    const float c01 = lerp(v[4], v[5], fx), c11 = lerp(v[6], v[7], fx);
    return lerp(lerp(c00, c10, fy), lerp(c01, c11, fy), fz);
  }
  static float lerp2(float a00, float a10, float a01, float a11, float s, float t) {
    return lerp(lerp(a00, a10, s), lerp(a01, a11, s), t);
  }

  /// Rule 5's central differences from the 32 voxels they share (ipbr.comp's sharedGradient):
  /// each side value is a bilinear mix of a slice with the sample's own fractions. Only for
  /// blocks without special voxels.
  template <typename T> glm::vec3 sharedGradient(std::int64_t offset, const float v[8], float fx, float fy, float fz) const {
    const std::int64_t e = block_.edge, e2 = e * e;
    float ex[8], ey[8], ez[8];
    for (int c = 0; c < 8; ++c) {
      const std::int64_t bx = c & 1, by = (c >> 1) & 1, bz = c >> 2;
      const std::int64_t sx = 3 * bx - 1, sy = 3 * by - 1, sz = 3 * bz - 1;
      ex[c] = voxel<T>(offset + bz * e2 + by * e + sx);
      ey[c] = voxel<T>(offset + bz * e2 + sy * e + bx);
      ez[c] = voxel<T>(offset + sz * e2 + by * e + bx);
    }
    glm::vec3 g;
    const float xm = lerp2(ex[0], ex[2], ex[4], ex[6], fy, fz), x0 = lerp2(v[0], v[2], v[4], v[6], fy, fz);
    const float x1 = lerp2(v[1], v[3], v[5], v[7], fy, fz), x2 = lerp2(ex[1], ex[3], ex[5], ex[7], fy, fz);
    g.x = 0.5f * (lerp(x1, x2, fx) - lerp(xm, x0, fx));
    const float ym = lerp2(ey[0], ey[1], ey[4], ey[5], fx, fz), y0 = lerp2(v[0], v[1], v[4], v[5], fx, fz);
    const float y1 = lerp2(v[2], v[3], v[6], v[7], fx, fz), y2 = lerp2(ey[2], ey[3], ey[6], ey[7], fx, fz);
    g.y = 0.5f * (lerp(y1, y2, fy) - lerp(ym, y0, fy));
    const float zm = lerp2(ez[0], ez[1], ez[2], ez[3], fx, fy), z0 = lerp2(v[0], v[1], v[2], v[3], fx, fy);
    const float z1 = lerp2(v[4], v[5], v[6], v[7], fx, fy), z2 = lerp2(ez[4], ez[5], ez[6], ez[7], fx, fy);
    g.z = 0.5f * (lerp(z1, z2, fz) - lerp(zm, z0, fz));
    return g;
  }

  /// Rule 5 with one-sided differences where a side has no valid voxel (reference worldNormal).
  template <typename T> glm::vec3 checkedGradient(const glm::dvec3& p, float centre) const {
    glm::vec3 g(0.0f);
    float scratch[8];
    for (int a = 0; a < 3; ++a) {
      glm::dvec3 plus = p, minus = p;
      plus[a] += 1.0;
      minus[a] -= 1.0;
      float vp = 0, wp = 0, vm = 0, wm = 0;
      const bool hp = interpolateChecked<T>(plus, vp, wp, scratch) && wp > 0.0f;
      const bool hm = interpolateChecked<T>(minus, vm, wm, scratch) && wm > 0.0f;
      g[a] = hp && hm ? 0.5f * (vp - vm) : hp ? vp - centre : hm ? centre - vm : 0.0f;
    }
    return g;
  }

  glm::vec3 shade(const glm::vec3& c, const glm::vec3& indexGradient, const glm::vec3& direction) const {
    const glm::vec3 g = setup_.gradientToWorld * indexGradient;
    const float length = glm::length(g);
    if (!(length > 0.0f) || !std::isfinite(length)) return c * (setup_.ambient + setup_.diffuse);
    const float nl = std::min(std::abs(glm::dot(g / length, direction)), 1.0f);
    return c * (setup_.ambient + setup_.diffuse * nl) + glm::vec3(setup_.specular * std::pow(nl, setup_.shininess));
  }

  template <typename T>
  bool sampleTyped(const glm::dvec3& p, float h, bool withSigma, bool withColour, const glm::vec3& direction,
                   LayerSample& out) const {
    float v[8];
    float value = 0.0f, weight = 1.0f;
    std::int64_t offset = 0;
    float fx = 0, fy = 0, fz = 0;
    if (!block_.special) {
      const std::array<std::int64_t, 3> lo{static_cast<std::int64_t>(std::floor(p.x)), static_cast<std::int64_t>(std::floor(p.y)),
                                           static_cast<std::int64_t>(std::floor(p.z))};
      fx = static_cast<float>(p.x - static_cast<double>(lo[0]));
      fy = static_cast<float>(p.y - static_cast<double>(lo[1]));
      fz = static_cast<float>(p.z - static_cast<double>(lo[2]));
      offset = offsetOf(lo);
      corners<T>(offset, v);
      value = trilinear(v, fx, fy, fz);
    } else if (!interpolateChecked<T>(p, value, weight, v)) {
      return false;
    }
    const float alphaTf = tf_.alpha(value);
    out.a = tf_.corrected(alphaTf, weight * h);
    if (!(out.a > 0.0f)) return false;
    out.sigma = withSigma ? tf_.extinction(alphaTf) * weight : 0.0f;
    if (withColour) {
      out.colour = tf_.colour(value);
      if (setup_.shading) {
        const glm::vec3 g = block_.special ? checkedGradient<T>(p, value) : sharedGradient<T>(offset, v, fx, fy, fz);
        out.colour = shade(out.colour, g, direction);
      }
    }
    return true;
  }

  const FrameSetup& setup_;
  const VoxelBlock& block_;
  const DenseTransferFunction& tf_;
  const std::optional<float>& missing_;
};

/// All layers at one sample (rule 4's fusion of independent media).
struct Sample {
  float alpha = 0.0f;           // 1 - prod(1 - a_i), or the single layer's own a_i
  float transmittance = 1.0f;   // prod(1 - a_i)
  int contributing = 0;
  glm::vec3 colour{0.0f};       // the extinction-weighted mix (only when asked for)
};

} // namespace apbr::renderer::cpu
