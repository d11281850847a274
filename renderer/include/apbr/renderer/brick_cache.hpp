#pragma once
// Host-RAM LRU cache of decoded bricks with a byte limit, shared by every reader of a source.
#include "apbr/renderer/brick.hpp"

#include <cstdint>
#include <memory>
#include <vector>

namespace apbr::renderer {

struct BrickKey {
  std::size_t field = 0;
  std::int64_t step = 0;
  Index3 brick{0, 0, 0};
  int level = 0; // of detail (BrickSource::levelCount); a level view of the cache sets it
  bool operator==(const BrickKey&) const = default;
};

struct BrickCacheStats {
  std::int64_t hits = 0;
  std::int64_t misses = 0;    // gets that found no resident brick, waits on another get's read included
  std::int64_t evictions = 0;
  std::int64_t bytes = 0;     // held now
  std::int64_t byteLimit = 0;
};

class LevelSource;

/// Thread-safe. get() returns a brick that stays valid while the caller holds the pointer, even
/// if the cache evicts it meanwhile. Bricks in use may push the held bytes past the limit for as
/// long as they are held; the cache itself never keeps more than `byteLimit` bytes of unused
/// bricks. Concurrent misses on the same key read the brick once.
///
/// Levels of detail: get() reads the key's level (BrickSource::readLevelBrick). level(l) is the
/// same cache seen as level l alone: its source() is level l as a dataset of its own
/// (LevelSource), its get() reads level l whatever the key's level says, and it shares this
/// cache's bricks, byte limit and statistics, so one limit holds across all levels. A renderer
/// given level(l) draws level l without knowing of levels.
class BrickCache {
public:
  BrickCache(const BrickSource& source, std::int64_t byteLimit);
  ~BrickCache();
  BrickCache(const BrickCache&) = delete;
  BrickCache& operator=(const BrickCache&) = delete;

  std::shared_ptr<const BrickData> get(const BrickKey& key);
  /// The resident brick (a hit, as get() counts it) or else one read from the source for the
  /// caller alone: not kept, so a pass over data no frame draws (a histogram of level 0 of a
  /// multiscale store) leaves the cache to the bricks the renders use.
  std::shared_ptr<const BrickData> getUncached(const BrickKey& key);
  /// Whether every key's brick is resident now (a view asks for its own level), without reading,
  /// counting or touching the recency: what a frame may draw without waiting on the disk.
  bool holdsAll(const std::vector<BrickKey>& keys) const;
  BrickCacheStats stats() const;
  const BrickSource& source() const;

  /// The source's levels (level views exist for 0 .. levelCount() - 1).
  int levelCount() const;
  /// Which level this view presents (0 for the cache itself).
  int presentedLevel() const { return level_; }
  /// The view of level `level` (0: the whole cache itself), valid while the whole cache lives.
  /// Throws RequestError for a level the source lacks.
  BrickCache& level(int level);

private:
  struct Impl;
  BrickCache(std::shared_ptr<Impl> impl, int level, const BrickSource& source);
  std::shared_ptr<Impl> impl_;
  int level_ = 0;
  const BrickSource* source_ = nullptr;         // the source, or this view's level of it
  std::vector<std::unique_ptr<LevelSource>> levelSources_; // the whole cache's: levels 1..
  std::vector<std::unique_ptr<BrickCache>> levels_;        // the whole cache's: views of levels 1..
  BrickCache* whole_ = this;                    // the cache a view belongs to
};

} // namespace apbr::renderer
