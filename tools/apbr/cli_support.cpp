#include "cli_support.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/presets.hpp"

#include <nlohmann/json.hpp>

#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <unistd.h>

namespace apbr::cli {

using renderer::RequestError;

namespace {

std::vector<std::string> split(const std::string& text, char separator) {
  std::vector<std::string> parts;
  std::stringstream stream(text);
  std::string part;
  while (std::getline(stream, part, separator)) parts.push_back(part);
  return parts;
}

std::int64_t parsePositive(const std::string& text, const std::string& option) {
  std::size_t used = 0;
  long long value = 0;
  try {
    value = std::stoll(text, &used);
  } catch (const std::exception&) {
    used = 0;
  }
  if (used != text.size() || value < 1) throw RequestError(option + ": '" + text + "' is not a positive integer");
  return value;
}

nlohmann::json readJsonFile(const std::string& path, const std::string& what) {
  std::ifstream in(path);
  if (!in) throw RequestError("cannot open " + what + " file '" + path + "'");
  try {
    return nlohmann::json::parse(in);
  } catch (const nlohmann::json::exception& e) {
    throw RequestError(what + " file '" + path + "' is not valid JSON: " + e.what());
  }
}

} // namespace

renderer::Index3 parseDims(const std::string& text, const std::string& option) {
  const auto parts = split(text, ',');
  if (parts.size() != 3) throw RequestError(option + ": expected X,Y,Z, got '" + text + "'");
  return {parsePositive(parts[0], option), parsePositive(parts[1], option), parsePositive(parts[2], option)};
}

std::vector<double> parseNumbers(const std::string& text, const std::string& option) {
  std::vector<double> values;
  for (const auto& part : split(text, ',')) {
    std::size_t used = 0;
    double v = 0.0;
    try {
      v = std::stod(part, &used);
    } catch (const std::exception&) {
      used = 0;
    }
    if (used == 0 || used != part.size() || !std::isfinite(v))
      throw RequestError(option + ": '" + part + "' is not a finite number");
    values.push_back(v);
  }
  return values;
}

std::pair<int, int> parseSize(const std::string& text, const std::string& option) {
  const auto parts = split(text, 'x');
  if (parts.size() != 2) throw RequestError(option + ": expected WxH, got '" + text + "'");
  const auto w = parsePositive(parts[0], option), h = parsePositive(parts[1], option);
  // 16384 is the largest texture edge GL 4.5 guarantees; the CPU reference keeps the same bound.
  if (w > 16384 || h > 16384) throw RequestError(option + ": at most 16384x16384");
  return {static_cast<int>(w), static_cast<int>(h)};
}

renderer::TransferFunction loadTransferFunction(const std::string& spec, const renderer::FieldInfo& field,
                                                double defaultDtRef) {
  nlohmann::json j;
  if (std::filesystem::exists(spec)) {
    j = readJsonFile(spec, "transfer function");
  } else if (auto preset = renderer::transferFunctionPresetJson(spec)) {
    j = nlohmann::json::parse(*preset);
  } else {
    std::string names;
    for (const auto& n : renderer::transferFunctionPresetNames()) names += (names.empty() ? "" : ", ") + n;
    throw RequestError("--tf '" + spec + "' is neither a file nor a preset (presets: " + names + ")");
  }
  try {
    return renderer::transferFunctionFromJson(j, field.valueMin, field.valueMax, defaultDtRef);
  } catch (const RequestError& e) {
    throw RequestError("transfer function '" + spec + "': " + e.what());
  }
}

std::vector<renderer::TransferFunction> transferFunctionsFor(const renderer::DatasetInfo& info,
                                                             const std::vector<std::string>& specs) {
  if (!specs.empty() && specs.size() != info.fields.size())
    throw RequestError("give one --tf per field (" + std::to_string(info.fields.size()) + " fields, " +
                       std::to_string(specs.size()) + " --tf)");
  const double dtRef = info.grid.smallestWorldSpacing();
  std::vector<renderer::TransferFunction> tfs;
  for (std::size_t f = 0; f < info.fields.size(); ++f) {
    const auto& field = info.fields[f];
    tfs.push_back(specs.empty() ? renderer::defaultTransferFunction(field.valueMin, field.valueMax, dtRef)
                                : loadTransferFunction(specs[f], field, dtRef));
  }
  return tfs;
}

renderer::Camera loadCamera(const std::string& path) {
  try {
    return renderer::cameraFromJson(readJsonFile(path, "camera"));
  } catch (const RequestError& e) {
    throw RequestError("camera '" + path + "': " + e.what());
  }
}

renderer::Camera defaultCamera(const renderer::DatasetInfo& info, double aspect) {
  glm::dvec3 lo, hi;
  info.grid.worldBounds(lo, hi);
  return renderer::frameBox(lo, hi, aspect);
}

Progress::Progress(std::string label) : label_(std::move(label)), terminal_(isatty(STDERR_FILENO) == 1) {}

Progress::~Progress() {
  if (terminal_ && lastPercent_ >= 0) std::fputc('\n', stderr);
}

void Progress::update(std::int64_t done, std::int64_t total) {
  if (!terminal_ || total <= 0) return;
  const int percent = static_cast<int>(100 * done / total);
  if (percent == lastPercent_) return;
  lastPercent_ = percent;
  constexpr int kWidth = 40;
  const int filled = percent * kWidth / 100;
  std::fprintf(stderr, "\r%s [%s%s] %3d%%", label_.c_str(), std::string(filled, '#').c_str(),
               std::string(kWidth - filled, ' ').c_str(), percent);
  std::fflush(stderr);
}

} // namespace apbr::cli
