// Headless EGL: a device from EGL_EXT_device_enumeration (EGL_EXT_platform_device), else Mesa's
// surfaceless platform; a GL 4.5 core context with no surface (EGL_KHR_surfaceless_context).
#include "apbr/renderer/gpu_context.hpp"

#include "apbr/renderer/errors.hpp"
#include "gl/gl_objects.hpp"

#include <epoxy/egl.h>
#include <epoxy/gl.h>
#include <spdlog/spdlog.h>

#include <cstring>
#include <map>
#include <mutex>
#include <vector>

namespace apbr::renderer {

namespace {

std::string eglErrorName(EGLint error) {
  switch (error) {
  case EGL_SUCCESS: return "EGL_SUCCESS";
  case EGL_NOT_INITIALIZED: return "EGL_NOT_INITIALIZED";
  case EGL_BAD_ACCESS: return "EGL_BAD_ACCESS";
  case EGL_BAD_ALLOC: return "EGL_BAD_ALLOC";
  case EGL_BAD_ATTRIBUTE: return "EGL_BAD_ATTRIBUTE";
  case EGL_BAD_CONFIG: return "EGL_BAD_CONFIG";
  case EGL_BAD_CONTEXT: return "EGL_BAD_CONTEXT";
  case EGL_BAD_DISPLAY: return "EGL_BAD_DISPLAY";
  case EGL_BAD_MATCH: return "EGL_BAD_MATCH";
  case EGL_BAD_PARAMETER: return "EGL_BAD_PARAMETER";
  default: return "EGL error " + std::to_string(error);
  }
}

bool hasExtension(const char* list, const char* name) {
  if (!list) return false;
  const std::size_t n = std::strlen(name);
  for (const char* p = list; (p = std::strstr(p, name)) != nullptr; p += n)
    if ((p == list || p[-1] == ' ') && (p[n] == ' ' || p[n] == '\0')) return true;
  return false;
}

enum class DeviceKind { Nvidia, Hardware, Software };

struct Candidate {
  EGLDeviceEXT device;
  DeviceKind kind;
};

std::vector<Candidate> enumerateDevices() {
  std::vector<Candidate> found;
  const char* clientExtensions = eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS);
  if (!hasExtension(clientExtensions, "EGL_EXT_device_enumeration") ||
      !hasExtension(clientExtensions, "EGL_EXT_platform_device"))
    return found;
  EGLint count = 0;
  if (!eglQueryDevicesEXT(0, nullptr, &count) || count <= 0) return found;
  std::vector<EGLDeviceEXT> devices(static_cast<std::size_t>(count));
  eglQueryDevicesEXT(count, devices.data(), &count);
  for (EGLint i = 0; i < count; ++i) {
    const char* ext = eglQueryDeviceStringEXT(devices[i], EGL_EXTENSIONS);
    // NVIDIA devices expose CUDA interop; Mesa marks its software device explicitly.
    DeviceKind kind = hasExtension(ext, "EGL_NV_device_cuda")       ? DeviceKind::Nvidia
                      : hasExtension(ext, "EGL_MESA_device_software") ? DeviceKind::Software
                                                                      : DeviceKind::Hardware;
    found.push_back({devices[i], kind});
  }
  return found;
}

/// The EGL displays in use and their users. eglGetPlatformDisplay gives every GpuContext on one
/// device the same display, and eglTerminate ends it for all of them: a context that is current
/// on no thread at that moment dies with it (a server that hands its context between threads,
/// or a context made and dropped beside it, as gpuAvailable()'s probe does). So a display is
/// initialised by its first user and terminated by its last. Process-wide, as EGL's displays are.
struct DisplayUsers {
  std::mutex mutex;
  std::map<EGLDisplay, int> users;
};

DisplayUsers& displayUsers() {
  static DisplayUsers displays;
  return displays;
}

bool retainDisplay(EGLDisplay display) {
  DisplayUsers& displays = displayUsers();
  std::lock_guard lock(displays.mutex);
  int& users = displays.users[display];
  EGLint major = 0, minor = 0;
  if (users == 0 && !eglInitialize(display, &major, &minor)) {
    displays.users.erase(display);
    return false;
  }
  ++users;
  return true;
}

void releaseDisplay(EGLDisplay display) {
  DisplayUsers& displays = displayUsers();
  std::lock_guard lock(displays.mutex);
  auto it = displays.users.find(display);
  if (it == displays.users.end() || --it->second > 0) return;
  displays.users.erase(it);
  eglTerminate(display);
}

void APIENTRY logGlDebugMessage(GLenum, GLenum type, GLuint, GLenum severity, GLsizei, const GLchar* message, const void*) {
  if (severity == GL_DEBUG_SEVERITY_NOTIFICATION) return;
  if (type == GL_DEBUG_TYPE_ERROR) spdlog::error("GL: {}", message);
  else spdlog::warn("GL: {}", message);
}

} // namespace

