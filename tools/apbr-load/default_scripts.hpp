#pragma once
// The session mix apbr-load runs without --script: config/scripts/load-*.json, built in so that
// the tool needs no source tree.
#include <string>
#include <utility>
#include <vector>

namespace apbr::load {

/// {name, JSON text}, in name order.
const std::vector<std::pair<std::string, std::string>>& defaultScripts();

} // namespace apbr::load
