#!/usr/bin/env bash
# The README's "test" command: installs dependencies, builds everything, runs every test.
# Usage: deploy/test.sh [--asan]   (--asan: Debug build with AddressSanitizer + UBSan)
set -euo pipefail
cd "$(dirname "$0")/.."
# In CI every test resource is present (llvmpipe, ../shared/data, chromium, the web client), so a
# test that would skip for want of one fails instead (tests/support/test_support.hpp).
if [ "${CI:-}" = "true" ]; then export APBR_REQUIRE_ALL="${APBR_REQUIRE_ALL:-1}"; fi
preset=release
test_env=()
if [ "${1:-}" = "--asan" ]; then
  preset=debug-asan
  # LeakSanitizer and Mesa: each GpuContext's eglTerminate lets GLVND dlclose Mesa's EGL vendor
  # and llvmpipe driver while Mesa still holds a few blocks from their globals; once unloaded,
  # LSan no longer scans those globals and reports the blocks (56 bytes each, 224 for three
  # contexts) with frames in unmapped code that no suppression can name. Preloading the two
  # libraries into the tests keeps them mapped for the whole process, so nothing is reported and
  # real leaks still are. ASan then no longer comes first in the library list, harmless here.
  mesa_preload=""
  for library in /usr/lib/*/libEGL_mesa.so.0 /usr/lib/*/dri/swrast_dri.so; do
    if [ -e "$library" ]; then mesa_preload="$mesa_preload${mesa_preload:+ }$library"; fi
  done
  # What Mesa loses while loaded is suppressed by tests/sanitizers/lsan.supp (it says which and
  # why). UBSan reports stop the test (-fno-sanitize-recover) with a stack.
  test_env=(
    "LD_PRELOAD=$mesa_preload${LD_PRELOAD:+ $LD_PRELOAD}"
    "LSAN_OPTIONS=suppressions=$PWD/tests/sanitizers/lsan.supp:print_suppressions=0${LSAN_OPTIONS:+:$LSAN_OPTIONS}"
    "ASAN_OPTIONS=detect_leaks=1:verify_asan_link_order=0${ASAN_OPTIONS:+:$ASAN_OPTIONS}"
    "UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1${UBSAN_OPTIONS:+:$UBSAN_OPTIONS}"
  )
fi
./deploy/install-deps.sh
cmake --preset "$preset" >/dev/null
cmake --build --preset "$preset"
env "${test_env[@]}" ctest --preset "$preset" -j2
