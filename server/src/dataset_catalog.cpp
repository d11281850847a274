#include "dataset_catalog.hpp"

#include "apbr/bridge/translate.hpp"
#include "apbr/renderer/particle_cache.hpp"
#include "paths.hpp"

#include <algorithm>
#include <spdlog/spdlog.h>
#include <utility>

namespace apbr::server {

DatasetCatalog::DatasetCatalog(std::vector<std::filesystem::path> roots, double rescanSeconds)
    : roots_(std::move(roots)), rescanSeconds_(rescanSeconds) {
  std::lock_guard lock(mutex_);
  scan_ = scan({}, true);
  lastScan_ = std::chrono::steady_clock::now();
}

protocol::DatasetList DatasetCatalog::datasets() {
  std::lock_guard lock(mutex_);
  rescanIfDue();
  return scan_.list;
}

std::optional<std::filesystem::path> DatasetCatalog::datasetPath(const std::string& name) {
  std::lock_guard lock(mutex_);
  if (!scan_.paths.count(name)) rescanIfDue();
  const auto it = scan_.paths.find(name);
  if (it == scan_.paths.end()) return std::nullopt;
  return it->second;
}

void DatasetCatalog::rescanIfDue() {
  if (rescanSeconds_ <= 0.0) return;
  const auto now = std::chrono::steady_clock::now();
  if (now - lastScan_ < std::chrono::duration<double>(rescanSeconds_)) return;
  scan_ = scan(scan_, false);
  lastScan_ = now;
}

DatasetCatalog::Scan DatasetCatalog::scan(const Scan& previous, bool first) const {
  Scan result;
  std::vector<std::filesystem::path> canonicalRoots;
  for (const auto& root : roots_) {
    std::error_code ec;
    auto canonical = std::filesystem::canonical(root, ec);
    if (!ec) canonicalRoots.push_back(std::move(canonical));
  }
  for (const auto& root : roots_)
    if (!scanRoot(root, canonicalRoots, previous, first, result)) return result;
  for (const auto& [name, path] : previous.paths)
    if (!result.paths.count(name))
      spdlog::info("dataset '{}' is no longer in the data roots ({})", name, path.string());
  return result;
}

bool DatasetCatalog::scanRoot(const std::filesystem::path& root,
                              const std::vector<std::filesystem::path>& canonicalRoots, const Scan& previous,
                              bool first, Scan& result) const {
  // A store is served only where it really lies under a root: a symlink in a root that leads
  // elsewhere on disk is not followed (README "Security": nothing else readable through the
  // service). A link to a store in another root is fine.
  const auto level = first ? spdlog::level::info : spdlog::level::debug; // problems: once, at start
  const auto warning = first ? spdlog::level::warn : spdlog::level::debug;
  std::error_code ec;
  std::filesystem::directory_iterator it(root, ec), end;
  if (ec) {
    if (first) spdlog::warn("data root '{}': {}", root.string(), ec.message());
    return true;
  }
  for (; it != end; it.increment(ec)) {
    if (ec) break;
    const auto& path = it->path();
    const auto folder = path.filename().string();
    // A store being written lives under NAME.partial-XXXX until it is committed.
    if (!it->is_directory(ec) || folder.find(".partial-") != std::string::npos) continue;
    std::string name = folder;
    if (name.size() > 5 && name.ends_with(".zarr")) name.resize(name.size() - 5);
    const auto real = std::filesystem::canonical(path, ec);
    if (ec ||
        std::none_of(canonicalRoots.begin(), canonicalRoots.end(), [&](const auto& r) { return isUnder(real, r); })) {
      spdlog::log(warning, "{} leads outside the data roots{}: not served", path.string(),
                  ec ? "" : " (" + real.string() + ")");
      ec.clear();
      continue;
    }
    if (result.paths.count(name)) {
      spdlog::log(level, "dataset '{}' at {} hides nothing: an earlier root has it", name, path.string());
      continue;
    }
    if (result.list.list.size() >= static_cast<std::size_t>(protocol::kMaxDatasets)) {
      spdlog::log(warning, "more than {} datasets: the rest are not served", protocol::kMaxDatasets);
      return false;
    }
    try {
      // The resolved path: a link changed after the scan cannot lead a session elsewhere.
      const renderer::ZarrStore store(real);
      result.list.list.push_back(bridge::describe(name, store.info(), store.levelCount()));
      result.paths[name] = real;
      if (first || !previous.paths.count(name)) spdlog::info("dataset '{}': {}", name, path.string());
    } catch (const std::exception& e) {
      spdlog::debug("{} is not a dataset store: {}", path.string(), e.what());
    }
  }
  return true;
}

std::shared_ptr<OpenDataset> OpenDatasets::open(const std::filesystem::path& path) {
  const auto identity = renderer::particleDatasetIdentity(renderer::ZarrStore(path), path.string());
  if (auto live = find(path, identity)) return live;
  // Read outside the lock: the meshes may take a while, and other opens need not wait.
  auto dataset = std::make_shared<OpenDataset>(path, brickCacheBytes_);
  if (auto live = find(path, identity)) return live; // another session opened it meanwhile
  std::lock_guard lock(mutex_);
  entries_.push_back({path, identity, dataset});
  return dataset;
}

OpenDatasets::Use OpenDatasets::use() {
  std::lock_guard lock(mutex_);
  Use total;
  for (const auto& entry : entries_)
    if (const auto live = entry.dataset.lock()) {
      ++total.datasets;
      total.cacheBytes += live->cache.stats().bytes;
    }
  return total;
}

std::shared_ptr<OpenDataset> OpenDatasets::find(const std::filesystem::path& path, std::uint64_t identity) {
  std::lock_guard lock(mutex_);
  std::erase_if(entries_, [](const Entry& entry) { return entry.dataset.expired(); });
  for (const auto& entry : entries_)
    if (entry.path == path && entry.identity == identity)
      if (auto live = entry.dataset.lock()) return live;
  return nullptr;
}

} // namespace apbr::server
