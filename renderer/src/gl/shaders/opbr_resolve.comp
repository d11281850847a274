// O-PBR projection, step 4, one invocation per pixel: the winning particle's TF colour (of its
// layer, at its scalar) shaded with its normal and the pixel's ray, with alpha 1; else the
// surviving mesh surface; else the background. Added into the ensemble sum (one invocation per
// pixel, so no atomics) with the hit's ray distance as the ensemble's depth.
layout(local_size_x = APBR_PIXEL_GROUP, local_size_y = APBR_PIXEL_GROUP) in;
layout(std430, binding = APBR_BINDING_PARTICLES) readonly buffer ParticleBlock { ParticleGpu particles[]; };
layout(rgba32f, binding = APBR_IMAGE_SUM) uniform image2D sumImage;
layout(r32ui, binding = APBR_IMAGE_DEPTH_KEYS) readonly uniform uimage2D depthKeys;
layout(r32ui, binding = APBR_IMAGE_WINNERS) readonly uniform uimage2D winners;
layout(r32f, binding = APBR_IMAGE_DEPTH) writeonly uniform image2D depthImage;
layout(rgba32f, binding = APBR_IMAGE_SURFACE_COLOUR) readonly uniform image2D meshColour;
layout(r32f, binding = APBR_IMAGE_SURFACE_DISTANCE) readonly uniform image2D meshDistance;
uniform uint layerBegin[APBR_MAX_LAYERS + 1]; // the set's layer ranges (ParticleSet::layerBegin)
uniform vec2 quantisation[APBR_MAX_LAYERS];
uniform uint layerCount;

void main() {
  ivec2 px = ivec2(gl_GlobalInvocationID.xy);
  if (any(greaterThanEqual(px, frame.image.xy))) return;
  uint w = imageLoad(winners, px).r;
  vec4 rgba;
  float depth;
  if (w != 0xffffffffu) {
    uint attributes = particles[w].attributes;
    uint layer = 0u;
    for (uint l = 1u; l < layerCount; ++l)
      if (w >= layerBegin[l]) layer = l;
    vec3 normal;
    particleNormal(attributes, normal); // zero where none: shade() then leaves it unlit
    vec3 origin, direction;
    pixelRay(vec2(px) + 0.5, origin, direction);
    rgba = vec4(shade(tfColour(layer, particleScalar(attributes, quantisation[layer])), normal, direction), 1.0);
    depth = uintBitsToFloat(imageLoad(depthKeys, px).r);
  } else {
    depth = imageLoad(meshDistance, px).r;
    rgba = depth < uintBitsToFloat(0x7f800000u) ? imageLoad(meshColour, px) : frame.background;
  }
  imageStore(sumImage, px, imageLoad(sumImage, px) + rgba);
  imageStore(depthImage, px, vec4(depth));
}
