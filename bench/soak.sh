#!/usr/bin/env bash
# Soak test (issue 9): apbr-load with many sessions for a long time, bad messages mixed in
# (apbr-load --malformed-rate), against one apbr-server. Every SAMPLE seconds the server's VmRSS,
# threads and open files (/proc) and its /metrics (sessions, GPU budget used and total, errors,
# frames) go into samples.csv. At the end bench/soak_report.py writes summary.md (RSS at start,
# after warm-up and at the end with its slope per hour, frames, fps, latency, longest gap,
# errors unexpected and expected, budget) and soak.png (RSS and sessions over time) into the
# results folder, and this script prints where.
#
#   bench/soak.sh [--sessions 32] [--duration 1800] [--malformed-rate 0.5] [--seed 1]
#                 [--sample 10] [--out DIR] [--build DIR] [--work DIR]
#
# Builds nothing: the binaries come from --build (default build/release). The store (a small
# two-step scene, as bench/load.sh makes) is made once in --work (default BUILD/soak-work) and
# reused. Exits non-zero if the server died, any unexpected error happened, a session stopped
# rendering, or the GPU budget was exceeded.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
sessions=32
duration=1800
rate=0.5
seed=1
sample=10
out=""
build="$here/build/release"
work=""
usage() { sed -n '2,16p' "$0" | sed 's/^# \{0,1\}//' >&2; exit "$1"; }
while [[ $# -gt 0 ]]; do
  case "$1" in
    --sessions) sessions="$2"; shift 2 ;;
    --duration) duration="$2"; shift 2 ;;
    --malformed-rate) rate="$2"; shift 2 ;;
    --seed) seed="$2"; shift 2 ;;
    --sample) sample="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --build) build="$2"; shift 2 ;;
    --work) work="$2"; shift 2 ;;
    -h|--help) usage 0 ;;
    *) echo "soak.sh: unknown argument '$1'" >&2; usage 2 ;;
  esac
done
[[ -d "$build" ]] || { echo "soak.sh: no build directory $build" >&2; exit 1; }
build="$(cd "$build" && pwd)"
out="${out:-$build/bench-results/soak}"
work="${work:-$build/soak-work}"
server="$build/server/apbr-server"
load="$build/tools/apbr-load/apbr-load"
apbr="$build/tools/apbr/apbr"
for program in "$server" "$load" "$apbr"; do
  [[ -x "$program" ]] || { echo "soak.sh: $program is not built" >&2; exit 1; }
done
mkdir -p "$out" "$work/roots"
rm -f "$out"/samples.csv "$out"/load.json "$out"/load.txt "$out"/summary.md "$out"/soak.png "$out"/server.log

if [[ ! -f "$work/roots/flow.zarr/.complete" ]]; then
  rm -rf "$work/roots/flow.zarr"
  "$apbr" synth --out "$work/roots/flow.zarr" --dims 96,48,48 --steps 2 >/dev/null
  touch "$work/roots/flow.zarr/.complete"
fi

# Room for every session: the per-address limit exists only in servers that have it.
server_args=(--port 0 --data-root "$work/roots" --gpu-budget-mb 2048 --session-budget-mb 32 --max-sessions 64
             --log-level info)
if "$server" --help 2>/dev/null | grep -q -- '--max-sessions-per-address'; then
  server_args+=(--max-sessions-per-address 64)
fi

server_pid=""
load_pid=""
cleanup() {
  if [[ -n "$load_pid" ]]; then kill "$load_pid" 2>/dev/null || true; fi
  if [[ -n "$server_pid" ]]; then
    kill "$server_pid" 2>/dev/null || true
    wait "$server_pid" 2>/dev/null || true
  fi
}
trap cleanup EXIT

"$server" "${server_args[@]}" >"$out/server.out" 2>"$out/server.log" &
server_pid=$!
for _ in $(seq 300); do
  grep -q "listening on" "$out/server.out" 2>/dev/null && break
  kill -0 "$server_pid" 2>/dev/null || break
  sleep 0.1
done
port="$(sed -n 's#^listening on http://.*:\([0-9]*\)/$#\1#p' "$out/server.out")"
[[ -n "$port" ]] || { echo "soak.sh: the server did not start (log: $(tail -3 "$out/server.log"))" >&2; exit 1; }

