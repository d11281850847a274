#!/usr/bin/env bash
# Foundation figures for bench/RESULTS.md: conversion throughput (MB/s of input) for the real
# datasets, synthetic-scene generation, and the CPU reference render time at 512x512.
# Usage: bench/foundation.sh [BUILD_DIR]   (default build/release; prints a Markdown table)
set -euo pipefail
cd "$(dirname "$0")/.."
build=${1:-build/release}
apbr="$build/tools/apbr/apbr"
data=../shared/data
work=$(mktemp -d /tmp/apbr-bench.XXXXXX)
trap 'rm -rf "$work"' EXIT

seconds() { local s=$(date +%s.%N); "$@" >/dev/null 2>"$work/err" || { cat "$work/err" >&2; exit 1; }; awk -v a="$s" -v b="$(date +%s.%N)" 'BEGIN { print b - a }'; }
bytes() { du -bcL "$@" | tail -1 | cut -f1; }

echo "date: $(date -u +%Y-%m-%d), CPU: $(lscpu | sed -n 's/^Model name: *//p'), cores: $(nproc)"
gl=$("$build/tests/test_renderer_gl" --gtest_filter=GpuContext.CreatesAHeadlessGl45CoreContext 2>/dev/null | sed -n 's/^GL renderer: //p')
echo "GL renderer: ${gl:-unavailable}"
echo
echo "| job | input MB | seconds | MB/s |"
echo "| --- | ---: | ---: | ---: |"
row() { awk -v n="$1" -v b="$2" -v t="$3" 'BEGIN { printf "| %s | %.1f | %.2f | %.1f |\n", n, b / 1e6, t, b / 1e6 / t }'; }

in=$(bytes $data/brain/ch2.nii.gz $data/brain/aal.nii.gz)
t=$(seconds "$apbr" convert --out "$work/brain.zarr" --field ch2 $data/brain/ch2.nii.gz --field aal $data/brain/aal.nii.gz)
row "convert brain ch2 + aal (NIfTI gz, lz4)" "$in" "$t"
raw=$((181*217*181*2))
row "  same, as decompressed voxels" "$raw" "$t"

in=$(bytes $data/ocean/ocean_temp_t*.raw)
t=$(seconds "$apbr" convert --out "$work/ocean.zarr" --field temperature $data/ocean/ocean_temp_t*.nhdr \
  --axis-positions z:0,0.1,0.2,0.3,0.5,0.75,1,1.25,1.5,2,2.5,3,4,5,6,7,8,9,10)
row "convert ocean 12 steps (NRRD, float32, resample depth)" "$in" "$t"

in=$(bytes $data/asl/mpld_asl.nii.gz)
t=$(seconds "$apbr" convert --out "$work/asl.zarr" $data/asl/mpld_asl.nii.gz)
row "convert asl 4-D (25 steps, NIfTI gz)" "$in" "$t"

vox=$((512*128*128*2*4))
t=$(seconds "$apbr" synth --out "$work/synth.zarr" --dims 512,128,128 --steps 4)
row "synth 512x128x128 x 4 steps x 2 fields (uint8)" "$vox" "$t"

echo
echo "| reference render 512x512 | seconds |"
echo "| --- | ---: |"
t=$(seconds "$apbr" render --dataset "$work/brain.zarr" --tf mri-brain --tf atlas-labels --size 512x512 --out "$work/brain.png")
printf '| brain ch2 + aal (181x217x181, 2 fields, shaded) | %.2f |\n' "$t"
t=$(seconds "$apbr" render --dataset "$work/synth.zarr" --tf rbc --tf platelet --size 512x512 --out "$work/synth.png")
printf '| sample scene 512x128x128 (2 fields + wall mesh, shaded) | %.2f |\n' "$t"
t=$(seconds "$apbr" render --dataset "$work/ocean.zarr" --step 6 --tf ocean-temperature --size 512x512 --out "$work/ocean.png")
printf '| ocean step 6 (missing values masked) | %.2f |\n' "$t"
