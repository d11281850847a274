#pragma once
// The GL suites' guard: a test that needs EGL + GL 4.5 is skipped, with the reason, on a machine
// without them (a build host with no Mesa); under APBR_REQUIRE_ALL=1 (CI, which always has
// llvmpipe) it fails instead, naming the cause, so a broken EGL path cannot pass as skipped.
#include "apbr/renderer/gpu_context.hpp"
#include "test_support.hpp"

#include <gtest/gtest.h>

#define REQUIRE_GPU()                                                                                    \
  APBR_REQUIRE_RESOURCE(::apbr::renderer::gpuAvailable(),                                               \
                        "no EGL/GL 4.5 here: " << ::apbr::renderer::gpuUnavailableReason())
