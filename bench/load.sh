#!/usr/bin/env bash
# Load benchmark (issue 7): apbr-load with 1, 2, 4, 8, 16, 32 sessions against a fresh
# apbr-server each time, small frames, short runs. Prints one Markdown table row per level:
# aggregate fps, latency p50/p99, longest gap between frames, the server's CPU (user + system
# over the run, in cores) and RSS (from /proc of the server process), budget use and refusals.
#
#   bench/load.sh [BUILD_DIR]        (default build/release; DURATION=8 LEVELS="1 2 4" override)
#
# MIX=resize (issue 16): one run instead of the levels: one session resizing to 2048x2048 every
# few seconds (bench/load-resize.json, session budget 128 MiB, which admits that size) among 8
# orbiting ones (config/scripts/load-orbit.json). Prints the orbiting sessions' p99 latency and
# longest gap next to the resizing one's. SERVER=path runs another apbr-server binary (the
# "before" of a comparison).
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
build="${1:-$here/build/release}"
duration="${DURATION:-8}"
levels="${LEVELS:-1 2 4 8 16 32}"
server="${SERVER:-$build/server/apbr-server}"
load="$build/tools/apbr-load/apbr-load"
apbr="$build/tools/apbr/apbr"
for program in "$server" "$load" "$apbr"; do
  [[ -x "$program" ]] || { echo "load.sh: $program is not built" >&2; exit 1; }
done

work="$(mktemp -d)"
server_pid=""
stop_server() {
  if [[ -n "$server_pid" ]]; then
    kill "$server_pid" 2>/dev/null || true
    wait "$server_pid" 2>/dev/null || true
    server_pid=""
  fi
}
trap 'stop_server; rm -rf "$work"' EXIT

# A small two-step scene with its vessel-wall mesh, so that the mix can play and step time.
mkdir -p "$work/roots"
"$apbr" synth --out "$work/roots/flow.zarr" --dims 96,48,48 --steps 2 >/dev/null

cpu_ticks() { awk '{print $14 + $15}' "/proc/$1/stat"; } # utime + stime
rss_kib() { awk '/^VmRSS:/ {print $2}' "/proc/$1/status"; }
ticks="$(getconf CLK_TCK)"

# Starts "$server" with the given extra options; sets server_pid and port.
start_server() {
  local log="$1"
  shift
  "$server" --port 0 --data-root "$work/roots" --max-sessions 64 --max-sessions-per-address 64 --log-level info "$@" \
    >"$log.out" 2>"$log" &
  server_pid=$!
  for _ in $(seq 100); do
    grep -q "listening on" "$log.out" 2>/dev/null && break
    sleep 0.1
  done
  port="$(sed -n 's#^listening on http://.*:\([0-9]*\)/$#\1#p' "$log.out")"
  [[ -n "$port" ]] || { echo "load.sh: the server did not start (log: $(tail -3 "$log"))" >&2; exit 1; }
}

if [[ "${MIX:-}" == "resize" ]]; then
  echo "date: $(date -u '+%Y-%m-%d %H:%M UTC'); host: $(nproc) cores; load average: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "server: $server; 1 session resizing 128 -> 2048 -> 128 (3 s, 1 s) among 8 orbiting at 128x128, ${duration} s"
  start_server "$work/server-resize.log" --gpu-budget-mb 2048 --session-budget-mb 128
  cpu0="$(cpu_ticks "$server_pid")"
  scripts=(--script "$here/bench/load-resize.json")
  for _ in $(seq 8); do scripts+=(--script "$here/config/scripts/load-orbit.json"); done
  "$load" --url "ws://127.0.0.1:$port/ws" --dataset flow --sessions 9 --duration "$duration" "${scripts[@]}" \
    --json "$work/load-resize.json" >"$work/load-resize.txt" 2>&1 || {
    echo "load.sh: apbr-load failed: $(tail -3 "$work/load-resize.txt")" >&2
    exit 1
  }
  cpu1="$(cpu_ticks "$server_pid")"
  stop_server
  python3 - "$work/load-resize.json" "$cpu0" "$cpu1" "$ticks" <<'PY'
