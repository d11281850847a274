#include "gl/mesh_pass.hpp"

#include "gl/ensemble_accumulator.hpp"
#include "gl/shader_shared.hpp"
#include "gl/shader_sources.hpp"

#include <limits>

namespace apbr::renderer::gl {

namespace {
struct MeshVertex {
  glm::vec4 positionAndMesh;
  glm::vec4 faceNormal;
};
static_assert(sizeof(MeshVertex) == 32);
} // namespace

MeshPass::MeshPass(GpuMemoryAccount& account, const std::vector<TriangleMesh>& meshes) : account_(account) {
  std::vector<MeshVertex> vertices;
  std::vector<glm::vec4> colours;
  for (std::size_t m = 0; m < meshes.size(); ++m) {
    const auto& mesh = meshes[m];
    colours.emplace_back(mesh.colour, mesh.opacity);
    for (const auto& tri : mesh.triangles) {
      const glm::vec3 a = mesh.positions.at(tri.x), b = mesh.positions.at(tri.y), c = mesh.positions.at(tri.z);
      const glm::vec3 n = glm::cross(b - a, c - a); // unnormalised: the shader normalises (a zero one is unshaded)
      for (const glm::vec3& p : {a, b, c}) vertices.push_back({glm::vec4(p, float(m)), glm::vec4(n, 0.0f)});
    }
  }
  vertexCount_ = static_cast<GLsizei>(vertices.size());
  if (vertexCount_ == 0) return;
  program_ = linkProgram(composeShader({"shared.glsl", "random.glsl", "shading.glsl", "mesh.vert"}),
                         composeShader({"shared.glsl", "random.glsl", "shading.glsl", "mesh.frag"}));
  vertices_ = Buffer(account, GpuMemoryUse::Meshes, static_cast<std::int64_t>(vertices.size() * sizeof(MeshVertex)),
                     vertices.data(), 0);
  meshColours_ = Buffer(account, GpuMemoryUse::Meshes, static_cast<std::int64_t>(colours.size() * sizeof(glm::vec4)),
                        colours.data(), 0);
  GLuint vao = 0;
  glCreateVertexArrays(1, &vao);
  vertexArray_ = VertexArray(vao);
  glVertexArrayVertexBuffer(vao, 0, vertices_.get(), 0, sizeof(MeshVertex));
  glEnableVertexArrayAttrib(vao, kMeshPositionAttribute);
  glEnableVertexArrayAttrib(vao, kMeshNormalAttribute);
  glVertexArrayAttribFormat(vao, kMeshPositionAttribute, 4, GL_FLOAT, GL_FALSE, offsetof(MeshVertex, positionAndMesh));
  glVertexArrayAttribFormat(vao, kMeshNormalAttribute, 4, GL_FLOAT, GL_FALSE, offsetof(MeshVertex, faceNormal));
  glVertexArrayAttribBinding(vao, kMeshPositionAttribute, 0);
  glVertexArrayAttribBinding(vao, kMeshNormalAttribute, 0);
  checkError("mesh upload");
}

void MeshPass::ensureTargets(int width, int height) {
  if (width == width_ && height == height_ && framebuffer_) return;
  framebuffer_.reset();
  colour_ = Texture::create2D(account_, GpuMemoryUse::RenderTargets, GL_RGBA32F, width, height);
  distance_ = Texture::create2D(account_, GpuMemoryUse::RenderTargets, GL_R32F, width, height);
  depth_ = Texture::create2D(account_, GpuMemoryUse::RenderTargets, GL_DEPTH_COMPONENT32F, width, height);
  GLuint fbo = 0;
  glCreateFramebuffers(1, &fbo);
  framebuffer_ = Framebuffer(fbo);
  glNamedFramebufferTexture(fbo, GL_COLOR_ATTACHMENT0, colour_.get(), 0);
  glNamedFramebufferTexture(fbo, GL_COLOR_ATTACHMENT1, distance_.get(), 0);
  glNamedFramebufferTexture(fbo, GL_DEPTH_ATTACHMENT, depth_.get(), 0);
  // Draw buffer i takes the fragment output at location i.
  GLenum buffers[2] = {};
  buffers[kMeshColourOutput] = GL_COLOR_ATTACHMENT0;
  buffers[kMeshDistanceOutput] = GL_COLOR_ATTACHMENT1;
  glNamedFramebufferDrawBuffers(fbo, 2, buffers);
  if (glCheckNamedFramebufferStatus(fbo, GL_FRAMEBUFFER) != GL_FRAMEBUFFER_COMPLETE)
    throw Error("mesh pass framebuffer incomplete");
  width_ = width;
  height_ = height;
}

void MeshPass::render(int width, int height) {
  ensureTargets(width, height);
  const float noColour[4] = {0.0f, 0.0f, 0.0f, 0.0f};
  const float noSurface = std::numeric_limits<float>::infinity();
  glClearNamedFramebufferfv(framebuffer_.get(), GL_COLOR, 0, noColour);
  glClearNamedFramebufferfv(framebuffer_.get(), GL_COLOR, 1, &noSurface);
  const float farDepth = 1.0f;
  glClearNamedFramebufferfv(framebuffer_.get(), GL_DEPTH, 0, &farDepth);
  if (empty()) return;
  glBindFramebuffer(GL_FRAMEBUFFER, framebuffer_.get());
  glViewport(0, 0, width, height);
  glEnable(GL_DEPTH_TEST);
  glDepthFunc(GL_LESS);
  glDisable(GL_CULL_FACE); // surfaces are two-sided, as in the reference
  glDisable(GL_BLEND);
  glUseProgram(program_.get());
  glBindBufferBase(GL_SHADER_STORAGE_BUFFER, kMeshColours, meshColours_.get());
  glBindVertexArray(vertexArray_.get());
  glDrawArrays(GL_TRIANGLES, 0, vertexCount_);
  glBindVertexArray(0);
  glBindFramebuffer(GL_FRAMEBUFFER, 0);
  glMemoryBarrier(GL_TEXTURE_FETCH_BARRIER_BIT | GL_SHADER_IMAGE_ACCESS_BARRIER_BIT);
  checkError("mesh pass");
}

void bindFusionImages(const EnsembleAccumulator& accumulator, const MeshPass& meshes) {
  glBindImageTexture(kSumImage, accumulator.sumTexture(), 0, GL_FALSE, 0, GL_READ_WRITE, GL_RGBA32F);
  glBindImageTexture(kDepthImage, accumulator.depthTexture(), 0, GL_FALSE, 0, GL_WRITE_ONLY, GL_R32F);
  glBindImageTexture(kSurfaceColourImage, meshes.colourTexture(), 0, GL_FALSE, 0, GL_READ_ONLY, GL_RGBA32F);
  glBindImageTexture(kSurfaceDistanceImage, meshes.distanceTexture(), 0, GL_FALSE, 0, GL_READ_ONLY, GL_R32F);
}

} // namespace apbr::renderer::gl
