#!/usr/bin/env bash
# The run-time-against-error suite (issue 8): every renderer and setting on the sample scene, the
# brain (ch2 + aal + mesh) and the ocean series, full and zoomed views, against the CPU reference;
# progressive refinement; scaling exponents; what skipping saves; an idle server session's CPU.
# Writes CSV files, summary.md (the tables) and PNG plots into the results folder and prints where.
#
#   bench/suite.sh [--quick] [--check] [--out DIR] [--build DIR] [--size N] [--data DIR] [-- extra bench options]
#
# --check: afterwards, validate the outputs (CSV columns and numbers, summary.md, one error-time
# plot per scene and view) and exit 1 naming what is missing: the ctest smoke test
# `bench_suite_quick` runs `--quick --check`. It never looks at a timing.
# Full run: 128x128 images, sized for about 20 minutes on a 2-core machine with llvmpipe.
# --quick: 32x32, the sample scene only, few settings (a smoke check of a minute or two; its
# timings mean little).
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(dirname "$here")"
quick=0
check=0
out=""
build="$root/build/release"
size=""
data="$root/../shared/data"
extra=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --quick) quick=1 ;;
    --check) check=1 ;;
    --out) out="$2"; shift ;;
    --build) build="$2"; shift ;;
    --size) size="$2"; shift ;;
    --data) data="$2"; shift ;;
    --) shift; extra=("$@"); break ;;
    -h|--help) sed -n '2,16p' "${BASH_SOURCE[0]}"; exit 0 ;;
    *) echo "suite.sh: unknown option '$1' (see --help)" >&2; exit 1 ;;
  esac
  shift
done

bench="$build/bench/apbr-bench-error-time"
[[ -x "$bench" ]] || { echo "suite.sh: $bench not built (ninja -C $build apbr-bench-error-time)" >&2; exit 1; }
# The quick run uses the generated sample scene only; the full one needs the shared data.
[[ -d "$data" || $quick == 1 ]] || { echo "suite.sh: data folder $data not found (--data DIR)" >&2; exit 1; }
if [[ -z "$out" ]]; then
  out="$build/bench-results/$(date -u +%Y%m%dT%H%M%SZ)$([[ $quick == 1 ]] && echo -quick || true)"
fi
mkdir -p "$out"
work="${APBR_BENCH_WORK:-${TMPDIR:-/tmp}/apbr-bench}"

args=(--out "$out" --data "$data" --work "$work")
if [[ $quick == 1 ]]; then
  args+=(--quick --size "${size:-32}" --repeats 1 --setting-cap 5 --progressive-seconds 10 --progressive-generation 5)
else
  args+=(--size "${size:-128}")
fi

{
  echo "date_utc: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
  echo "host: $(nproc) cores, $(awk '/MemTotal/ {printf "%.0f GiB", $2 / 1048576}' /proc/meminfo)"
  echo "load_before: $(cut -d' ' -f1-3 /proc/loadavg)"
} > "$out/run.txt"
start=$(date +%s)
"$bench" "${args[@]}" "${extra[@]}" | tee "$out/bench.log"

# An idle session: the server's CPU over a few seconds with one WebSocket connected and silent.
server="$build/server/apbr-server"
if [[ -x "$server" ]]; then
  /usr/bin/python3 "$here/idle_session.py" "$server" --seconds "$([[ $quick == 1 ]] && echo 2 || echo 5)" \
    > "$out/idle_server.txt" 2>&1 || echo "idle session measurement failed: $(tail -1 "$out/idle_server.txt")" >&2
  cat "$out/idle_server.txt"
else
  echo "not measured: $server not built" > "$out/idle_server.txt"
fi
{
  echo "load_after: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "wall_s: $(( $(date +%s) - start ))"
} >> "$out/run.txt"
cat "$out/run.txt" >> "$out/meta.txt"

/usr/bin/python3 "$here/plot_suite.py" "$out" > "$out/plot.log"
tail -n 2 "$out/plot.log"
if [[ $check == 1 ]]; then
  /usr/bin/python3 "$here/plot_suite.py" "$out" --check
  [[ -s "$out/summary.md" ]] || { echo "suite.sh: $out/summary.md missing or empty" >&2; exit 1; }
  for pair in $(tail -n +2 "$out/errors.csv" | cut -d, -f1,2 | sort -u); do
    png="$out/error_time_${pair/,/_}.png"
    [[ -s "$png" ]] || { echo "suite.sh: plot $png missing" >&2; exit 1; }
    [[ "$(head -c 8 "$png" | od -An -tx1 | tr -d ' \n')" == 89504e470d0a1a0a ]] || { echo "suite.sh: $png is not a PNG" >&2; exit 1; }
  done
  echo "suite.sh: outputs well-formed"
fi
echo "Results: $out (summary.md, *.csv, *.png)"
