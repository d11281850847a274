#include "apbr/renderer/brick_cache.hpp"

#include "store_test_util.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <mutex>
#include <thread>

namespace apbr::test {
namespace {

using renderer::BrickCache;
using renderer::BrickData;
using renderer::BrickKey;

/// Wraps a source, counts reads per call, and can hold every read until released or make reads
/// fail, so tests can line up concurrent misses.
class CountingSource final : public renderer::BrickSource {
public:
  explicit CountingSource(const renderer::BrickSource& inner) : inner_(inner) {}
  const DatasetInfo& info() const override { return inner_.info(); }
  BrickData readBrick(std::size_t field, std::int64_t step, const Index3& brick) const override {
    ++reads;
    {
      std::unique_lock lock(mutex_);
      released_.wait(lock, [&] { return !holding_; });
    }
    if (failing) throw renderer::DataError("chunk 'x' is missing");
    return inner_.readBrick(field, step, brick);
  }
  BrickRange brickRange(std::size_t field, std::int64_t step, const Index3& brick) const override {
    return inner_.brickRange(field, step, brick);
  }
  void hold() {
    const std::lock_guard lock(mutex_);
    holding_ = true;
  }
  void release() {
    {
      const std::lock_guard lock(mutex_);
      holding_ = false;
    }
    released_.notify_all();
  }