started="$(date -u '+%Y-%m-%d %H:%M:%S UTC')"
load_start="$(cut -d' ' -f1-3 /proc/loadavg)"
command=(bench/soak.sh --sessions "$sessions" --duration "$duration" --malformed-rate "$rate" --seed "$seed")
echo "soak.sh: server pid $server_pid on port $port; $sessions sessions for $duration s, $rate bad messages/s each;" \
     "started $started, load average $load_start; results in $out"

metric() { awk -v name="$1" '$1 == name {print $2; found = 1} END {if (!found) print ""}' <<<"$2"; }
proc_field() { awk -v key="$1:" '$1 == key {print $2}' "/proc/$server_pid/status" 2>/dev/null; }
t0="$(date +%s.%N)"
echo "phase,t_s,rss_kib,threads,open_files,sessions,budget_used_bytes,budget_bytes,errors_total,frames_sent_total,frames_dropped_total,load1" \
  >"$out/samples.csv"
take_sample() {
  local phase="$1" now rss threads files text
  now="$(date +%s.%N)"
  rss="$(proc_field VmRSS)"
  threads="$(proc_field Threads)"
  files="$(ls "/proc/$server_pid/fd" 2>/dev/null | wc -l)"
  text="$(curl -s --max-time 5 "http://127.0.0.1:$port/metrics" || true)"
  echo "$phase,$(awk -v a="$now" -v b="$t0" 'BEGIN {printf "%.1f", a - b}'),$rss,$threads,$files,$(metric apbr_sessions "$text")," \
       "$(metric apbr_gpu_budget_used_bytes "$text"),$(metric apbr_gpu_budget_bytes "$text"),$(metric apbr_errors_total "$text")," \
       "$(metric apbr_frames_sent_total "$text"),$(metric apbr_frames_dropped_total "$text"),$(cut -d' ' -f1 /proc/loadavg)" |
    tr -d ' ' >>"$out/samples.csv"
}
take_sample idle # the server before any session: RSS at start

"$load" --url "ws://127.0.0.1:$port/ws" --dataset flow --sessions "$sessions" --duration "$duration" \
  --malformed-rate "$rate" --seed "$seed" --metrics-interval 1 --json "$out/load.json" >"$out/load.txt" 2>&1 &
load_pid=$!
server_died=0
next="$(awk -v a="$(date +%s.%N)" -v s="$sample" 'BEGIN {printf "%.3f", a + s}')"
while kill -0 "$load_pid" 2>/dev/null; do
  if ! kill -0 "$server_pid" 2>/dev/null; then
    server_died=1
    break
  fi
  if awk -v a="$(date +%s.%N)" -v b="$next" 'BEGIN {exit !(a >= b)}'; then
    take_sample load
    next="$(awk -v a="$next" -v s="$sample" 'BEGIN {printf "%.3f", a + s}')"
  fi
  sleep 0.5
done
load_rc=0
wait "$load_pid" || load_rc=$?
load_pid=""
kill -0 "$server_pid" 2>/dev/null || server_died=1
[[ $server_died == 1 ]] || take_sample after # after the sessions have ended: what the server gives back
ended="$(date -u '+%Y-%m-%d %H:%M:%S UTC')"
load_end="$(cut -d' ' -f1-3 /proc/loadavg)"
server_rc=""
if [[ $server_died == 1 ]]; then
  wait "$server_pid" 2>/dev/null && server_rc=0 || server_rc=$?
  server_pid=""
fi
gl="$(sed -n 's/.*GL renderer \(.*\)$/\1/p' "$out/server.log" | head -1)"

report_rc=0
/usr/bin/python3 "$here/bench/soak_report.py" "$out" \
  --command "${command[*]}" --started "$started" --ended "$ended" --load-start "$load_start" --load-end "$load_end" \
  --gl "${gl:-unknown}" --host "$(nproc) cores, $(awk '/MemTotal/ {printf "%.0f GiB", $2 / 1048576}' /proc/meminfo)" \
  --server-died "$server_died" --server-rc "$server_rc" --load-rc "$load_rc" --malformed-rate "$rate" || report_rc=$?
echo "soak.sh: results in $out (summary.md, samples.csv, soak.png, load.json, load.txt, server.log)"
exit "$report_rc"
