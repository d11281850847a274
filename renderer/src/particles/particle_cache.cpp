// ParticleCache: a RAM LRU and a disk LRU of particle sets (see the header). The file format is
// a fixed header (magic, format version, the whole key, payload size, payload checksum) and the
// payload; a reader trusts nothing it has not checked against the header.
#include "apbr/renderer/particle_cache.hpp"

#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/transfer_function.hpp"

#include <algorithm>
#include <atomic>
#include <bit>
#include <condition_variable>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <list>
#include <mutex>
#include <nlohmann/json.hpp>
#include <set>
#include <spdlog/spdlog.h>
#include <unistd.h>
#include <unordered_map>

namespace apbr::renderer {

namespace fs = std::filesystem;

std::uint64_t fnv1a64(const void* data, std::size_t bytes, std::uint64_t state) {
  const auto* p = static_cast<const unsigned char*>(data);
  for (std::size_t i = 0; i < bytes; ++i) {
    state ^= p[i];
    state *= 1099511628211ull;
  }
  return state;
}

namespace {

template <typename T> std::uint64_t hashValue(const T& value, std::uint64_t state) {
  static_assert(std::is_trivially_copyable_v<T>);
  return fnv1a64(&value, sizeof(T), state);
}

/// The key as a flat record: what the file stores and the hash covers (no padding bytes).
struct KeyRecord {
  std::uint64_t dataset, field, tf;
  std::int64_t step, maxPerCell, maxParticles;
  std::uint64_t radiusBits;
  std::uint32_t layer, ensemble, seed, generatorVersion;
  bool operator==(const KeyRecord&) const = default;
};
static_assert(sizeof(KeyRecord) == 72);

KeyRecord record(const ParticleSetKey& k) {
  return {k.dataset,
          k.field,
          k.tf,
          k.step,
          k.maxPerCell,
          k.maxParticles,
          std::bit_cast<std::uint64_t>(k.radius),
          k.layer,
          k.ensemble,
          k.seed,
          k.generatorVersion};
}

constexpr char kMagic[8] = {'A', 'P', 'B', 'R', 'P', 'S', 'E', 'T'};
constexpr std::uint32_t kFormatVersion = 1;

struct FileHeader {
  char magic[8];
  std::uint32_t format;
  std::uint32_t reserved;
  KeyRecord key;
  std::uint64_t payloadBytes;
  std::uint64_t checksum;
};
static_assert(sizeof(FileHeader) == 104);

/// Payload: counts, then particles, layerBegin, quantisation, then candidates, cappedCells,
/// capReached. Counts are checked against payloadBytes before anything is allocated.
struct PayloadCounts {
  std::uint64_t particles, layerBegin, quantisation;
  std::int64_t candidates, cappedCells;
  std::uint64_t capReached;
};

std::string serialise(const ParticleSet& set) {
  PayloadCounts counts{set.particles.size(), set.layerBegin.size(), set.quantisation.size(),
                       set.candidates,       set.cappedCells,       set.capReached ? 1u : 0u};
  std::string out;
  out.reserve(sizeof counts + set.particles.size() * sizeof(Particle) + set.layerBegin.size() * 8 +
              set.quantisation.size() * sizeof(ScalarQuantisation));
  out.append(reinterpret_cast<const char*>(&counts), sizeof counts);
  out.append(reinterpret_cast<const char*>(set.particles.data()), set.particles.size() * sizeof(Particle));
  out.append(reinterpret_cast<const char*>(set.layerBegin.data()), set.layerBegin.size() * sizeof(std::int64_t));
  out.append(reinterpret_cast<const char*>(set.quantisation.data()),
             set.quantisation.size() * sizeof(ScalarQuantisation));
  return out;
}

/// Null when the payload is not a well-formed set (sizes inconsistent, layer ranges out of order).
std::shared_ptr<ParticleSet> deserialise(const std::string& payload) {
  PayloadCounts counts{};
  if (payload.size() < sizeof counts) return nullptr;
  std::memcpy(&counts, payload.data(), sizeof counts);
  const std::uint64_t limit = payload.size();
  if (counts.particles > limit / sizeof(Particle) || counts.layerBegin > limit / 8 ||
      counts.quantisation > limit / sizeof(ScalarQuantisation))
    return nullptr;
  const std::uint64_t expected = sizeof counts + counts.particles * sizeof(Particle) + counts.layerBegin * 8 +
                                 counts.quantisation * sizeof(ScalarQuantisation);
  if (expected != payload.size() || counts.layerBegin != counts.quantisation + 1) return nullptr;
  auto set = std::make_shared<ParticleSet>();
  const char* p = payload.data() + sizeof counts;
  set->particles.resize(counts.particles);
  std::memcpy(set->particles.data(), p, counts.particles * sizeof(Particle));
  p += counts.particles * sizeof(Particle);
  set->layerBegin.resize(counts.layerBegin);
  std::memcpy(set->layerBegin.data(), p, counts.layerBegin * 8);
  p += counts.layerBegin * 8;
  set->quantisation.resize(counts.quantisation);
  std::memcpy(set->quantisation.data(), p, counts.quantisation * sizeof(ScalarQuantisation));
  std::int64_t previous = 0;
  for (std::int64_t b : set->layerBegin) {
    if (b < previous || b > static_cast<std::int64_t>(counts.particles)) return nullptr;
    previous = b;
  }
  if (set->layerBegin.front() != 0 || set->layerBegin.back() != static_cast<std::int64_t>(counts.particles))
    return nullptr;
  set->candidates = counts.candidates;
  set->cappedCells = counts.cappedCells;
  set->capReached = counts.capReached != 0;
  return set;
}

std::string hex(std::uint64_t v) {
  static const char* digits = "0123456789abcdef";
  std::string s(16, '0');
  for (int i = 15; i >= 0; --i, v >>= 4) s[static_cast<std::size_t>(i)] = digits[v & 15];
  return s;
}

constexpr const char* kExtension = ".pset";

} // namespace

std::uint64_t ParticleSetKey::hash() const {
  const KeyRecord r = record(*this);
  return fnv1a64(&r, sizeof r);
}

std::uint64_t particleDatasetIdentity(const BrickSource& source, const std::string& extra) {
  const DatasetInfo& info = source.info();
  const std::string description = nlohmann::json(info).dump();
  std::uint64_t h = fnv1a64(description.data(), description.size());
  h = fnv1a64(extra.data(), extra.size(), h);
  const BrickGrid grid = info.brickGrid();
  for (std::size_t f = 0; f < info.fields.size(); ++f)
    for (std::int64_t step = 0; step < info.stepCount(); ++step)
      for (std::int64_t b = 0; b < grid.count(); ++b) {
        const BrickRange range = source.brickRange(f, step, grid.fromLinear(b));
        h = hashValue(range.min, h);
        h = hashValue(range.max, h);
      }
  return h;
}

std::uint64_t particleLayerHash(const FieldLayer& layer, const ScalarQuantisation& quantisation) {
  std::uint64_t h = hashValue(static_cast<std::uint64_t>(layer.field), 14695981039346656037ull);
  for (const OpacityPoint& p : layer.tf.opacityPoints()) {
    h = hashValue(p.value, h);
    h = hashValue(p.alpha, h);
  }
  h = hashValue(layer.tf.dtRef(), h);
  h = hashValue(quantisation.low, h);
  h = hashValue(quantisation.scale, h);
  return h;
}

std::int64_t particleSetBytes(const ParticleSet& set) {
  return static_cast<std::int64_t>(sizeof(ParticleSet) + set.particles.size() * sizeof(Particle) +
                                   set.layerBegin.size() * sizeof(std::int64_t) +
                                   set.quantisation.size() * sizeof(ScalarQuantisation));
}

void ParticleCacheSettings::validate() const {
  if (memoryBytes < 0) throw RequestError("particle cache: the RAM limit must be >= 0 bytes");
  if (!directory.empty() && diskBytes < 1) throw RequestError("particle cache: the disk limit must be >= 1 byte");
}

struct ParticleCache::Impl {
  struct MemoryEntry {
    std::shared_ptr<const ParticleSet> set;
    std::int64_t bytes = 0;
    std::list<std::uint64_t>::iterator lru;
  };
  struct DiskEntry {
    std::int64_t bytes = 0;
    std::list<std::uint64_t>::iterator lru;
  };

