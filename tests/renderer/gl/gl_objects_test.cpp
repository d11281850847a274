#include "apbr/renderer/gpu_context.hpp"
#include "require_gpu.hpp"
#include "gl/gl_objects.hpp"

#include <gtest/gtest.h>

using namespace apbr::renderer;

TEST(GlObjects, BuffersAndTexturesChargeTheirBytesUntilDestroyed) {
  REQUIRE_GPU();
  GpuContext context;
  GpuMemoryAccount account("test", 1 << 20);
  {
    gl::Buffer buffer(account, GpuMemoryUse::Particles, 4096);
    auto texture = gl::Texture::create3D(account, GpuMemoryUse::Bricks, GL_R8, 16, 16, 16);
    auto target = gl::Texture::create2D(account, GpuMemoryUse::RenderTargets, GL_RGBA32F, 8, 8);
    EXPECT_EQ(account.used(GpuMemoryUse::Particles), 4096);
    EXPECT_EQ(account.used(GpuMemoryUse::Bricks), 4096);
    EXPECT_EQ(account.used(GpuMemoryUse::RenderTargets), 8 * 8 * 16);
    gl::Buffer moved = std::move(buffer);
    EXPECT_EQ(account.used(GpuMemoryUse::Particles), 4096) << "moving keeps one charge";
  }
  EXPECT_EQ(account.used(), 0);
}

TEST(GlObjects, AnAllocationOverBudgetAllocatesNothing) {
  REQUIRE_GPU();
  GpuContext context;
  GpuMemoryAccount account("small", 1000);
  EXPECT_THROW(gl::Buffer(account, GpuMemoryUse::Bricks, 1001), GpuBudgetExceeded);
  EXPECT_EQ(account.used(), 0);
}

TEST(GlObjects, ShaderErrorsCarryTheInfoLog) {
  REQUIRE_GPU();
  GpuContext context;
  try {
    gl::linkProgram("#version 450\nlayout(local_size_x = 1) in;\nvoid main() { undefined_call(); }\n");
    FAIL() << "a broken shader linked";
  } catch (const Error& e) {
    EXPECT_NE(std::string(e.what()).find("undefined_call"), std::string::npos) << e.what();
  }
  EXPECT_NO_THROW(gl::linkProgram("#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n"));
}