import json, sys
report = json.load(open(sys.argv[1]))
cpu = (float(sys.argv[3]) - float(sys.argv[2])) / float(sys.argv[4])
sessions = report["per_session"]
fmt = lambda v: "-" if v is None else f"{v:.0f}"
print()
print("| sessions | role | frames (each) | p99 ms (max) | longest gap s (max) | errors |")
print("|---:|---|---|---:|---:|---:|")
for role, group in (("resizing", sessions[:1]), ("orbiting", sessions[1:])):
    frames = ", ".join(str(s["frames"]) for s in group)
    p99 = [s["latency"]["p99_ms"] for s in group if s["latency"]["p99_ms"] is not None]
    print(f"| {len(group)} | {role} | {frames} | {fmt(max(p99) if p99 else None)} | "
          f"{max(s['longest_gap_s'] for s in group):.2f} | {sum(s['errors'] for s in group)} |")
print(f"\nserver CPU over the run: {cpu:.1f} s")
PY
  echo "load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
  exit 0
fi

echo "date: $(date -u '+%Y-%m-%d %H:%M UTC'); host: $(nproc) cores; load average: $(cut -d' ' -f1-3 /proc/loadavg)"
echo "frames: 128x128 (the load-*.json mix), ${duration} s per level; server: --gpu-budget-mb 2048 --session-budget-mb 32 --max-sessions 64"
echo
echo "| sessions | admitted | frames | aggregate fps | per-session fps min..max | Jain fairness | p50 ms | p99 ms | longest gap s | errors | refusals | server CPU (cores) | server RSS MiB (max) | max budget use |"
echo "|---:|---:|---:|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
gl=""
for n in $levels; do
  log="$work/server-$n.log"
  "$server" --port 0 --data-root "$work/roots" --gpu-budget-mb 2048 --session-budget-mb 32 --max-sessions 64 --max-sessions-per-address 64 \
    --log-level info >"$work/server-$n.out" 2>"$log" &
  server_pid=$!
  for _ in $(seq 100); do
    grep -q "listening on" "$work/server-$n.out" 2>/dev/null && break
    sleep 0.1
  done
  port="$(sed -n 's#^listening on http://.*:\([0-9]*\)/$#\1#p' "$work/server-$n.out")"
  [[ -n "$port" ]] || { echo "load.sh: the server did not start (log: $(tail -3 "$log"))" >&2; exit 1; }
  cpu0="$(cpu_ticks "$server_pid")"
  t0="$(date +%s.%N)"
  rss_max=0
  "$load" --url "ws://127.0.0.1:$port/ws" --dataset flow --sessions "$n" --duration "$duration" \
    --json "$work/load-$n.json" >"$work/load-$n.txt" 2>&1 &
  load_pid=$!
  while kill -0 "$load_pid" 2>/dev/null; do
    rss="$(rss_kib "$server_pid")"
    (( rss > rss_max )) && rss_max=$rss
    sleep 0.5
  done
  wait "$load_pid" || { echo "load.sh: apbr-load failed: $(tail -3 "$work/load-$n.txt")" >&2; exit 1; }
  t1="$(date +%s.%N)"
  cpu1="$(cpu_ticks "$server_pid")"
  [[ -n "$gl" ]] || gl="$(sed -n 's/.*GL renderer \(.*\)$/\1/p' "$log" | head -1)"
  stop_server
  python3 - "$work/load-$n.json" "$n" "$cpu0" "$cpu1" "$ticks" "$t0" "$t1" "$rss_max" <<'PY'
import json, sys
report = json.load(open(sys.argv[1]))
n, cpu0, cpu1, ticks, t0, t1, rss = sys.argv[2], *map(float, sys.argv[3:9])
t, m = report["total"], report["metrics"]
admitted = report["sessions_requested"] - t["refusals"]
fmt = lambda v: "-" if v is None else f"{v:.1f}"
cores = (cpu1 - cpu0) / ticks / (t1 - t0)
print(f"| {n} | {admitted} | {t['frames']} | {t['aggregate_fps']:.2f} | {t['fps_min']:.2f}..{t['fps_max']:.2f} | "
      f"{t['fairness_jain']:.3f} | {fmt(t['latency']['p50_ms'])} | {fmt(t['latency']['p99_ms'])} | "
      f"{t['longest_gap_s']:.2f} | {t['errors']} | {t['refusals']} | {cores:.2f} | {rss / 1024:.0f} | "
      f"{100 * m['max_budget_use']:.1f}% |")
PY
done
echo
echo "GL renderer: ${gl:-unknown}; load average after: $(cut -d' ' -f1-3 /proc/loadavg)"
