#pragma once
// Host-RAM LRU cache of decoded bricks with a byte limit, shared by every reader of a source.
#include "apbr/renderer/brick.hpp"

#include <cstdint>
#include <memory>

namespace apbr::renderer {

struct BrickKey {
  std::size_t field = 0;
  std::int64_t step = 0;
  Index3 brick{0, 0, 0};
  bool operator==(const BrickKey&) const = default;
};

struct BrickCacheStats {
  std::int64_t hits = 0;
  std::int64_t misses = 0;    // gets that found no resident brick, waits on another get's read included
  std::int64_t evictions = 0;
  std::int64_t bytes = 0;     // held now
  std::int64_t byteLimit = 0;
};

/// Thread-safe. get() returns a brick that stays valid while the caller holds the pointer, even
/// if the cache evicts it meanwhile. Bricks in use may push the held bytes past the limit for as
/// long as they are held; the cache itself never keeps more than `byteLimit` bytes of unused
/// bricks. Concurrent misses on the same key read the brick once.
class BrickCache {
public:
  BrickCache(const BrickSource& source, std::int64_t byteLimit);
  ~BrickCache();
  std::shared_ptr<const BrickData> get(const BrickKey& key);
  BrickCacheStats stats() const;
  const BrickSource& source() const;

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

} // namespace apbr::renderer
