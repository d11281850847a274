#pragma once
// GLSL sources of renderer/src/gl/shaders/, embedded at build time (renderer/CMakeLists.txt).
#include <string>
#include <string_view>

namespace apbr::renderer::gl {

/// The text of shaders/<name> (e.g. "random.glsl"); throws InvariantError for an unknown name.
std::string_view shaderSource(std::string_view name);

/// "#version 450", the constants of shader_shared.hpp (kShaderConstants) as #defines, `defines`, then the named chunks
/// in order: how programs include shared GLSL.
std::string composeShader(std::initializer_list<std::string_view> names, std::string_view defines = {});

} // namespace apbr::renderer::gl