struct GpuContext::Impl {
  EGLDisplay display = EGL_NO_DISPLAY;
  EGLContext context = EGL_NO_CONTEXT;
  GpuDeviceInfo info;

  ~Impl() {
    if (display == EGL_NO_DISPLAY) return;
    eglMakeCurrent(display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT);
    if (context != EGL_NO_CONTEXT) eglDestroyContext(display, context);
    releaseDisplay(display);
  }

  bool tryDisplay(EGLDisplay candidate, const GpuContextOptions& options, std::string& failures) {
    if (candidate == EGL_NO_DISPLAY || !retainDisplay(candidate)) {
      failures += " eglInitialize: " + eglErrorName(eglGetError()) + ";";
      return false;
    }
    if (!hasExtension(eglQueryString(candidate, EGL_EXTENSIONS), "EGL_KHR_surfaceless_context") ||
        !eglBindAPI(EGL_OPENGL_API)) {
      failures += " no surfaceless desktop GL;";
      releaseDisplay(candidate);
      return false;
    }
    const EGLint configAttributes[] = {EGL_RENDERABLE_TYPE, EGL_OPENGL_BIT, EGL_NONE};
    EGLConfig config = nullptr;
    EGLint configs = 0;
    eglChooseConfig(candidate, configAttributes, &config, 1, &configs);
    const EGLint contextAttributes[] = {EGL_CONTEXT_MAJOR_VERSION, 4,
                                        EGL_CONTEXT_MINOR_VERSION, 5,
                                        EGL_CONTEXT_OPENGL_PROFILE_MASK, EGL_CONTEXT_OPENGL_CORE_PROFILE_BIT,
                                        EGL_CONTEXT_OPENGL_DEBUG, options.debugOutput ? EGL_TRUE : EGL_FALSE,
                                        EGL_NONE};
    // EGL_KHR_no_config_context lets a surfaceless context exist without a config.
    EGLContext created = eglCreateContext(candidate, configs > 0 ? config : EGL_NO_CONFIG_KHR, EGL_NO_CONTEXT, contextAttributes);
    if (created == EGL_NO_CONTEXT || !eglMakeCurrent(candidate, EGL_NO_SURFACE, EGL_NO_SURFACE, created)) {
      failures += " GL 4.5 core context: " + eglErrorName(eglGetError()) + ";";
      if (created != EGL_NO_CONTEXT) eglDestroyContext(candidate, created);
      releaseDisplay(candidate);
      return false;
    }
    display = candidate;
    context = created;
    return true;
  }
};

