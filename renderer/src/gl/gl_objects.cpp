#include "gl/gl_objects.hpp"

#include "apbr/renderer/errors.hpp"

#include <vector>

namespace apbr::renderer::gl {

void waitForDevice() {
  GLsync fence = glFenceSync(GL_SYNC_GPU_COMMANDS_COMPLETE, 0);
  if (!fence) throw Error("glFenceSync failed");
  // The first wait flushes. The loop waits for the device, not a clock: a device that stops
  // loses the context, which answers GL_WAIT_FAILED (or signals), so it cannot spin for ever.
  GLenum state = GL_TIMEOUT_EXPIRED;
  while (state == GL_TIMEOUT_EXPIRED) state = glClientWaitSync(fence, GL_SYNC_FLUSH_COMMANDS_BIT, 1'000'000'000);
  glDeleteSync(fence);
  if (state == GL_WAIT_FAILED) throw Error("glClientWaitSync failed");
}

Buffer::Buffer(GpuMemoryAccount& account, GpuMemoryUse use, std::int64_t bytes, const void* data, GLbitfield flags)
    : charge_(account, use, bytes) {
  GLuint n = 0;
  glCreateBuffers(1, &n);
  name_ = Handle<deleteBufferName>(n);
  // A zero-size store is invalid in GL; one byte keeps empty sets valid without special cases.
  glNamedBufferStorage(n, bytes > 0 ? bytes : 1, data, flags);
  checkError("buffer allocation");
}

Texture Texture::create2D(GpuMemoryAccount& account, GpuMemoryUse use, GLenum internalFormat, int width, int height) {
  Texture t;
  t.charge_ = Charge(account, use, bytesPerTexel(internalFormat) * width * height);
  GLuint n = 0;
  glCreateTextures(GL_TEXTURE_2D, 1, &n);
  t.name_ = Handle<deleteTextureName>(n);
  glTextureStorage2D(n, 1, internalFormat, width, height);
  checkError("2D texture allocation");
  return t;
}

Texture Texture::create3D(GpuMemoryAccount& account, GpuMemoryUse use, GLenum internalFormat, int width, int height,
                          int depth) {
  Texture t;
  t.charge_ = Charge(account, use, bytesPerTexel(internalFormat) * width * height * depth);
  GLuint n = 0;
  glCreateTextures(GL_TEXTURE_3D, 1, &n);
  t.name_ = Handle<deleteTextureName>(n);
  glTextureStorage3D(n, 1, internalFormat, width, height, depth);
  checkError("3D texture allocation");
  return t;
}

std::int64_t bytesPerTexel(GLenum internalFormat) {
  switch (internalFormat) {
  case GL_R8: case GL_R8UI: return 1;
  case GL_R16: case GL_R16UI: case GL_R16I: case GL_R16F: case GL_R16_SNORM: return 2;
  case GL_R32F: case GL_R32UI: case GL_R32I: case GL_RGBA8: case GL_DEPTH_COMPONENT32F: case GL_DEPTH_COMPONENT32: return 4;
  case GL_RG32UI: case GL_RG32F: case GL_RGBA16F: return 8;
  case GL_RGBA32F: case GL_RGBA32UI: return 16;
  default: throw InvariantError("bytesPerTexel: unlisted internal format " + std::to_string(internalFormat));
  }
}

namespace {

Shader compile(GLenum stage, const std::string& source) {
  Shader shader(glCreateShader(stage));
  const char* text = source.c_str();
  glShaderSource(shader.get(), 1, &text, nullptr);
  glCompileShader(shader.get());
  GLint ok = GL_FALSE;
  glGetShaderiv(shader.get(), GL_COMPILE_STATUS, &ok);
  if (!ok) {
    GLint length = 0;
    glGetShaderiv(shader.get(), GL_INFO_LOG_LENGTH, &length);
    std::vector<char> log(static_cast<std::size_t>(std::max(length, 1)));
    glGetShaderInfoLog(shader.get(), length, nullptr, log.data());
    throw Error(std::string("GLSL compile error: ") + log.data());
  }
  return shader;
}

Program link(std::initializer_list<const Shader*> shaders) {
  Program program(glCreateProgram());
  for (const Shader* s : shaders) glAttachShader(program.get(), s->get());
  glLinkProgram(program.get());
  GLint ok = GL_FALSE;
  glGetProgramiv(program.get(), GL_LINK_STATUS, &ok);
  if (!ok) {
    GLint length = 0;
    glGetProgramiv(program.get(), GL_INFO_LOG_LENGTH, &length);
    std::vector<char> log(static_cast<std::size_t>(std::max(length, 1)));
    glGetProgramInfoLog(program.get(), length, nullptr, log.data());
    throw Error(std::string("GLSL link error: ") + log.data());
  }
  return program;
}

} // namespace

Program linkProgram(const std::string& computeSource) {
  const Shader cs = compile(GL_COMPUTE_SHADER, computeSource);
  return link({&cs});
}

Program linkProgram(const std::string& vertexSource, const std::string& fragmentSource) {
  const Shader vs = compile(GL_VERTEX_SHADER, vertexSource);
  const Shader fs = compile(GL_FRAGMENT_SHADER, fragmentSource);
  return link({&vs, &fs});
}

void checkError(const char* what) {
  const GLenum error = glGetError();
  if (error == GL_NO_ERROR) return;
  if (error == GL_OUT_OF_MEMORY) throw GpuBudgetExceeded(std::string("GPU out of memory during ") + what);
  throw Error(std::string("GL error ") + std::to_string(error) + " during " + what);
}

} // namespace apbr::renderer::gl
