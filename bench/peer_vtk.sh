#!/usr/bin/env bash
# The peer table in one run: VTK 9.1's CPU ray caster (vtkFixedPointVolumeRayCastMapper) and
# its GPU ray caster (vtkGPUVolumeRayCastMapper on Mesa llvmpipe under xvfb-run; Debian
# python3-vtk9) against the CPU back end's expected, stochastic (N = 1, 4, 16 and the first power
# of two to reach 35 dB) and O-PBR settings (apbr-bench-cpu), on ch2 and on the ocean series
# (step 6), at each size, unshaded and shaded, step 0.5, the same voxels, camera and TF, with
# PSNR against the project's double-precision reference.
# VTK's seconds per frame = (time of a 12-frame path - time of a 2-frame path) / 10, so start-up,
# reading and VTK's first-frame set-up cancel; the project's are apbr-bench-cpu's median of
# --repeats frames after a warm-up (blocks and particle sets resident, as a still view or an
# orbit keeps them).
#
#   bench/peer_vtk.sh [--build build/release] [--work DIR] [--data ../shared/data] [--threads N]
#                     [--scenes ch2,ocean] [--sizes 512,1024] [--repeats 3]
# Installs the peer's packages (deploy/install-deps.sh --peers) on first use.
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
build="$here/../build/release"
work="${TMPDIR:-/tmp}/apbr-bench"
data="$here/../../shared/data"
threads=0
scenes="ch2,ocean"
sizes="512,1024"
repeats=3
while [ $# -gt 0 ]; do
  case "$1" in
    --build) build="$2"; shift 2 ;;
    --work) work="$2"; shift 2 ;;
    --data) data="$2"; shift 2 ;;
    --threads) threads="$2"; shift 2 ;;
    --scenes) scenes="$2"; shift 2 ;;
    --sizes) sizes="$2"; shift 2 ;;
    --repeats) repeats="$2"; shift 2 ;;
    *) echo "peer_vtk.sh: unknown option $1" >&2; exit 2 ;;
  esac
done

if ! /usr/bin/python3 -c 'import vtk' 2>/dev/null || ! command -v xvfb-run >/dev/null; then
  "$here/../deploy/install-deps.sh" --peers
fi

now() { date +%s.%N; }
vtk_run() { # scene-dir mapper frames shading
  xvfb-run -a -s "-screen 0 1280x1280x24" /usr/bin/python3 "$here/peer_vtk.py" --scene "$1" --mapper "$2" \
    --frames "$3" --shading "$4" --threads "$threads"
}

# CPU seconds (the process's own user + system, all threads) next to the wall time: on a
# machine shared with other work the wall time depends on the load, the CPU time far less.
echo "| scene | size | renderer | shading | s/frame | CPU s/frame | PSNR dB |"
echo "|---|---|---|---|---|---|---|"
for scene in ${scenes//,/ }; do
  for size in ${sizes//,/ }; do
    dir="$work/vtk-peer-$scene-$size"
    # The project's rows (and the reference images and voxels the peer reads): apbr-bench-cpu's
    # table, "| renderer | shading | median | p99 | CPU | PSNR | samples |", without p99 and samples.
    "$build/bench/apbr-bench-cpu" --scene "$scene" --data "$data" --work "$work" --size "$size" \
      --repeats "$repeats" --threads "$threads" --export-peer "$dir" >"$dir.log"
    grep '^| \(reference\|cpu\)' "$dir.log" |
      awk -F'|' -v s="$scene" -v z="$size" '{ gsub(/^ +| +$/, "", $2); gsub(/ /, "", $3);
        printf "| %s | %s | %s | %s | %s | %s | %s |\n", s, z, $2, $3, $4 + 0, $6 + 0, $7 }'
    for mapper in fixed-point gpu; do
      for shading in unshaded shaded; do
        t0=$(now); short=$(vtk_run "$dir" "$mapper" 2 "$shading"); t1=$(now)
        long=$(vtk_run "$dir" "$mapper" 12 "$shading"); t2=$(now)
        psnr=$(echo "$long" | sed -n 's/.*PSNR \([0-9.inf]*\) dB.*/\1/p')
        c2=$(echo "$short" | sed -n 's/.*cpu \([0-9.]*\) s.*/\1/p')
        c12=$(echo "$long" | sed -n 's/.*cpu \([0-9.]*\) s.*/\1/p')
        per=$(echo "$t0 $t1 $t2" | awk '{ printf "%.4f", (($3 - $2) - ($2 - $1)) / 10 }')
        cpu=$(echo "$c2 $c12" | awk '{ printf "%.4f", ($2 - $1) / 10 }')
        echo "| $scene | $size | vtk $mapper | $shading | $per | $cpu | $psnr |"
      done
    done
  done
done
