#pragma once
// A headless OpenGL 4.5 core context through EGL, with no window system. The GL back end
// (renderer/src/gl) renders inside it; nothing outside the back end sees a GL or EGL name.
#include <cstdint>
#include <memory>
#include <string>

namespace apbr::renderer {

enum class GpuPreference : std::uint8_t {
  Any,      // an NVIDIA GPU if there is one, else any hardware device, else software (llvmpipe)
  Hardware, // fail unless a hardware device is found
  Software, // Mesa's software rasteriser (llvmpipe), as in CI
};

struct GpuContextOptions {
  GpuPreference preference = GpuPreference::Any;
  /// GL debug output (KHR_debug) logged through spdlog; on by default in Debug builds.
  bool debugOutput =
#ifdef NDEBUG
      false;
#else
      true;
#endif
};

struct GpuDeviceInfo {
  std::string vendor;      // GL_VENDOR
  std::string renderer;    // GL_RENDERER, e.g. "llvmpipe (LLVM 15.0.6, 256 bits)" or the GPU's name
  std::string version;     // GL_VERSION
  std::string eglPlatform; // "device" or "surfaceless"
  bool software = false;   // llvmpipe or another software rasteriser
};

/// One EGL display and GL context. A context is current on one thread at a time: the thread that
/// renders calls makeCurrent() first (the constructor leaves it current on the creating thread).
class GpuContext {
public:
  /// Throws Error with the EGL error and what was tried when no GL 4.5 core context can be made.
  explicit GpuContext(const GpuContextOptions& options = {});
  ~GpuContext();
  GpuContext(const GpuContext&) = delete;
  GpuContext& operator=(const GpuContext&) = delete;

  const GpuDeviceInfo& info() const;
  void makeCurrent();
  void releaseCurrent();
  /// Waits until every command issued on this context so far has run on the device (a fence and
  /// a client wait), so that a caller handing the context to another frame hands over the device
  /// too, not only the command stream. The context must be current.
  void finish();
  /// Free device memory in bytes where the driver tells (GL_NVX_gpu_memory_info,
  /// GL_ATI_meminfo); -1 where it does not (llvmpipe). The context must be current.
  std::int64_t freeDeviceMemory() const;

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// True when a GL 4.5 context can be created here (tests skip GPU cases cleanly otherwise).
bool gpuAvailable();
/// Why gpuAvailable() is false: the error of the probe's context creation; empty when it is true.
std::string gpuUnavailableReason();

} // namespace apbr::renderer
