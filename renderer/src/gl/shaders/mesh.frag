// Stochastic transparency (Enderton et al., "Stochastic Transparency", I3D 2010): a fragment
// survives with probability equal to its mesh's opacity, keyed on (pixel, triangle, ensemble,
// frame, seed), so the average over ensembles composites every surface with its opacity in depth order
// without sorting. The survivor writes its shaded colour and its ray distance t.
in vec3 worldPosition;
flat in vec3 normal;
flat in uint meshIndex;
layout(std430, binding = APBR_BINDING_MESH_COLOURS) readonly buffer MeshColourBlock {
  vec4 meshColours[]; // rgb, opacity
};
layout(location = APBR_MESH_COLOUR_OUTPUT) out vec4 outColour;
layout(location = APBR_MESH_DISTANCE_OUTPUT) out float outDistance;
void main() {
  vec4 co = meshColours[meshIndex];
  RandomStream s = randomStream(hashKey(uint(gl_FragCoord.x), uint(gl_FragCoord.y), uint(gl_PrimitiveID) ^ (meshIndex << 24),
                                        pcgHash(frame.keys.x) ^ uint(frame.image.z) ^ (frame.keys.y << 16)));
  if (uniform01(s) >= co.a) discard;
  vec3 direction;
  float t;
  if (frame.eye.w == 0.0) {
    direction = normalize(worldPosition - frame.eye.xyz);
    t = length(worldPosition - frame.eye.xyz) - frame.forward.w / dot(direction, frame.forward.xyz);
  } else {
    direction = frame.forward.xyz;
    t = dot(worldPosition - frame.eye.xyz, frame.forward.xyz) - frame.forward.w;
  }
  outColour = vec4(shade(co.rgb, normal, direction), 1.0);
  outDistance = t;
}