  mutable std::atomic<int> reads{0};
  std::atomic<bool> failing{false};

private:
  const renderer::BrickSource& inner_;
  mutable std::mutex mutex_;
  mutable std::condition_variable released_;
  bool holding_ = false;
};

/// uint8 bricks of 4^3 = 64 bytes, 4 x 4 x 1 of them.
MemoryDataset cacheData() {
  MemoryDataset data(singleFieldInfo(ScalarType::UInt8, {16, 16, 4}, 4, 1));
  fillPattern(data);
  return data;
}

constexpr std::int64_t brickBytes = 64;

BrickKey key(std::int64_t x, std::int64_t y = 0) { return BrickKey{0, 0, {x, y, 0}}; }

/// Waits (at most 10 s, then fails) until `condition` holds.
template <typename Condition> void waitFor(Condition condition) {
  const auto deadline = std::chrono::steady_clock::now() + std::chrono::seconds(10);
  while (!condition()) {
    ASSERT_LT(std::chrono::steady_clock::now(), deadline) << "timed out";
    std::this_thread::sleep_for(std::chrono::milliseconds(1));
  }
}

TEST(BrickCache, SecondGetIsAHitReturningTheSameBrick) {
  const MemoryDataset data = cacheData();
  CountingSource source(data);
  BrickCache cache(source, 10 * brickBytes);
  const auto a = cache.get(key(1, 2));
  const auto b = cache.get(key(1, 2));
  EXPECT_EQ(a.get(), b.get());
  EXPECT_EQ(source.reads.load(), 1);
  EXPECT_EQ(a->value(1, 2, 3), data.get(0, 0, {4 + 1, 8 + 2, 3}));
  const auto s = cache.stats();
  EXPECT_EQ(s.hits, 1);
  EXPECT_EQ(s.misses, 1);
  EXPECT_EQ(s.bytes, brickBytes);
  EXPECT_EQ(s.byteLimit, 10 * brickBytes);
  EXPECT_EQ(&cache.source(), &source);
}

TEST(BrickCache, EvictsTheLeastRecentlyUsedBrickFirst) {
  const MemoryDataset data = cacheData();
  CountingSource source(data);
  BrickCache cache(source, 3 * brickBytes);
  cache.get(key(0));
  cache.get(key(1));
  cache.get(key(2));
  cache.get(key(0)); // now 1 is the least recently used
  cache.get(key(3)); // evicts 1
  EXPECT_EQ(cache.stats().evictions, 1);
  const int before = source.reads.load();
  cache.get(key(0));
  cache.get(key(2));
  cache.get(key(3));
  EXPECT_EQ(source.reads.load(), before) << "0, 2 and 3 stayed resident";
  cache.get(key(1));
  EXPECT_EQ(source.reads.load(), before + 1) << "1 was evicted";
}

TEST(BrickCache, HeldBytesNeverPassTheLimit) {
  const MemoryDataset data = cacheData();
  CountingSource source(data);
  BrickCache cache(source, 5 * brickBytes + 10); // room for five bricks, not six
  for (std::int64_t i = 0; i < 16; ++i) {
    cache.get(key(i % 4, i / 4));
    EXPECT_LE(cache.stats().bytes, cache.stats().byteLimit);
  }
  EXPECT_EQ(cache.stats().bytes, 5 * brickBytes);
  EXPECT_EQ(cache.stats().evictions, 11);
}

TEST(BrickCache, PointersStayValidAfterEviction) {
  const MemoryDataset data = cacheData();
  CountingSource source(data);
  BrickCache cache(source, brickBytes);
  const auto first = cache.get(key(0));
  cache.get(key(1)); // evicts brick 0 from the cache
  EXPECT_EQ(cache.stats().evictions, 1);
  for (std::int64_t z = 0; z < 4; ++z)
    for (std::int64_t y = 0; y < 4; ++y)
      for (std::int64_t x = 0; x < 4; ++x) EXPECT_EQ(first->value(x, y, z), data.get(0, 0, {x, y, z}));
}

TEST(BrickCache, BrickLargerThanTheLimitIsReturnedButNotKept) {
  const MemoryDataset data = cacheData();
  CountingSource source(data);
  BrickCache cache(source, brickBytes - 1);
  EXPECT_NE(cache.get(key(0)), nullptr);
  EXPECT_EQ(cache.stats().bytes, 0);
  cache.get(key(0));
  EXPECT_EQ(source.reads.load(), 2);
}

TEST(BrickCache, ConcurrentGetsOfOneKeyReadItOnce) {
  const MemoryDataset data = cacheData();
  CountingSource source(data);
  BrickCache cache(source, 10 * brickBytes);
  source.hold();
  constexpr int threads = 8;
  std::vector<std::shared_ptr<const BrickData>> results(threads);
  {
    std::vector<std::jthread> workers;
    for (int t = 0; t < threads; ++t) workers.emplace_back([&, t] { results[static_cast<std::size_t>(t)] = cache.get(key(2, 3)); });
    // Every get has missed (and so waits on the one read) before the read may finish.
    waitFor([&] { return cache.stats().misses == threads; });
    source.release();
  }
  EXPECT_EQ(source.reads.load(), 1);
  for (const auto& r : results) EXPECT_EQ(r.get(), results[0].get());
}

TEST(BrickCache, ThrowingReadReachesEveryWaiterAndIsNotCached) {
  const MemoryDataset data = cacheData();
  CountingSource source(data);
  BrickCache cache(source, 10 * brickBytes);
  source.failing = true;
  source.hold();
  constexpr int threads = 6;
  std::atomic<int> errors{0};
  {
    std::vector<std::jthread> workers;
    for (int t = 0; t < threads; ++t)
      workers.emplace_back([&] {
        try {
          cache.get(key(1));
        } catch (const renderer::DataError& e) {
          if (std::string(e.what()).find("chunk 'x' is missing") != std::string::npos) ++errors;
        }
      });
    waitFor([&] { return cache.stats().misses == threads; });
    source.release();
  }
  EXPECT_EQ(errors.load(), threads);
  EXPECT_EQ(source.reads.load(), 1);
  EXPECT_EQ(cache.stats().bytes, 0);
  source.failing = false;
  EXPECT_NE(cache.get(key(1)), nullptr) << "the failure was not cached";
  EXPECT_EQ(source.reads.load(), 2);
}

TEST(BrickCache, NegativeLimitIsARequestError) {
  const MemoryDataset data = cacheData();
  EXPECT_THROW(BrickCache(data, -1), renderer::RequestError);
}

} // namespace
} // namespace apbr::test
