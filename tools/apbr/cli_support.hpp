#pragma once
// Pieces the apbr subcommands share: option parsing, TF/camera loading, progress output.
#include "apbr/renderer/camera.hpp"
#include "apbr/renderer/dataset.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <CLI/CLI.hpp>

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace apbr::cli {

/// A subcommand: registers its options on `app` and returns the action to run if it was chosen.
using Command = std::function<std::function<void()>(CLI::App& app)>;

Command synthCommand();
Command convertCommand();
Command infoCommand();
Command renderCommand();
Command compareCommand();

/// "256,64,64" -> {256, 64, 64}; throws RequestError naming the option.
renderer::Index3 parseDims(const std::string& text, const std::string& option);
/// "1.5,2,-3" -> {1.5, 2, -3}; throws RequestError naming the option on anything not a number
/// (std::stod's partial parses such as "2abc" included).
std::vector<double> parseNumbers(const std::string& text, const std::string& option);
/// "512x384" -> {512, 384}.
std::pair<int, int> parseSize(const std::string& text, const std::string& option);

/// `spec` is a JSON file or the name of a built-in preset (config/tf/NAME.json).
renderer::TransferFunction loadTransferFunction(const std::string& spec, const renderer::FieldInfo& field,
                                                double defaultDtRef);
/// The TFs for every field in field order: one --tf per field, or defaults.
std::vector<renderer::TransferFunction> transferFunctionsFor(const renderer::DatasetInfo& info,
                                                             const std::vector<std::string>& specs);
renderer::Camera loadCamera(const std::string& path);
renderer::Camera defaultCamera(const renderer::DatasetInfo& info, double aspect);

/// A progress bar on stderr when it is a terminal; silent otherwise.
class Progress {
public:
  explicit Progress(std::string label);
  ~Progress();
  void update(std::int64_t done, std::int64_t total);

private:
  std::string label_;
  bool terminal_ = false;
  int lastPercent_ = -1;
};

} // namespace apbr::cli
