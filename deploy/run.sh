#!/usr/bin/env bash
# The README's "run" command: builds everything, generates the sample scene once (cached), and
# renders it with the CPU reference renderer; prints the image's path.
set -euo pipefail
cd "$(dirname "$0")/.."
./deploy/build.sh
cache="${XDG_CACHE_HOME:-$HOME/.cache}/apbr"
mkdir -p "$cache" build/sample
if [ ! -d "$cache/sample.zarr" ]; then
  echo "generating the sample scene into $cache/sample.zarr"
  build/release/tools/apbr/apbr synth --out "$cache/sample.zarr"
fi
build/release/tools/apbr/apbr info "$cache/sample.zarr" --tf rbc --tf platelet
out="$PWD/build/sample/sample.png"
build/release/tools/apbr/apbr render --renderer reference --dataset "$cache/sample.zarr" \
  --tf rbc --tf platelet --size 512x512 --out "$out" >/dev/null
echo "rendered the sample scene: $out"
