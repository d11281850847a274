#!/usr/bin/env bash
# The README's "run" command: builds everything, then starts the server on the embedded sample
# (generated on the first run into ${XDG_CACHE_HOME:-~/.cache}/apbr, with progress) and prints
# its URL, http://127.0.0.1:8080/. Extra arguments go to apbr-server (--port 0, --data-root DIR,
# --config FILE, ...; see apbr-server --help). Ctrl-C stops it.
set -euo pipefail
cd "$(dirname "$0")/.."
./deploy/build.sh
exec build/release/server/apbr-server "$@"
