// ParticleCache (renderer/include/apbr/renderer/particle_cache.hpp): RAM and disk LRU order and
// byte limits, atomic writes, truncated and corrupt files read as misses, one generation per key,
// and which inputs change a key.
#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/particle_cache.hpp"
#include "test_support.hpp"

#include <atomic>
#include <filesystem>
#include <fstream>
#include <gtest/gtest.h>
#include <thread>

namespace apbr::renderer {
namespace {

namespace fs = std::filesystem;

/// A set of `count` particles whose positions encode `tag`, so a returned set shows its origin.
std::shared_ptr<const ParticleSet> makeSet(std::int64_t count, float tag) {
  auto set = std::make_shared<ParticleSet>();
  for (std::int64_t i = 0; i < count; ++i)
    set->particles.push_back({glm::vec3(tag, static_cast<float>(i), 0.5f), static_cast<std::uint32_t>(i)});
  set->layerBegin = {0, count};
  set->quantisation = {ScalarQuantisation{0.0f, 65535.0f}};
  set->candidates = 3 * count;
  return set;
}

ParticleSetKey key(std::uint32_t ensemble, std::int64_t step = 0) {
  ParticleSetKey k;
  k.dataset = 42;
  k.step = step;
  k.radius = 0.75;
  k.ensemble = ensemble;
  k.seed = 7;
  k.maxPerCell = 64;
  k.maxParticles = 1 << 20;
  return k;
}

std::vector<fs::path> filesIn(const fs::path& dir) {
  std::vector<fs::path> files;
  for (const auto& e : fs::directory_iterator(dir)) files.push_back(e.path());
  return files;
}

constexpr std::int64_t kCount = 1000;

TEST(ParticleCache, MemoryEvictsLeastRecentlyUsedFirst) {
  const std::int64_t one = particleSetBytes(*makeSet(kCount, 0.0f));
  ParticleCache cache({2 * one + one / 2, "", 1});
  cache.insert(key(0), makeSet(kCount, 0.0f));
  cache.insert(key(1), makeSet(kCount, 1.0f));
  ASSERT_NE(cache.find(key(0)), nullptr); // 0 is now newer than 1
  cache.insert(key(2), makeSet(kCount, 2.0f));
  EXPECT_TRUE(cache.contains(key(0)));
  EXPECT_FALSE(cache.contains(key(1)));
  EXPECT_TRUE(cache.contains(key(2)));
  const ParticleCacheStats s = cache.stats();
  EXPECT_EQ(s.evictions, 1);
  EXPECT_EQ(s.memoryBytes, 2 * one);
  EXPECT_EQ(s.memoryHits, 1);
  EXPECT_FLOAT_EQ(cache.find(key(2))->particles[0].position.x, 2.0f);
}

TEST(ParticleCache, MemoryNeverExceedsItsLimit) {
  const std::int64_t limit = 50'000;
  ParticleCache cache({limit, "", 1});
  for (std::uint32_t e = 0; e < 40; ++e) {
    cache.insert(key(e), makeSet(100 + 37 * e, static_cast<float>(e)));
    EXPECT_LE(cache.stats().memoryBytes, limit);
  }
  // Larger than the whole limit: handed back by getOrCreate, never kept.
  auto big = cache.getOrCreate(key(99), [] { return *makeSet(10'000, 9.0f); });
  EXPECT_EQ(big->particles.size(), 10'000u);
  EXPECT_FALSE(cache.contains(key(99)));
  EXPECT_LE(cache.stats().memoryBytes, limit);
}

TEST(ParticleCache, DiskEntriesSurviveANewCacheAndAreWrittenWhole) {
  test::TempDir dir;
  {
    ParticleCache cache({1 << 20, dir.path().string(), 1 << 24});
    cache.insert(key(0), makeSet(kCount, 5.0f));
  }
  const auto files = filesIn(dir.path());
  ASSERT_EQ(files.size(), 1u); // no temporary left behind
  EXPECT_EQ(files[0].extension(), ".pset");
  ParticleCache again({1 << 20, dir.path().string(), 1 << 24});
  EXPECT_EQ(again.stats().diskBytes, static_cast<std::int64_t>(fs::file_size(files[0])));
  auto set = again.find(key(0));
  ASSERT_NE(set, nullptr);
  EXPECT_EQ(again.stats().diskHits, 1);
  ASSERT_EQ(set->particles.size(), static_cast<std::size_t>(kCount));
  EXPECT_FLOAT_EQ(set->particles[kCount - 1].position.y, static_cast<float>(kCount - 1));
  EXPECT_EQ(set->candidates, 3 * kCount);
  EXPECT_TRUE(again.contains(key(0))); // promoted to RAM
  EXPECT_EQ(again.find(key(1)), nullptr);
}

TEST(ParticleCache, LeftoverTemporaryFilesAreRemoved) {
  test::TempDir dir;
  { std::ofstream(dir / "0123456789abcdef.pset.tmp.1.0") << "half a write"; }
  ParticleCache cache({1 << 20, dir.path().string(), 1 << 24});
  EXPECT_TRUE(filesIn(dir.path()).empty());
  EXPECT_EQ(cache.stats().diskBytes, 0);
}

TEST(ParticleCache, DiskEvictsOldestUseUnderItsLimit) {
  test::TempDir dir;
  std::int64_t fileBytes = 0;
  {
    ParticleCache probe({0, (dir / "probe").string(), 1 << 24});
    probe.insert(key(0), makeSet(kCount, 0.0f));
    fileBytes = probe.stats().diskBytes;
  }
  ParticleCache cache(
      {0, dir.path().string() + "/main", 2 * fileBytes + fileBytes / 2}); // RAM off: every find reads disk
  cache.insert(key(0), makeSet(kCount, 0.0f));
  cache.insert(key(1), makeSet(kCount, 1.0f));
  ASSERT_NE(cache.find(key(0)), nullptr);
  cache.insert(key(2), makeSet(kCount, 2.0f));
  EXPECT_EQ(cache.stats().diskBytes, 2 * fileBytes);
  EXPECT_EQ(filesIn(dir / "main").size(), 2u);
  EXPECT_NE(cache.find(key(0)), nullptr);
  EXPECT_EQ(cache.find(key(1)), nullptr);
  EXPECT_NE(cache.find(key(2)), nullptr);
  EXPECT_EQ(cache.stats().evictions, 1);
}

/// Damages the one file in `dir` with `damage(path)`, then reads it back through a new cache.
template <typename Damage> ParticleCacheStats readDamaged(Damage damage) {
  test::TempDir dir;
  {
    ParticleCache cache({1 << 20, dir.path().string(), 1 << 24});
    cache.insert(key(0), makeSet(kCount, 5.0f));
  }
  const auto files = filesIn(dir.path());
  EXPECT_EQ(files.size(), 1u);
  damage(files.at(0));
  ParticleCache cache({1 << 20, dir.path().string(), 1 << 24});
  EXPECT_EQ(cache.find(key(0)), nullptr);
  EXPECT_TRUE(filesIn(dir.path()).empty()); // the bad entry is gone
  // The set is generated again and stored again.
  int generated = 0;
  auto set = cache.getOrCreate(key(0), [&] {
    ++generated;
    return *makeSet(kCount, 6.0f);
  });
  EXPECT_EQ(generated, 1);
  EXPECT_FLOAT_EQ(set->particles[0].position.x, 6.0f);
  EXPECT_EQ(filesIn(dir.path()).size(), 1u);
  return cache.stats();
}

TEST(ParticleCache, TruncatedFileIsAMiss) {
  const auto s = readDamaged([](const fs::path& p) { fs::resize_file(p, fs::file_size(p) / 2); });
  EXPECT_EQ(s.corruptFiles, 1);
  EXPECT_EQ(s.misses, 1);
}

TEST(ParticleCache, FlippedByteIsAMiss) {
  const auto s = readDamaged([](const fs::path& p) {
    std::fstream f(p, std::ios::in | std::ios::out | std::ios::binary);
    f.seekp(static_cast<std::streamoff>(fs::file_size(p) - 100));
    f.put('\x5a');
  });
  EXPECT_EQ(s.corruptFiles, 1);
}

TEST(ParticleCache, GarbageFileIsAMiss) {
  const auto s = readDamaged([](const fs::path& p) { std::ofstream(p, std::ios::trunc) << "not a particle set"; });
  EXPECT_EQ(s.corruptFiles, 1);
}

TEST(ParticleCache, ConcurrentRequestsGenerateOnce) {
  ParticleCache cache({1 << 24, "", 1});
  std::atomic<int> generated{0};
  std::vector<std::thread> threads;
  std::vector<std::shared_ptr<const ParticleSet>> results(4);
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&, t] {
      results[static_cast<std::size_t>(t)] = cache.getOrCreate(key(3), [&] {
        ++generated;
        std::this_thread::sleep_for(std::chrono::milliseconds(50));
        return *makeSet(kCount, 3.0f);
      });
    });
  for (auto& t : threads) t.join();
  EXPECT_EQ(generated.load(), 1);
  for (const auto& r : results) EXPECT_EQ(r.get(), results[0].get());
  EXPECT_EQ(cache.stats().misses, 1);
}

TEST(ParticleCache, FailedGenerationStoresNothing) {
  ParticleCache cache({1 << 24, "", 1});
  EXPECT_THROW(cache.getOrCreate(key(0), []() -> ParticleSet { throw DataError("unreadable brick"); }), DataError);
  EXPECT_FALSE(cache.contains(key(0)));
  EXPECT_EQ(cache.getOrCreate(key(0), [] { return *makeSet(10, 1.0f); })->particles.size(), 10u);
}

TEST(ParticleCache, KeysSeparateEveryInput) {
  const ParticleSetKey base = key(0);
  std::vector<ParticleSetKey> variants(10, base);
  variants[0].dataset += 1;
  variants[1].step += 1;
  variants[2].field += 1;
  variants[3].layer += 1;
  variants[4].tf += 1;
  variants[5].radius *= std::sqrt(2.0);
  variants[6].ensemble += 1;
  variants[7].seed += 1;
  variants[8].maxPerCell += 1;
  variants[9].generatorVersion += 1;
  for (const auto& v : variants) {
    EXPECT_FALSE(v == base);
    EXPECT_NE(v.hash(), base.hash());
  }
}

TEST(ParticleCache, LayerHashFollowsOpacityNotColour) {
  const TransferFunction tf({{0.0, {1.0, 0.0, 0.0}}, {1.0, {1.0, 1.0, 0.0}}}, {{0.0, 0.0}, {1.0, 0.5}}, 1.0);
  const TransferFunction recoloured({{0.0, {0.0, 0.0, 1.0}}, {1.0, {0.0, 1.0, 1.0}}}, {{0.0, 0.0}, {1.0, 0.5}}, 1.0);
  const TransferFunction denser({{0.0, {1.0, 0.0, 0.0}}, {1.0, {1.0, 1.0, 0.0}}}, {{0.0, 0.0}, {1.0, 0.6}}, 1.0);
  const ScalarQuantisation q{0.0f, 65535.0f};
  const auto h = particleLayerHash({0, tf}, q);
  EXPECT_EQ(particleLayerHash({0, recoloured}, q), h);
  EXPECT_NE(particleLayerHash({0, denser}, q), h);
  EXPECT_NE(particleLayerHash({1, tf}, q), h);
  EXPECT_NE(particleLayerHash({0, tf}, ScalarQuantisation{0.5f, 65535.0f}), h);
}

TEST(ParticleCache, RejectsBadLimits) {
  EXPECT_THROW(ParticleCache({-1, "", 1}), RequestError);
  test::TempDir dir;
  EXPECT_THROW(ParticleCache({0, dir.path().string(), 0}), RequestError);
}

} // namespace
} // namespace apbr::renderer
