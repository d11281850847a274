// O-PBR projection, step 1: each pixel's depth key starts at the mesh pass's surviving surface
// (its ray distance's float bits: non-negative floats order as unsigned integers, +inf above
// all), so the surface occludes particles behind it; no particle has won yet.
layout(local_size_x = APBR_PIXEL_GROUP, local_size_y = APBR_PIXEL_GROUP) in;
layout(r32f, binding = APBR_IMAGE_SURFACE_DISTANCE) readonly uniform image2D meshDistance;
layout(r32ui, binding = APBR_IMAGE_DEPTH_KEYS) writeonly uniform uimage2D depthKeys;
layout(r32ui, binding = APBR_IMAGE_WINNERS) writeonly uniform uimage2D winners;
void main() {
  ivec2 p = ivec2(gl_GlobalInvocationID.xy);
  if (any(greaterThanEqual(p, frame.image.xy))) return;
  float t = imageLoad(meshDistance, p).r;
  imageStore(depthKeys, p, uvec4(floatBitsToUint(t > 0.0 ? t : 0.0)));
  imageStore(winners, p, uvec4(0xffffffffu));
}
