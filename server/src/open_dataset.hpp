#pragma once
// An open dataset: the store, its host brick cache, its meshes and the histograms computed from
// it, shared by every session viewing the store and by the jobs in flight.
#include "apbr/renderer/brick_cache.hpp"
#include "apbr/renderer/histogram.hpp"
#include "apbr/renderer/mesh.hpp"
#include "apbr/renderer/zarr_store.hpp"

#include <compare>
#include <cstdint>
#include <filesystem>
#include <functional>
#include <list>
#include <map>
#include <mutex>
#include <utility>
#include <vector>

namespace apbr::server {

/// The histograms already computed from one open dataset, by field, step and bins: an LRU of
/// at most kMaxEntries (each at most kMaxHistogramBins counts, 32 KiB), so at most 8 MiB.
/// Thread-safe; a histogram is computed outside the lock, so a slow one blocks no reader.
class HistogramCache {
public:
  static constexpr std::size_t kMaxEntries = 256;
  struct Key {
    std::size_t field = 0;
    std::int64_t step = 0;
    int bins = 0;
    auto operator<=>(const Key&) const = default;
  };
  /// The cached histogram, or `compute()`'s (kept); `cached` says which.
  renderer::FieldHistogram get(const Key& key, const std::function<renderer::FieldHistogram()>& compute, bool& cached);

private:
  std::mutex mutex_;
  std::list<std::pair<Key, renderer::FieldHistogram>> entries_; // most recently used first
  std::map<Key, decltype(entries_)::iterator> index_;
};

/// An opened dataset, shared by the sessions that view it and the jobs in flight (a job keeps
/// it alive if its session opens another).
struct OpenDataset {
  OpenDataset(const std::filesystem::path& path, std::int64_t cacheBytes);
  renderer::ZarrStore store;
  renderer::BrickCache cache;
  std::vector<renderer::TriangleMesh> meshes;
  HistogramCache histograms;
};

} // namespace apbr::server
