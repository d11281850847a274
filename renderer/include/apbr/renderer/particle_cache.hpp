#pragma once
// O-PBR particle sets kept across frames (issue 4, caches): in RAM (LRU under a byte limit) and
// optionally on disk (a directory under a byte limit), so a zoom back to a radius seen before, a
// TF edit of another field or a replayed time step reuses what was generated. One entry is one
// field layer's particles of one ensemble, so a TF change regenerates only that layer's sets.
#include "apbr/renderer/particles.hpp"

#include <cstdint>
#include <functional>
#include <memory>
#include <string>

namespace apbr::renderer {

/// Bump when the generator's output for the same inputs changes (a new RNG order, a new particle
/// layout): disk entries made by another version then stop matching and age out of the LRU.
inline constexpr std::uint32_t kParticleGeneratorVersion = 1;

/// What one cached set depends on. Everything is hashed into the file name and also stored in the
/// file, so a hash collision or a foreign file never serves the wrong particles.
struct ParticleSetKey {
  std::uint64_t dataset = 0; // dataset identity (particleDatasetIdentity)
  std::int64_t step = 0;
  std::uint64_t field = 0;
  std::uint32_t layer = 0; // index among the request's layers: the RNG stream depends on it
  std::uint64_t tf = 0;    // content hash of what the particles depend on (particleLayerHash)
  double radius = 0.0;
  std::uint32_t ensemble = 0; // 0..Lr-1
  std::uint32_t seed = 0;
  std::int64_t maxPerCell = 0;
  std::int64_t maxParticles = 0;
  std::uint32_t generatorVersion = kParticleGeneratorVersion;
  bool operator==(const ParticleSetKey&) const = default;

  std::uint64_t hash() const;
};

/// FNV-1a (64 bit) over bytes, continued from `state`: the cache's key hash and file checksum.
/// Not cryptographic; it detects truncation and bit rot, which is what the disk cache needs.
std::uint64_t fnv1a64(const void* data, std::size_t bytes, std::uint64_t state = 14695981039346656037ull);

/// The identity of a dataset for cache keys: its description (name, grid, fields, steps) and the
/// per-brick value ranges of every field and step, plus `extra` (e.g. a path and a modification
/// time), so an edited dataset with the same name does not reuse old particles.
std::uint64_t particleDatasetIdentity(const BrickSource& source, const std::string& extra = {});

/// The hash of what a layer's particles depend on besides the key's other members: the field,
/// the opacity TF (points and dtRef; colour is applied at projection) and the scalar
/// quantisation of the step.
std::uint64_t particleLayerHash(const FieldLayer& layer, const ScalarQuantisation& quantisation);

struct ParticleCacheSettings {
  std::int64_t memoryBytes = std::int64_t{256} << 20; // RAM LRU limit; 0: nothing kept in RAM
  std::string directory;                              // empty: no disk cache
  std::int64_t diskBytes = std::int64_t{1} << 30;     // disk LRU limit
  void validate() const;                              // throws RequestError naming the bad setting
};

/// The particle-set caches' counters, over the cache's life.
struct ParticleCacheStats {
  std::int64_t memoryHits = 0;   // sets found in RAM
  std::int64_t diskHits = 0;     // sets read back from the disk cache
  std::int64_t misses = 0;       // sets generated
  std::int64_t memoryBytes = 0;  // held in RAM now
  std::int64_t diskBytes = 0;    // held on disk now (0 with the disk cache off)
  std::int64_t evictions = 0;    // RAM + disk entries dropped for the byte limits
  std::int64_t corruptFiles = 0; // disk entries found truncated or corrupt (counted as misses)
};

/// Thread-safe. Sets are shared read-only: one handed out stays valid after its eviction.
/// The RAM part never holds more than memoryBytes (an entry larger than that is returned but not
/// kept); the disk part never more than diskBytes once a write completes (oldest use evicted
/// first). Disk files are written to a temporary name and renamed, so a crash leaves either no
/// entry or a whole one; a file whose header or checksum does not match is deleted and counted
/// as corrupt, and the set is generated again. Disk I/O failures are logged and skipped: the
/// cache is an optimisation and never fails a render.
class ParticleCache {
public:
  explicit ParticleCache(const ParticleCacheSettings& settings);
  ~ParticleCache();
  ParticleCache(const ParticleCache&) = delete;
  ParticleCache& operator=(const ParticleCache&) = delete;

  /// RAM, then disk (a disk hit is promoted to RAM); null when neither has it (not counted).
  std::shared_ptr<const ParticleSet> find(const ParticleSetKey& key);
  /// Whether RAM holds the key (no LRU update, no counters): what a prefetcher checks.
  bool contains(const ParticleSetKey& key) const;
  /// Stores a set in RAM and on disk.
  void insert(const ParticleSetKey& key, std::shared_ptr<const ParticleSet> set);
  /// find(), else `generate()` (counted as a miss) and insert. When another thread is
  /// generating the same key, waits for it instead of generating twice (the wait is bounded by
  /// that one generation). Exceptions from `generate` propagate and store nothing.
  std::shared_ptr<const ParticleSet> getOrCreate(const ParticleSetKey& key,
                                                 const std::function<ParticleSet()>& generate);

  ParticleCacheStats stats() const;
  const ParticleCacheSettings& settings() const;

private:
  struct Impl;
  std::unique_ptr<Impl> impl_;
};

/// Bytes a set occupies in the RAM cache.
std::int64_t particleSetBytes(const ParticleSet& set);

} // namespace apbr::renderer
