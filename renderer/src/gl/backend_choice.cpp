#include "apbr/renderer/backend_choice.hpp"

#include "apbr/renderer/errors.hpp"

namespace apbr::renderer {

std::string_view backendChoiceName(BackendChoice choice) {
  switch (choice) {
  case BackendChoice::Auto:
    return "auto";
  case BackendChoice::Gpu:
    return "gpu";
  case BackendChoice::Cpu:
    return "cpu";
  }
  return "auto";
}

std::optional<BackendChoice> parseBackendChoice(std::string_view text) {
  for (BackendChoice c : {BackendChoice::Auto, BackendChoice::Gpu, BackendChoice::Cpu})
    if (text == backendChoiceName(c)) return c;
  return std::nullopt;
}

std::string_view gpuPreferenceName(GpuPreference preference) {
  switch (preference) {
  case GpuPreference::Any:
    return "any";
  case GpuPreference::Hardware:
    return "hardware";
  case GpuPreference::Software:
    return "software";
  }
  return "any";
}

std::optional<GpuPreference> parseGpuPreference(std::string_view text) {
  for (GpuPreference p : {GpuPreference::Any, GpuPreference::Hardware, GpuPreference::Software})
    if (text == gpuPreferenceName(p)) return p;
  return std::nullopt;
}

std::unique_ptr<GpuContext> contextForBackend(BackendChoice choice, GpuPreference preference) {
  if (choice == BackendChoice::Cpu) return nullptr;
  if (choice == BackendChoice::Gpu) return std::make_unique<GpuContext>(GpuContextOptions{preference});
  if (preference == GpuPreference::Software)
    return std::make_unique<GpuContext>(GpuContextOptions{GpuPreference::Software});
  try {
    return std::make_unique<GpuContext>(GpuContextOptions{GpuPreference::Hardware});
  } catch (const Error&) {
    return nullptr; // no hardware GPU: the CPU back end
  }
}

} // namespace apbr::renderer
