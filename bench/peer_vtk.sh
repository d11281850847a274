#!/usr/bin/env bash
# VTK 9.1's CPU ray caster (vtkFixedPointVolumeRayCastMapper, Debian python3-vtk9, under
# xvfb-run) on the scene of apbr-bench-cpu: the same ch2 voxels, camera, TF, step and size.
# Seconds per frame = (time of a 12-frame path - time of a 2-frame path) / 10, so start-up,
# reading and VTK's first-frame set-up cancel; PSNR of VTK's image against the reference.
#
#   bench/peer_vtk.sh [--build build/release] [--work DIR] [--data ../shared/data] [--threads N]
# Installs the peer's packages (deploy/install-deps.sh --peers) on first use.
set -euo pipefail

here=$(cd "$(dirname "$0")" && pwd)
build="$here/../build/release"
work="${TMPDIR:-/tmp}/apbr-bench"
data="$here/../../shared/data"
threads=0
while [ $# -gt 0 ]; do
  case "$1" in
    --build) build="$2"; shift 2 ;;
    --work) work="$2"; shift 2 ;;
    --data) data="$2"; shift 2 ;;
    --threads) threads="$2"; shift 2 ;;
    *) echo "peer_vtk.sh: unknown option $1" >&2; exit 2 ;;
  esac
done

if ! /usr/bin/python3 -c 'import vtk' 2>/dev/null || ! command -v xvfb-run >/dev/null; then
  "$here/../deploy/install-deps.sh" --peers
fi

scene="$work/vtk-peer"
if [ ! -f "$scene/scene.json" ]; then
  "$build/bench/apbr-bench-cpu" --data "$data" --work "$work" --repeats 1 --threads "$threads" --only expected \
    --export-peer "$scene"
fi

now() { date +%s.%N; }
run() { # frames shading
  xvfb-run -a -s "-screen 0 1024x768x24" /usr/bin/python3 "$here/peer_vtk.py" --scene "$scene" --frames "$1" \
    --shading "$2" --threads "$threads"
}

# CPU seconds (the Python process's own user + system, all VTK threads) next to the wall time:
# on a machine shared with other work the wall time depends on the load, the CPU time far less.
echo "| peer | shading | s/frame | CPU s/frame | PSNR dB |"
echo "|---|---|---|---|---|"
for shading in unshaded shaded; do
  t0=$(now); short=$(run 2 "$shading"); t1=$(now)
  long=$(run 12 "$shading"); t2=$(now)
  psnr=$(echo "$long" | sed -n 's/.*PSNR \([0-9.inf]*\) dB.*/\1/p')
  c2=$(echo "$short" | sed -n 's/.*cpu \([0-9.]*\) s.*/\1/p')
  c12=$(echo "$long" | sed -n 's/.*cpu \([0-9.]*\) s.*/\1/p')
  per=$(echo "$t0 $t1 $t2" | awk '{ printf "%.4f", (($3 - $2) - ($2 - $1)) / 10 }')
  cpu=$(echo "$c2 $c12" | awk '{ printf "%.4f", ($2 - $1) / 10 }')
  echo "| vtk fixed-point | $shading | $per | $cpu | $psnr |"
done
