#pragma once
// RAII owners for GL objects (STYLE.md habit 7). Buffers and textures charge their bytes to a
// GpuMemoryAccount before the GL allocation and release them on destruction, so every GPU
// allocation is accounted. Only code under renderer/src/gl includes this header.
#include "apbr/renderer/gpu_memory.hpp"

#include <epoxy/gl.h>

#include <string>
#include <utility>

namespace apbr::renderer::gl {

/// A GL name with a deleter; move-only.
template <void (*Delete)(GLuint)> class Handle {
public:
  Handle() = default;
  explicit Handle(GLuint name) : name_(name) {}
  ~Handle() { reset(); }
  Handle(Handle&& other) noexcept : name_(std::exchange(other.name_, 0)) {}
  Handle& operator=(Handle&& other) noexcept {
    if (this != &other) {
      reset();
      name_ = std::exchange(other.name_, 0);
    }
    return *this;
  }
  Handle(const Handle&) = delete;
  Handle& operator=(const Handle&) = delete;
  GLuint get() const { return name_; }
  explicit operator bool() const { return name_ != 0; }
  void reset() {
    if (name_) Delete(name_);
    name_ = 0;
  }

private:
  GLuint name_ = 0;
};

inline void deleteShader(GLuint n) { glDeleteShader(n); }
inline void deleteProgram(GLuint n) { glDeleteProgram(n); }
inline void deleteFramebuffer(GLuint n) { glDeleteFramebuffers(1, &n); }
inline void deleteVertexArray(GLuint n) { glDeleteVertexArrays(1, &n); }
inline void deleteBufferName(GLuint n) { glDeleteBuffers(1, &n); }
inline void deleteTextureName(GLuint n) { glDeleteTextures(1, &n); }
inline void deleteQuery(GLuint n) { glDeleteQueries(1, &n); }

using Shader = Handle<deleteShader>;
using Program = Handle<deleteProgram>;
using Framebuffer = Handle<deleteFramebuffer>;
using VertexArray = Handle<deleteVertexArray>;
using Query = Handle<deleteQuery>;

/// Waits until every command issued on the current context so far has run on the device (a
/// fence and a client wait, flushing). Throws Error when the wait fails (a lost context).
void waitForDevice();

/// The bytes of an allocation, charged to an account for as long as it lives.
class Charge {
public:
  Charge() = default;
  Charge(GpuMemoryAccount& account, GpuMemoryUse use, std::int64_t bytes) : account_(&account), use_(use), bytes_(bytes) {
    account.charge(use, bytes); // throws GpuBudgetExceeded before anything is allocated
  }
  ~Charge() { reset(); }
  Charge(Charge&& o) noexcept : account_(std::exchange(o.account_, nullptr)), use_(o.use_), bytes_(std::exchange(o.bytes_, 0)) {}
  Charge& operator=(Charge&& o) noexcept {
    if (this != &o) {
      reset();
      account_ = std::exchange(o.account_, nullptr);
      use_ = o.use_;
      bytes_ = std::exchange(o.bytes_, 0);
    }
    return *this;
  }
  Charge(const Charge&) = delete;
  Charge& operator=(const Charge&) = delete;
  std::int64_t bytes() const { return bytes_; }
  void reset() {
    if (account_) account_->release(use_, bytes_);
    account_ = nullptr;
    bytes_ = 0;
  }

private:
  GpuMemoryAccount* account_ = nullptr;
  GpuMemoryUse use_ = GpuMemoryUse::Scratch;
  std::int64_t bytes_ = 0;
};

/// An immutable-storage buffer (glNamedBufferStorage), charged to an account.
class Buffer {
public:
  Buffer() = default;
  Buffer(GpuMemoryAccount& account, GpuMemoryUse use, std::int64_t bytes, const void* data = nullptr,
         GLbitfield flags = GL_DYNAMIC_STORAGE_BIT);
  GLuint get() const { return name_.get(); }
  std::int64_t bytes() const { return charge_.bytes(); }
  explicit operator bool() const { return static_cast<bool>(name_); }

private:
  Charge charge_; // declared first: released after the GL name is deleted
  Handle<deleteBufferName> name_;
};

/// An immutable-storage texture (glTextureStorage2D/3D), charged to an account.
class Texture {
public:
  Texture() = default;
  static Texture create2D(GpuMemoryAccount& account, GpuMemoryUse use, GLenum internalFormat, int width, int height);
  static Texture create3D(GpuMemoryAccount& account, GpuMemoryUse use, GLenum internalFormat, int width, int height,
                          int depth);
  GLuint get() const { return name_.get(); }
  std::int64_t bytes() const { return charge_.bytes(); }
  explicit operator bool() const { return static_cast<bool>(name_); }

private:
  Charge charge_;
  Handle<deleteTextureName> name_;
};

/// Bytes per texel of the internal formats the renderer uses; throws for others.
std::int64_t bytesPerTexel(GLenum internalFormat);

/// Compiles and links a program from GLSL sources; throws Error with the info log on failure.
Program linkProgram(const std::string& computeSource);
Program linkProgram(const std::string& vertexSource, const std::string& fragmentSource);

/// Throws Error naming `what` if glGetError reports an error (out of memory included).
void checkError(const char* what);

} // namespace apbr::renderer::gl
