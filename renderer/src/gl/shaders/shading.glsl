// Blinn-Phong headlight, two-sided, exactly as the CPU reference (renderer/src/reference):
// c * (ambient + diffuse * |n.l|) + specular * |n.h|^shininess, light and eye along the ray, so
// h = l. A zero or non-finite gradient has no direction: c * (ambient + diffuse).
vec3 shade(vec3 colour, vec3 gradient, vec3 rayDirection) {
  if (frame.keys.w == 0u) return colour;
  float len = length(gradient);
  if (!(len > 0.0) || isinf(len) || isnan(len)) return colour * (frame.shadingTerms.x + frame.shadingTerms.y);
  float nl = min(abs(dot(gradient / len, rayDirection)), 1.0); // rounding may pass 1, as on the CPU
  return colour * (frame.shadingTerms.x + frame.shadingTerms.y * nl) + vec3(frame.shadingTerms.z * pow(nl, frame.shadingTerms.w));
}
