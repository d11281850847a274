#include "apbr/renderer/brick_cache.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/level_of_detail.hpp"

#include <algorithm>
#include <future>
#include <list>
#include <mutex>
#include <string>
#include <unordered_map>

namespace apbr::renderer {

namespace {

struct BrickKeyHash {
  std::size_t operator()(const BrickKey& k) const {
    // boost::hash_combine's mixing; keys differ in small integers, which std::hash leaves as is.
    std::size_t h = std::hash<std::size_t>{}(k.field);
    auto mix = [&h](std::int64_t v) { h ^= std::hash<std::int64_t>{}(v) + 0x9e3779b97f4a7c15ULL + (h << 6) + (h >> 2); };
    mix(k.step);
    for (std::int64_t v : k.brick) mix(v);
    mix(k.level);
    return h;
  }
};

using BrickPointer = std::shared_ptr<const BrickData>;

} // namespace

// Bounds: the resident bricks total at most byteLimit bytes (an eviction happens before an insert
// would pass it; a brick larger than the whole limit is handed out but not kept). Evicted bricks
// live on in the callers' shared_ptrs, which is how held bricks can push real memory past the
// limit. The in-flight table holds at most one entry per thread inside get().
namespace {

/// The key's brick from the source: level 0 or the key's level.
std::shared_ptr<const BrickData> readFromSource(const BrickSource& source, const BrickKey& key) {
  return std::make_shared<const BrickData>(key.level == 0 ? source.readBrick(key.field, key.step, key.brick)
                                                          : source.readLevelBrick(key.field, key.step, key.level, key.brick));
}

} // namespace

struct BrickCache::Impl {
  struct Resident {
    BrickPointer brick;
    std::list<BrickKey>::iterator recency;
  };

  Impl(const BrickSource& s, std::int64_t limit) : source(s), byteLimit(limit) {}

  void insert(const BrickKey& key, const BrickPointer& brick) {
    const auto bytes = static_cast<std::int64_t>(brick->byteSize());
    if (bytes > byteLimit) return;
    while (heldBytes + bytes > byteLimit) {
      const BrickKey& oldest = recency.back();
      auto it = resident.find(oldest);
      heldBytes -= static_cast<std::int64_t>(it->second.brick->byteSize());
      resident.erase(it);
      recency.pop_back();
      ++evictions;
    }
    recency.push_front(key);
    try {
      resident.emplace(key, Resident{brick, recency.begin()});
    } catch (...) {
      recency.pop_front();
      throw;
    }
    heldBytes += bytes;
  }

  const BrickSource& source;
  const std::int64_t byteLimit;
  mutable std::mutex mutex;
  std::unordered_map<BrickKey, Resident, BrickKeyHash> resident;
  std::list<BrickKey> recency; // most recently used first
  std::unordered_map<BrickKey, std::shared_future<BrickPointer>, BrickKeyHash> inFlight;
  std::int64_t heldBytes = 0;
  std::int64_t hits = 0;
  std::int64_t misses = 0;
  std::int64_t evictions = 0;
};

BrickCache::BrickCache(const BrickSource& source, std::int64_t byteLimit)
    : impl_(std::make_shared<Impl>(source, byteLimit)), source_(&source) {
  if (byteLimit < 0) throw RequestError("brick cache byte limit must not be negative");
  for (int l = 1; l < source.levelCount(); ++l) {
    levelSources_.push_back(std::make_unique<LevelSource>(source, l));
    levels_.push_back(std::unique_ptr<BrickCache>(new BrickCache(impl_, l, *levelSources_.back())));
    levels_.back()->whole_ = this;
  }
}

BrickCache::BrickCache(std::shared_ptr<Impl> impl, int level, const BrickSource& source)
    : impl_(std::move(impl)), level_(level), source_(&source) {}

BrickCache::~BrickCache() = default;

int BrickCache::levelCount() const { return impl_->source.levelCount(); }

BrickCache& BrickCache::level(int level) {
  BrickCache& whole = *whole_;
  if (level == 0) return whole;
  if (level < 0 || level > static_cast<int>(whole.levels_.size()))
    throw RequestError("level " + std::to_string(level) + " asked of dataset '" + impl_->source.info().name +
                       "', which has " + std::to_string(levelCount()) + " levels of detail");
  return *whole.levels_[static_cast<std::size_t>(level - 1)];
}

std::shared_ptr<const BrickData> BrickCache::get(const BrickKey& asked) {
  BrickKey key = asked;
  if (level_ > 0) key.level = level_;
  Impl& s = *impl_;
  std::unique_lock lock(s.mutex);
  if (auto it = s.resident.find(key); it != s.resident.end()) {
    ++s.hits;
    s.recency.splice(s.recency.begin(), s.recency, it->second.recency);
    return it->second.brick;
  }
  ++s.misses; // a get that waits on another's read is a miss too: the brick was not resident
  if (auto it = s.inFlight.find(key); it != s.inFlight.end()) {
    std::shared_future<BrickPointer> pending = it->second;
    lock.unlock();
    return pending.get(); // rethrows the reader's exception, if it failed
  }
  std::promise<BrickPointer> promise;
  s.inFlight.emplace(key, promise.get_future().share());
  lock.unlock();

  BrickPointer brick;
  try {
    brick = readFromSource(s.source, key);
  } catch (...) {
    lock.lock();
    s.inFlight.erase(key); // not cached: the next get tries again
    lock.unlock();
    promise.set_exception(std::current_exception());
    throw;
  }
  lock.lock();
  s.inFlight.erase(key);
  try {
    s.insert(key, brick);
  } catch (const std::bad_alloc&) {
    // Not cached; the brick is still good to hand out, and the waiters must get it.
  }
  lock.unlock();
  promise.set_value(brick);
  return brick;
}

bool BrickCache::holdsAll(const std::vector<BrickKey>& keys) const {
  const Impl& s = *impl_;
  const std::lock_guard lock(s.mutex);
  return std::all_of(keys.begin(), keys.end(), [&](BrickKey key) {
    if (level_ > 0) key.level = level_;
    return s.resident.contains(key);
  });
}

std::shared_ptr<const BrickData> BrickCache::getUncached(const BrickKey& asked) {
  BrickKey key = asked;
  if (level_ > 0) key.level = level_;
  Impl& s = *impl_;
  {
    const std::lock_guard lock(s.mutex);
    if (auto it = s.resident.find(key); it != s.resident.end()) {
      ++s.hits;
      return it->second.brick;
    }
  }
  return readFromSource(s.source, key);
}

BrickCacheStats BrickCache::stats() const {
  const Impl& s = *impl_;
  const std::lock_guard lock(s.mutex);
  return {s.hits, s.misses, s.evictions, s.heldBytes, s.byteLimit};
}

const BrickSource& BrickCache::source() const { return *source_; }

} // namespace apbr::renderer
