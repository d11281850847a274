#include "open_dataset.hpp"

namespace apbr::server {

OpenDataset::OpenDataset(const std::filesystem::path& path, std::int64_t cacheBytes)
    : store(path), cache(store, cacheBytes) {
  for (std::size_t m = 0; m < store.info().meshes.size(); ++m) meshes.push_back(store.readMesh(m));
}

renderer::FieldHistogram HistogramCache::get(const Key& key, const std::function<renderer::FieldHistogram()>& compute,
                                             bool& cached) {
  {
    std::lock_guard lock(mutex_);
    if (const auto it = index_.find(key); it != index_.end()) {
      entries_.splice(entries_.begin(), entries_, it->second);
      cached = true;
      return it->second->second;
    }
  }
  auto computed = compute();
  cached = false;
  std::lock_guard lock(mutex_);
  if (!index_.count(key)) {
    entries_.emplace_front(key, computed);
    index_[key] = entries_.begin();
    if (entries_.size() > kMaxEntries) {
      index_.erase(entries_.back().first);
      entries_.pop_back();
    }
  }
  return computed;
}

} // namespace apbr::server