  ParticleCacheSettings settings;
  mutable std::mutex mutex;
  std::condition_variable generated;
  // Entries by key hash. A hash is trusted for RAM only together with the stored key (below).
  std::unordered_map<std::uint64_t, MemoryEntry> memory;
  std::unordered_map<std::uint64_t, ParticleSetKey> memoryKeys;
  std::list<std::uint64_t> memoryLru; // most recent first
  std::unordered_map<std::uint64_t, DiskEntry> disk;
  std::list<std::uint64_t> diskLru;
  std::set<std::uint64_t> inFlight; // keys being generated by some getOrCreate
  ParticleCacheStats stats;
  std::atomic<std::uint64_t> tempCounter{0};

  fs::path pathOf(std::uint64_t hash) const { return fs::path(settings.directory) / (hex(hash) + kExtension); }

  /// The existing files, oldest modification first, so that what an earlier run used last is
  /// evicted last; leftovers of an interrupted write (temporary names) are removed.
  void scanDirectory() {
    std::error_code ec;
    fs::create_directories(settings.directory, ec);
    if (ec) {
      spdlog::warn("particle cache: cannot create '{}': {}; disk cache off", settings.directory, ec.message());
      settings.directory.clear();
      return;
    }
    std::vector<std::pair<fs::file_time_type, std::pair<std::uint64_t, std::int64_t>>> found;
    for (const fs::directory_entry& entry : fs::directory_iterator(settings.directory, ec)) {
      const std::string name = entry.path().filename().string();
      if (name.find(".tmp.") != std::string::npos) {
        fs::remove(entry.path(), ec);
        continue;
      }
      if (entry.path().extension() != kExtension || name.size() != 16 + std::strlen(kExtension)) continue;
      std::uint64_t hash = 0;
      try {
        hash = std::stoull(name.substr(0, 16), nullptr, 16);
      } catch (const std::exception&) {
        continue;
      }
      const auto size = static_cast<std::int64_t>(entry.file_size(ec));
      if (ec) continue;
      found.push_back({entry.last_write_time(ec), {hash, size}});
    }
    std::sort(found.begin(), found.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
    for (const auto& [time, entry] : found) {
      diskLru.push_front(entry.first);
      disk[entry.first] = DiskEntry{entry.second, diskLru.begin()};
      stats.diskBytes += entry.second;
    }
    evictDisk(0);
  }

  void removeDisk(std::uint64_t hash) {
    auto it = disk.find(hash);
    if (it == disk.end()) return;
    std::error_code ec;
    fs::remove(pathOf(hash), ec);
    stats.diskBytes -= it->second.bytes;
    diskLru.erase(it->second.lru);
    disk.erase(it);
  }

  /// Makes room for `incoming` bytes under the disk limit (oldest use first).
  void evictDisk(std::int64_t incoming) {
    while (!diskLru.empty() && stats.diskBytes + incoming > settings.diskBytes) {
      removeDisk(diskLru.back());
      ++stats.evictions;
    }
  }

  void insertMemory(std::uint64_t hash, const ParticleSetKey& key, std::shared_ptr<const ParticleSet> set) {
    const std::int64_t bytes = particleSetBytes(*set);
    if (auto it = memory.find(hash); it != memory.end()) {
      stats.memoryBytes -= it->second.bytes;
      memoryLru.erase(it->second.lru);
      memory.erase(it);
      memoryKeys.erase(hash);
    }
    if (bytes > settings.memoryBytes) return;
    while (!memoryLru.empty() && stats.memoryBytes + bytes > settings.memoryBytes) {
      const std::uint64_t oldest = memoryLru.back();
      stats.memoryBytes -= memory[oldest].bytes;
      memory.erase(oldest);
      memoryKeys.erase(oldest);
      memoryLru.pop_back();
      ++stats.evictions;
    }
    memoryLru.push_front(hash);
    memory[hash] = MemoryEntry{std::move(set), bytes, memoryLru.begin()};
    memoryKeys[hash] = key;
    stats.memoryBytes += bytes;
  }

  std::shared_ptr<const ParticleSet> findMemory(std::uint64_t hash, const ParticleSetKey& key) {
    auto it = memory.find(hash);
    if (it == memory.end() || !(memoryKeys[hash] == key)) return nullptr;
    memoryLru.splice(memoryLru.begin(), memoryLru, it->second.lru);
    return it->second.set;
  }

  /// Reads and verifies a disk entry (called without the lock: file I/O). Null when the file is
  /// missing, foreign or corrupt; `corrupt` says which of the last two.
  std::shared_ptr<ParticleSet> readFile(const fs::path& path, const ParticleSetKey& key, bool& corrupt) const {
    corrupt = false;
    std::ifstream in(path, std::ios::binary);
    if (!in) return nullptr;
    FileHeader header{};
    in.read(reinterpret_cast<char*>(&header), sizeof header);
    corrupt = true;
    if (!in || std::memcmp(header.magic, kMagic, sizeof kMagic) != 0 || header.format != kFormatVersion) return nullptr;
    if (!(header.key == record(key))) return nullptr; // a collision: not this key's file
    std::error_code ec;
    const auto size = fs::file_size(path, ec);
    if (ec || size != sizeof header + header.payloadBytes) return nullptr;
    std::string payload(header.payloadBytes, '\0');
    in.read(payload.data(), static_cast<std::streamsize>(payload.size()));
    if (!in || fnv1a64(payload.data(), payload.size()) != header.checksum) return nullptr;
    auto set = deserialise(payload);
    if (set) corrupt = false;
    return set;
  }

  /// Writes a temporary file and renames it into place: readers see the whole file or none.
  /// Returns the file's size, or -1 when the write failed (logged).
  std::int64_t writeFile(std::uint64_t hash, const ParticleSetKey& key, const ParticleSet& set) {
    const std::string payload = serialise(set);
    FileHeader header{};
    std::memcpy(header.magic, kMagic, sizeof kMagic);
    header.format = kFormatVersion;
    header.key = record(key);
    header.payloadBytes = payload.size();
    header.checksum = fnv1a64(payload.data(), payload.size());
    const fs::path target = pathOf(hash);
    fs::path temp = target;
    temp += ".tmp." + std::to_string(::getpid()) + "." + std::to_string(tempCounter++);
    {
      std::ofstream out(temp, std::ios::binary | std::ios::trunc);
      out.write(reinterpret_cast<const char*>(&header), sizeof header);
      out.write(payload.data(), static_cast<std::streamsize>(payload.size()));
      out.flush();
      if (!out) {
        std::error_code ec;
        fs::remove(temp, ec);
        spdlog::warn("particle cache: cannot write '{}'; entry not stored on disk", temp.string());
        return -1;
      }
    }
    std::error_code ec;
    fs::rename(temp, target, ec);
    if (ec) {
      fs::remove(temp, ec);
      spdlog::warn("particle cache: cannot rename into '{}': {}", target.string(), ec.message());
      return -1;
    }
    return static_cast<std::int64_t>(sizeof header + payload.size());
  }
};

ParticleCache::ParticleCache(const ParticleCacheSettings& settings) : impl_(std::make_unique<Impl>()) {
  settings.validate();
  impl_->settings = settings;
  if (!settings.directory.empty()) impl_->scanDirectory();
}

ParticleCache::~ParticleCache() = default;

const ParticleCacheSettings& ParticleCache::settings() const { return impl_->settings; }

bool ParticleCache::contains(const ParticleSetKey& key) const {
  std::lock_guard lock(impl_->mutex);
  const auto it = impl_->memoryKeys.find(key.hash());
  return it != impl_->memoryKeys.end() && it->second == key;
}

std::shared_ptr<const ParticleSet> ParticleCache::find(const ParticleSetKey& key) {
  Impl& d = *impl_;
  const std::uint64_t hash = key.hash();
  {
    std::lock_guard lock(d.mutex);
    if (auto set = d.findMemory(hash, key)) {
      ++d.stats.memoryHits;
      return set;
    }
    if (d.settings.directory.empty() || !d.disk.contains(hash)) return nullptr;
  }
  bool corrupt = false;
  std::shared_ptr<const ParticleSet> set = d.readFile(d.pathOf(hash), key, corrupt);
  std::lock_guard lock(d.mutex);
  if (!set) {
    if (corrupt) {
      spdlog::warn("particle cache: '{}' is truncated or corrupt; removed, the set is generated again",
                   d.pathOf(hash).string());
      ++d.stats.corruptFiles;
      d.removeDisk(hash);
    } else if (!std::filesystem::exists(d.pathOf(hash))) {
      d.removeDisk(hash); // deleted behind our back
    }
    return nullptr;
  }
  ++d.stats.diskHits;
  if (auto it = d.disk.find(hash); it != d.disk.end()) d.diskLru.splice(d.diskLru.begin(), d.diskLru, it->second.lru);
  d.insertMemory(hash, key, set);
  return set;
}

void ParticleCache::insert(const ParticleSetKey& key, std::shared_ptr<const ParticleSet> set) {
  Impl& d = *impl_;
  APBR_CHECK(set != nullptr, "particle cache: inserting no set");
  const std::uint64_t hash = key.hash();
  {
    std::lock_guard lock(d.mutex);
    d.insertMemory(hash, key, set);
    if (d.settings.directory.empty()) return;
  }
  const std::int64_t bytes = d.writeFile(hash, key, *set);
  if (bytes < 0) return;
  std::lock_guard lock(d.mutex);
  if (auto it = d.disk.find(hash); it != d.disk.end()) { // replaced in place by the rename
    d.stats.diskBytes -= it->second.bytes;
    d.diskLru.erase(it->second.lru);
    d.disk.erase(it);
  }
  if (bytes > d.settings.diskBytes) {
    std::error_code ec;
    fs::remove(d.pathOf(hash), ec);
    return;
  }
  d.evictDisk(bytes);
  d.diskLru.push_front(hash);
  d.disk[hash] = Impl::DiskEntry{bytes, d.diskLru.begin()};
  d.stats.diskBytes += bytes;
}

std::shared_ptr<const ParticleSet> ParticleCache::getOrCreate(const ParticleSetKey& key,
                                                              const std::function<ParticleSet()>& generate) {
  Impl& d = *impl_;
  const std::uint64_t hash = key.hash();
  for (;;) {
    if (auto set = find(key)) return set;
    std::unique_lock lock(d.mutex);
    if (!d.inFlight.contains(hash)) {
      d.inFlight.insert(hash);
      ++d.stats.misses;
      break;
    }
    // Another thread generates it: wait for that one generation, then look again.
    d.generated.wait(lock, [&] { return !d.inFlight.contains(hash); });
  }
  auto done = [&] {
    {
      std::lock_guard lock(d.mutex);
      d.inFlight.erase(hash);
    }
    d.generated.notify_all();
  };
  std::shared_ptr<const ParticleSet> set;
  try {
    set = std::make_shared<const ParticleSet>(generate());
  } catch (...) {
    done();
    throw;
  }
  insert(key, set);
  done();
  return set;
}

ParticleCacheStats ParticleCache::stats() const {
  std::lock_guard lock(impl_->mutex);
  return impl_->stats;
}

} // namespace apbr::renderer
