#pragma once
// Which back end serves a renderer user (the server, `apbr render`): the one rule, so every entry
// point picks the same. `auto` takes the GL back end on a hardware GPU and the CPU back end
// otherwise: on a machine without one, the CPU back end is many times faster than GL on Mesa's
// software rasteriser (llvmpipe), which serves only when asked for by name (the GL tests, CI).
#include "apbr/renderer/gpu_context.hpp"

#include <cstdint>
#include <memory>
#include <optional>
#include <string_view>

namespace apbr::renderer {

enum class BackendChoice : std::uint8_t { Auto, Gpu, Cpu };

std::string_view backendChoiceName(BackendChoice choice); // "auto", "gpu", "cpu"
/// "auto", "gpu", "cpu"; nullopt for anything else.
std::optional<BackendChoice> parseBackendChoice(std::string_view text);
std::string_view gpuPreferenceName(GpuPreference preference); // "any", "hardware", "software"
/// "any", "hardware", "software"; nullopt for anything else.
std::optional<GpuPreference> parseGpuPreference(std::string_view text);

/// The GL context the choice resolves to, or null for the CPU back end:
/// - Cpu: null.
/// - Gpu: a context of `preference` (Any may land on llvmpipe); throws Error when there is none.
/// - Auto: with preference Software, a llvmpipe context (asked for); else a hardware context
///   when there is one, null (the CPU back end) otherwise.
std::unique_ptr<GpuContext> contextForBackend(BackendChoice choice, GpuPreference preference);

} // namespace apbr::renderer
