#include "apbr/renderer/errors.hpp"
#include "apbr/renderer/gpu_context.hpp"

#include <gtest/gtest.h>

#include <thread>

using namespace apbr::renderer;

TEST(GpuContext, CreatesAHeadlessGl45CoreContext) {
  if (!gpuAvailable()) GTEST_SKIP() << "no EGL/GL 4.5 here";
  GpuContext context;
  const auto& info = context.info();
  EXPECT_FALSE(info.renderer.empty());
  EXPECT_NE(info.version.find("4.5"), std::string::npos) << info.version;
  EXPECT_TRUE(info.eglPlatform == "device" || info.eglPlatform == "surfaceless");
  std::printf("GL renderer: %s | %s | EGL platform %s\n", info.renderer.c_str(), info.version.c_str(), info.eglPlatform.c_str());
}

TEST(GpuContext, SoftwarePreferenceGivesLlvmpipe) {
  if (!gpuAvailable()) GTEST_SKIP() << "no EGL/GL 4.5 here";
  try {
    GpuContext context(GpuContextOptions{GpuPreference::Software});
    EXPECT_TRUE(context.info().software) << context.info().renderer;
    EXPECT_EQ(context.freeDeviceMemory(), -1) << "llvmpipe reports no device memory";
  } catch (const Error& e) {
    GTEST_SKIP() << "no software EGL device: " << e.what();
  }
}

TEST(GpuContext, MovesBetweenThreads) {
  if (!gpuAvailable()) GTEST_SKIP() << "no EGL/GL 4.5 here";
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
