#pragma once
// The GL suites' guard: a test that needs EGL + GL 4.5 is skipped, with the reason, on a machine
// without them (a build host with no Mesa), rather than failing.
#include "apbr/renderer/gpu_context.hpp"

#include <gtest/gtest.h>

#define REQUIRE_GPU()                                                                                                  \
  do {                                                                                                                 \
    if (!::apbr::renderer::gpuAvailable()) GTEST_SKIP() << "no EGL/GL 4.5 here";                                       \
  } while (false)
