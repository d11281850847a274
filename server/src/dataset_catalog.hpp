#pragma once
// The datasets a server offers (the stores under its data roots, scanned again when asked after
// dataset_rescan_s) and the datasets open now (one per store, shared by its sessions).
#include "apbr/protocol/messages.hpp"
#include "open_dataset.hpp"

#include <chrono>
#include <cstdint>
#include <filesystem>
#include <map>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <vector>

namespace apbr::server {

/// The stores under the data roots, named by folder (without ".zarr"). A store is served only
/// where its canonical path lies under a root (README "Security"). Thread-safe.
class DatasetCatalog {
public:
  /// Scans at once; `rescanSeconds` 0: never again.
  DatasetCatalog(std::vector<std::filesystem::path> roots, double rescanSeconds);

  /// The datasets served now, after a rescan when the last is older than rescanSeconds.
  protocol::DatasetList datasets();
  /// The resolved store of `name`; nothing if none is served. A name not in the last scan
  /// triggers a rescan when one is due: a store just written can be opened at once.
  std::optional<std::filesystem::path> datasetPath(const std::string& name);

private:
  /// The datasets and their resolved stores, from one scan of the data roots.
  struct Scan {
    protocol::DatasetList list;
    std::map<std::string, std::filesystem::path> paths;
  };
  void rescanIfDue();
  /// `previous` is the last scan, so that only what changed is logged at info level.
  Scan scan(const Scan& previous, bool first) const;
  /// Adds the stores of one root; false once kMaxDatasets are listed.
  bool scanRoot(const std::filesystem::path& root, const std::vector<std::filesystem::path>& canonicalRoots,
                const Scan& previous, bool first, Scan& result) const;

  const std::vector<std::filesystem::path> roots_;
  const double rescanSeconds_;
  std::mutex mutex_; // guards scan_ and lastScan_; held during a rescan
  Scan scan_;
  std::chrono::steady_clock::time_point lastScan_;
};

/// The datasets open now, by store: sessions viewing the same store share one OpenDataset (its
/// metadata, meshes, host brick cache of `brickCacheBytes`). Thread-safe.
class OpenDatasets {
public:
  explicit OpenDatasets(std::int64_t brickCacheBytes) : brickCacheBytes_(brickCacheBytes) {}

  /// The open dataset at `path`. The store's metadata is read again each time, so a store that
  /// went away is a DataError and one replaced on disk (another identity) is opened afresh;
  /// sessions holding the old one keep it until they let go.
  std::shared_ptr<OpenDataset> open(const std::filesystem::path& path);

  struct Use {
    std::int64_t datasets = 0;
    std::int64_t cacheBytes = 0; // host RAM of their brick caches
  };
  Use use();

private:
  /// A live open dataset of `path` with this identity, if any; prunes the ones no session holds.
  std::shared_ptr<OpenDataset> find(const std::filesystem::path& path, std::uint64_t identity);

  struct Entry {
    std::filesystem::path path;
    std::uint64_t identity = 0;
    std::weak_ptr<OpenDataset> dataset;
  };
  const std::int64_t brickCacheBytes_;
  std::mutex mutex_;
  // Bound: one per (store, identity) some session holds (at most max_sessions); pruned at each open.
  std::vector<Entry> entries_;
};

} // namespace apbr::server
