#!/usr/bin/env bash
# The README's "test" command: installs dependencies, builds everything, runs every test.
# Usage: deploy/test.sh [--asan]   (--asan: Debug build with AddressSanitizer + UBSan)
set -euo pipefail
cd "$(dirname "$0")/.."
preset=release
if [ "${1:-}" = "--asan" ]; then preset=debug-asan; fi
./deploy/install-deps.sh
cmake --preset "$preset" >/dev/null
cmake --build --preset "$preset"
ctest --preset "$preset" -j2
