#!/usr/bin/env bash
# Shared open datasets (server/README.md `brick_cache_mb`): K sessions viewing one store against
# K sessions each viewing its own copy of it, the same apbr-server binary. The copies are what
# every session had before sessions shared an open dataset. Prints per mode the server's RSS
# (idle, max over the run), the bytes held by brick caches and the open datasets (sampled 5 s
# before the end), histograms computed and served from the cache, and frames sent.
#
#   bench/shared_datasets.sh [BUILD_DIR]   (default build/release; SESSIONS=8 DURATION=25 DIMS=384,160,160)
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
build="${1:-$here/build/release}"
sessions="${SESSIONS:-8}"
duration="${DURATION:-25}"
dims="${DIMS:-384,160,160}"
server="$build/server/apbr-server"
load="$build/tools/apbr-load/apbr-load"
apbr="$build/tools/apbr/apbr"
for program in "$server" "$load" "$apbr"; do
  [[ -x "$program" ]] || { echo "shared_datasets.sh: $program is not built" >&2; exit 1; }
done
(( sessions >= 1 && sessions <= 64 )) || { echo "shared_datasets.sh: SESSIONS must be in 1..64" >&2; exit 1; }

work="$(mktemp -d)"
server_pid=""
trap '[[ -n "$server_pid" ]] && kill "$server_pid" 2>/dev/null; rm -rf "$work"' EXIT
mkdir -p "$work/shared" "$work/separate"
"$apbr" synth --out "$work/shared/flow.zarr" --dims "$dims" --steps 2 >/dev/null
for i in $(seq 1 "$sessions"); do cp -r "$work/shared/flow.zarr" "$work/separate/flow$i.zarr"; done

rss_kib() { awk '/^VmRSS:/ {print $2}' "/proc/$1/status"; }
metrics() { curl -sf "http://127.0.0.1:$1/metrics"; }

echo "date: $(date -u '+%Y-%m-%d %H:%M UTC'); host: $(nproc) cores; load average: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "scene: apbr synth --dims $dims --steps 2 ($(du -sh "$work/shared/flow.zarr" | cut -f1) on disk); $sessions sessions, ${duration} s, the built-in script mix"
echo
echo "| mode | open datasets | brick cache MiB | server RSS MiB idle / max | histograms computed / cached | frames |"
echo "|---|---:|---:|---:|---:|---:|"
for mode in shared separate; do
  "$server" --port 0 --data-root "$work/$mode" --gpu-budget-mb 2048 --session-budget-mb 64 --max-sessions 64 \
    --log-level info >"$work/$mode.out" 2>"$work/$mode.err" &
  server_pid=$!
  for _ in $(seq 1 100); do grep -q "listening on" "$work/$mode.out" && break; sleep 0.1; done
  port="$(sed -n 's|.*listening on http://[^:]*:\([0-9]*\)/.*|\1|p' "$work/$mode.out")"
  [[ -n "$port" ]] || { echo "shared_datasets.sh: the server did not start" >&2; cat "$work/$mode.err" >&2; exit 1; }
  rss0="$(rss_kib "$server_pid")"
  clients=()
  for i in $(seq 1 "$sessions"); do
    dataset=flow; [[ $mode == separate ]] && dataset="flow$i"
    "$load" --url "ws://127.0.0.1:$port/ws" --sessions 1 --duration "$duration" --dataset "$dataset" \
      --json "$work/$mode-$i.json" >/dev/null 2>&1 &
    clients+=($!)
  done
  rss_max="$rss0"; sample=""
  for t in $(seq 1 "$duration"); do
    sleep 1
    (( t == duration - 5 )) && sample="$(metrics "$port")"
    rss="$(rss_kib "$server_pid")"; (( rss > rss_max )) && rss_max=$rss
  done
  wait "${clients[@]}"
  final="$(metrics "$port")"
  kill "$server_pid"; wait "$server_pid" 2>/dev/null || true; server_pid=""
  python3 - "$work" "$mode" "$sessions" "$rss0" "$rss_max" "$sample" "$final" <<'PY'
import json, sys
work, mode, k, rss0, rss_max, sample, final = sys.argv[1], sys.argv[2], int(sys.argv[3]), *map(int, sys.argv[4:6]), sys.argv[6], sys.argv[7]
def value(text, name):
    for line in text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[-1])
    return float("nan")
computed = value(final, 'apbr_histograms_total{source="computed"}')
cached = value(final, 'apbr_histograms_total{source="cached"}')
frames = sum(json.load(open(f"{work}/{mode}-{i}.json"))["total"]["frames"] for i in range(1, k + 1))
print(f"| {mode} | {value(sample, 'apbr_open_datasets'):.0f} | {value(sample, 'apbr_brick_cache_bytes') / 2**20:.1f} | "
      f"{rss0 / 1024:.0f} / {rss_max / 1024:.0f} | {computed:.0f} / {cached:.0f} | {frames} |")
PY
done
echo
echo "GL renderer: $(grep -ho 'GL renderer [^,]*' "$work"/*.err | head -1 || true); load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
