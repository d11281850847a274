// The read-ahead of the adaptive renderer (adaptive/brick_prefetcher.hpp): it reads the queued
// bricks into the host cache, a newer request replaces the queue, and waitIdle waits for it with
// a bound and a stop predicate.
#include "adaptive/brick_prefetcher.hpp"
#include "apbr/renderer/brick_cache.hpp"

#include <gtest/gtest.h>

#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstring>
#include <mutex>

namespace apbr::renderer {
namespace {

/// Bricks of 8^3 uint8 whose reads wait while the gate is closed.
class GatedSource final : public BrickSource {
public:
  GatedSource() {
    info_.name = "gated";
    info_.grid.dims = {32, 8, 8};
    info_.brickSize = 8;
    info_.fields.push_back({"f", ScalarType::UInt8, 0.0, 255.0, std::nullopt, ""});
  }
  const DatasetInfo& info() const override { return info_; }
  BrickData readBrick(std::size_t, std::int64_t, const Index3&) const override {
    std::unique_lock lock(mutex_);
    opened_.wait(lock, [this] { return open_; });
    ++reads;
    BrickData b(ScalarType::UInt8, info_.brickSize);
    std::memset(b.data(), 7, b.byteSize());
    return b;
  }
  BrickRange brickRange(std::size_t, std::int64_t, const Index3&) const override { return {7.0f, 7.0f}; }
  void setOpen(bool open) {
    {
      std::lock_guard lock(mutex_);
      open_ = open;
    }
    opened_.notify_all();
  }
  mutable std::atomic<int> reads{0};

private:
  DatasetInfo info_;
  mutable std::mutex mutex_;
  mutable std::condition_variable opened_;
  bool open_ = true;
};

std::vector<BrickKey> firstBricks(int count) {
  std::vector<BrickKey> keys;
  for (int x = 0; x < count; ++x) keys.push_back(BrickKey{0, 0, {x, 0, 0}});
  return keys;
}

TEST(BrickPrefetcher, ReadsTheQueueIntoTheCacheAndIsThenIdle) {
  GatedSource source;
  BrickCache cache(source, 1 << 20);
  BrickPrefetcher prefetcher(cache, 16);
  EXPECT_TRUE(prefetcher.waitIdle(0.0, {}));
  prefetcher.request(firstBricks(4));
  EXPECT_TRUE(prefetcher.waitIdle(10.0, {}));
  EXPECT_TRUE(cache.holdsAll(firstBricks(4)));
  EXPECT_EQ(source.reads.load(), 4);
}

TEST(BrickPrefetcher, WaitIdleEndsAtItsBoundOrWhenStoppedAndSaysItIsNotIdle) {
  GatedSource source;
  BrickCache cache(source, 1 << 20);
  BrickPrefetcher prefetcher(cache, 16);
  source.setOpen(false); // the first read blocks
  prefetcher.request(firstBricks(3));
  const auto start = std::chrono::steady_clock::now();
  EXPECT_FALSE(prefetcher.waitIdle(0.05, {}));
  EXPECT_GE(std::chrono::steady_clock::now() - start, std::chrono::milliseconds(50));
  EXPECT_FALSE(prefetcher.waitIdle(0.0, {}));
  int asked = 0;
  EXPECT_FALSE(prefetcher.waitIdle(60.0, [&] { return ++asked >= 2; })); // stopped long before 60 s
  EXPECT_GE(asked, 2);
  // A newer request replaces what is queued; the read in progress ends, then only the new keys.
  prefetcher.request({BrickKey{0, 0, {3, 0, 0}}});
  source.setOpen(true);
  EXPECT_TRUE(prefetcher.waitIdle(10.0, {}));
  EXPECT_TRUE(cache.holdsAll({BrickKey{0, 0, {0, 0, 0}}, BrickKey{0, 0, {3, 0, 0}}}));
  EXPECT_FALSE(cache.holdsAll({BrickKey{0, 0, {1, 0, 0}}}));
  EXPECT_EQ(source.reads.load(), 2);
  // A cancel empties the queue: idle at once.
  source.setOpen(false);
  prefetcher.request(firstBricks(3));
  prefetcher.cancel();
  source.setOpen(true);
  EXPECT_TRUE(prefetcher.waitIdle(10.0, {}));
}

} // namespace
} // namespace apbr::renderer
