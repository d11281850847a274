#include "apbr/renderer/gpu_memory.hpp"

#include <gtest/gtest.h>

#include <thread>
#include <vector>

using namespace apbr::renderer;

TEST(GpuMemoryAccount, ChargesWithinTheLimitAndRefusesBeyond) {
  GpuMemoryAccount account("session", 1000);
  account.charge(GpuMemoryUse::Bricks, 600);
  EXPECT_EQ(account.available(), 400);
  EXPECT_THROW(account.charge(GpuMemoryUse::Particles, 401), GpuBudgetExceeded);
  EXPECT_EQ(account.used(), 600) << "a refused charge changes nothing";
  account.charge(GpuMemoryUse::Particles, 400);
  EXPECT_EQ(account.used(GpuMemoryUse::Particles), 400);
  account.release(GpuMemoryUse::Bricks, 600);
  account.release(GpuMemoryUse::Particles, 400);
  EXPECT_EQ(account.used(), 0);
  EXPECT_EQ(account.peak(), 1000);
}

TEST(GpuMemoryAccount, ChildChargesMustFitTheParent) {
  GpuMemoryAccount server("server", 1000);
  GpuMemoryAccount a("a", 800, &server), b("b", 800, &server);
  a.charge(GpuMemoryUse::Bricks, 700);
  EXPECT_EQ(b.available(), 300) << "b is limited by what the server has left";
  EXPECT_FALSE(b.tryCharge(GpuMemoryUse::Bricks, 301));
  EXPECT_EQ(b.used(), 0);
  EXPECT_EQ(server.used(), 700) << "a refused child charge leaves the parent as it was";
  EXPECT_TRUE(b.tryCharge(GpuMemoryUse::Bricks, 300));
  a.release(GpuMemoryUse::Bricks, 700);
  b.release(GpuMemoryUse::Bricks, 300);
  EXPECT_EQ(server.used(), 0);
}

TEST(GpuMemoryAccount, ReleasingMoreThanChargedIsADefect) {
  GpuMemoryAccount account("x", 100);
  account.charge(GpuMemoryUse::Meshes, 10);
  EXPECT_THROW(account.release(GpuMemoryUse::Meshes, 11), InvariantError);
  EXPECT_THROW(account.release(GpuMemoryUse::Bricks, 1), InvariantError);
  account.release(GpuMemoryUse::Meshes, 10);
}

TEST(GpuMemoryAccount, ConcurrentChargesNeverExceedTheLimit) {
  GpuMemoryAccount server("server", 10'000);
  std::vector<std::thread> threads;
  std::atomic<std::int64_t> granted{0};
  for (int t = 0; t < 4; ++t)
    threads.emplace_back([&] {
      for (int i = 0; i < 5000; ++i) {
        if (server.tryCharge(GpuMemoryUse::Scratch, 7)) {
          granted += 7;
          EXPECT_LE(server.used(), 10'000);
          if (i % 3 == 0) {
            server.release(GpuMemoryUse::Scratch, 7);
            granted -= 7;
          }
        }
      }
    });
  for (auto& t : threads) t.join();
  EXPECT_EQ(server.used(), granted.load());
  EXPECT_LE(server.peak(), 10'000);
  server.release(GpuMemoryUse::Scratch, granted.load());
}
