// Mesh pass: world-space triangles, flat normals per vertex (meshes are expanded per triangle).
layout(location = APBR_MESH_POSITION_ATTRIBUTE) in vec4 positionAndMesh; // xyz world, w mesh index
layout(location = APBR_MESH_NORMAL_ATTRIBUTE) in vec4 faceNormal;      // xyz world
out vec3 worldPosition;
flat out vec3 normal;
flat out uint meshIndex;
void main() {
  worldPosition = positionAndMesh.xyz;
  normal = faceNormal.xyz;
  meshIndex = uint(positionAndMesh.w);
  gl_Position = frame.clipFromWorld * vec4(positionAndMesh.xyz, 1.0);
}