GpuContext::GpuContext(const GpuContextOptions& options) : impl_(std::make_unique<Impl>()) {
  std::string failures;
  auto devices = enumerateDevices();
  auto rank = [&](DeviceKind k) {
    switch (options.preference) {
    case GpuPreference::Software: return k == DeviceKind::Software ? 0 : -1;
    case GpuPreference::Hardware: return k == DeviceKind::Nvidia ? 0 : k == DeviceKind::Hardware ? 1 : -1;
    case GpuPreference::Any: break;
    }
    return k == DeviceKind::Nvidia ? 0 : k == DeviceKind::Hardware ? 1 : 2;
  };
  std::stable_sort(devices.begin(), devices.end(), [&](const Candidate& a, const Candidate& b) { return rank(a.kind) < rank(b.kind); });
  for (const auto& candidate : devices) {
    if (rank(candidate.kind) < 0) continue;
    if (impl_->tryDisplay(eglGetPlatformDisplayEXT(EGL_PLATFORM_DEVICE_EXT, candidate.device, nullptr), options, failures)) {
      impl_->info.eglPlatform = "device";
      break;
    }
  }
  if (impl_->context == EGL_NO_CONTEXT && options.preference != GpuPreference::Hardware &&
      hasExtension(eglQueryString(EGL_NO_DISPLAY, EGL_EXTENSIONS), "EGL_MESA_platform_surfaceless")) {
    if (impl_->tryDisplay(eglGetPlatformDisplayEXT(EGL_PLATFORM_SURFACELESS_MESA, EGL_DEFAULT_DISPLAY, nullptr), options, failures))
      impl_->info.eglPlatform = "surfaceless";
  }
  if (impl_->context == EGL_NO_CONTEXT)
    throw Error("no headless OpenGL 4.5 core context (" + std::to_string(devices.size()) + " EGL devices tried;" + failures + ")");

  auto glString = [](GLenum name) {
    const auto* s = reinterpret_cast<const char*>(glGetString(name));
    return std::string(s ? s : "");
  };
  impl_->info.vendor = glString(GL_VENDOR);
  impl_->info.renderer = glString(GL_RENDERER);
  impl_->info.version = glString(GL_VERSION);
  impl_->info.software = impl_->info.renderer.find("llvmpipe") != std::string::npos ||
                         impl_->info.renderer.find("softpipe") != std::string::npos;
  if (options.debugOutput && epoxy_has_gl_extension("GL_KHR_debug")) {
    glEnable(GL_DEBUG_OUTPUT_SYNCHRONOUS);
    glDebugMessageCallback(logGlDebugMessage, nullptr);
  }
}

GpuContext::~GpuContext() = default;

const GpuDeviceInfo& GpuContext::info() const { return impl_->info; }

void GpuContext::makeCurrent() {
  if (!eglMakeCurrent(impl_->display, EGL_NO_SURFACE, EGL_NO_SURFACE, impl_->context))
    throw Error("eglMakeCurrent failed: " + eglErrorName(eglGetError()));
}

void GpuContext::releaseCurrent() { eglMakeCurrent(impl_->display, EGL_NO_SURFACE, EGL_NO_SURFACE, EGL_NO_CONTEXT); }

void GpuContext::finish() { gl::waitForDevice(); }

std::int64_t GpuContext::freeDeviceMemory() const {
  if (epoxy_has_gl_extension("GL_NVX_gpu_memory_info")) {
    GLint kib = 0;
    glGetIntegerv(GL_GPU_MEMORY_INFO_CURRENT_AVAILABLE_VIDMEM_NVX, &kib);
    return static_cast<std::int64_t>(kib) * 1024;
  }
  if (epoxy_has_gl_extension("GL_ATI_meminfo")) {
    GLint kib[4] = {};
    glGetIntegerv(GL_TEXTURE_FREE_MEMORY_ATI, kib);
    return static_cast<std::int64_t>(kib[0]) * 1024;
  }
  return -1;
}

namespace {

/// The probe behind gpuAvailable(): computed once, since creating a context is expensive.
struct GpuProbe {
  bool available = false;
  std::string reason;
};

const GpuProbe& gpuProbe() {
  static const GpuProbe probe = [] {
    GpuProbe result;
    try {
      GpuContext context;
      result.available = true;
    } catch (const Error& e) {
      result.reason = e.what();
    }
    return result;
  }();
  return probe;
}

} // namespace

bool gpuAvailable() { return gpuProbe().available; }

std::string gpuUnavailableReason() { return gpuProbe().reason; }

} // namespace apbr::renderer
