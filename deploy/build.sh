#!/usr/bin/env bash
# Installs dependencies and builds the project (Release) into build/release.
# Usage: deploy/build.sh [extra cmake --build args]
set -euo pipefail
cd "$(dirname "$0")/.."
./deploy/install-deps.sh
cmake --preset release >/dev/null
cmake --build --preset release "$@"
