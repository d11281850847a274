#pragma once
// Transfer-function presets: the JSON files of config/tf/, built into the library so every
// program has them without knowing where the source tree is.
#include <optional>
#include <string>
#include <vector>

namespace apbr::renderer {

std::vector<std::string> transferFunctionPresetNames();
/// The preset's JSON text (the transferFunctionFromJson form), or nothing if there is no such preset.
std::optional<std::string> transferFunctionPresetJson(const std::string& name);

} // namespace apbr::renderer
