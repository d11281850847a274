#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/gpu_context.hpp"
#include "require_gpu.hpp"

#include <gtest/gtest.h>

#include <thread>

using namespace apbr::renderer;

TEST(GpuContext, CreatesAHeadlessGl45CoreContext) {
  REQUIRE_GPU();
  GpuContext context;
  const auto& info = context.info();
  EXPECT_FALSE(info.renderer.empty());
  EXPECT_NE(info.version.find("4.5"), std::string::npos) << info.version;
  EXPECT_TRUE(info.eglPlatform == "device" || info.eglPlatform == "surfaceless");
  std::printf("GL renderer: %s | %s | EGL platform %s\n", info.renderer.c_str(), info.version.c_str(), info.eglPlatform.c_str());
}

TEST(GpuContext, SoftwarePreferenceGivesLlvmpipe) {
  REQUIRE_GPU();
  try {
    GpuContext context(GpuContextOptions{GpuPreference::Software});
    EXPECT_TRUE(context.info().software) << context.info().renderer;
    EXPECT_EQ(context.freeDeviceMemory(), -1) << "llvmpipe reports no device memory";
  } catch (const Error& e) {
    APBR_REQUIRE_RESOURCE(false, "no software EGL device: " << e.what());
  }
}

TEST(GpuContext, MovesBetweenThreads) {
  REQUIRE_GPU();
  GpuContext context;
  context.releaseCurrent();
  bool ok = false;
  std::thread worker([&] {
    context.makeCurrent();
    ok = true;
    context.releaseCurrent();
  });
  worker.join();
  EXPECT_TRUE(ok);
}

TEST(GpuContext, DroppingAnotherContextLeavesOneCurrentOnNoThreadUsable) {
  REQUIRE_GPU();
  // The server hands its context between render threads, so at times it is current on none;
  // another context on the same device (gpuAvailable()'s probe, a test's own) shares its EGL
  // display, and terminating that display with it would end the first context too.
  GpuContext context;
  context.releaseCurrent();
  { GpuContext other; }
  EXPECT_NO_THROW(context.makeCurrent());
  EXPECT_FALSE(context.info().renderer.empty());
  context.releaseCurrent();
}
