#!/usr/bin/env bash
# Seed-scale run (issue 15, item 4; not in CI): the synthetic blood-flow scene at the seed's size
# (apbr synth --dims 3072,640,640 --steps 8), served by apbr-server on the CPU back end with a
# 2 GiB host brick cache and a 1 GiB GPU budget a session, driven by apbr-client, one session a
# phase of bench/seed-scale/*.json in order at 512x512 (a keeper session holds the cache open):
# zoomed out (the opened view), a zoom into the middle of the vessel, an orbit, playback over the
# steps, a TF change. Every second the
# server's VmRSS, its bytes read (rchar of /proc/PID/io: the store is read with pread), its CPU
# time and /metrics (GPU budget used and total, brick cache bytes) go into samples.csv. Then,
# with the server stopped, apbr render draws the level-0 reference and the level-0 and LOD frames
# of four of the views for the error (apbr compare). bench/seed_scale_report.py writes
# summary.md: per phase and per --lod setting the first-frame time from a cold cache, frame
# times, bytes read against what the chosen levels need, RSS, budget use; then the error table
# and the issue's targets.
#
#   bench/seed_scale.sh [--store DIR] [--dims 3072,640,640] [--steps 8] [--port 0]
#                       [--lod on|off|both|none] [--cap 300] [--out DIR] [--build DIR]
#                       [--ensembles 16] [--no-error] [--particle-cache-mb N]
#
# --store: the data root holding flow.zarr (default /tmp/seed-scale/roots); a store there of the
# same dims and steps made by this script is reused, another one is refused (remove it or name
# another folder). --lod none: only the error renders. Free disk space is checked before synthesis. --lod off serves level 0 only:
# I-PBR does not fit the budget, so frames are O-PBR from level 0 (minutes per step at the seed
# size); it runs only the zoomed-out and orbit phases, each command capped at --cap seconds
# (its frame timeout: a capped phase ends the session and the table says so). Builds nothing:
# apbr, apbr-server and apbr-client come from --build (default build/release). Results go to
# --out (default BUILD/bench-results/seed-scale-DIMS-STEPS). --particle-cache-mb: the server's
# per-session O-PBR particle cache (default: the server's, 128 MiB). It matters to O-PBR
# playback only (at the seed size about 196 MB of sets a step at level 2, Lr 2): where the
# zoomed-out step's bricks fit the budget, playback draws I-PBR from the host brick cache.
set -euo pipefail
here="$(cd "$(dirname "$0")/.." && pwd)"
roots="/tmp/seed-scale/roots"
dims="3072,640,640"
steps=8
port=0
lod="both"
cap=300
out=""
build="$here/build/release"
ensembles=16
do_error=1
particle_cache_mb=""
usage() { sed -n '2,30p' "$0" | sed 's/^# \{0,1\}//' >&2; exit "$1"; }
while [[ $# -gt 0 ]]; do
  case "$1" in
    --store) roots="$2"; shift 2 ;;
    --dims) dims="$2"; shift 2 ;;
    --steps) steps="$2"; shift 2 ;;
    --port) port="$2"; shift 2 ;;
    --lod) lod="$2"; shift 2 ;;
    --cap) cap="$2"; shift 2 ;;
    --out) out="$2"; shift 2 ;;
    --build) build="$2"; shift 2 ;;
    --ensembles) ensembles="$2"; shift 2 ;;
    --no-error) do_error=0; shift ;;
    --particle-cache-mb) particle_cache_mb="$2"; shift 2 ;;
    -h|--help) usage 0 ;;
    *) echo "seed_scale.sh: unknown argument '$1'" >&2; usage 2 ;;
  esac
done
[[ "$lod" =~ ^(on|off|both|none)$ ]] || { echo "seed_scale.sh: --lod must be on, off, both or none" >&2; exit 2; }
[[ "$dims" =~ ^[0-9]+,[0-9]+,[0-9]+$ ]] || { echo "seed_scale.sh: --dims must be X,Y,Z" >&2; exit 2; }
[[ "$steps" =~ ^[1-9][0-9]*$ ]] || { echo "seed_scale.sh: --steps must be a positive integer" >&2; exit 2; }
[[ -d "$build" ]] || { echo "seed_scale.sh: no build directory $build" >&2; exit 1; }
build="$(cd "$build" && pwd)"
server="$build/server/apbr-server"
client="$build/tools/apbr-client/apbr-client"
apbr="$build/tools/apbr/apbr"
for program in "$server" "$client" "$apbr"; do
  [[ -x "$program" ]] || { echo "seed_scale.sh: $program is not built" >&2; exit 1; }
done
out="${out:-$build/bench-results/seed-scale-${dims//,/x}-$steps}"
mkdir -p "$out" "$roots"
out="$(cd "$out" && pwd)"
roots="$(cd "$roots" && pwd)"
store="$roots/flow.zarr"
report="/usr/bin/python3 $here/bench/seed_scale_report.py"
IFS=, read -r dx dy dz <<<"$dims"

# --- the store: reuse one of the same dims and steps, else synthesise after a disk check --------
store_matches() {
  [[ -f "$store/.complete" ]] || return 1
  if /usr/bin/python3 - "$store" "$dx" "$dy" "$dz" <<'PY'
import json, sys, os
store, x, y, z = sys.argv[1], *map(int, sys.argv[2:5])
sys.exit(0 if json.load(open(os.path.join(store, ".zattrs")))["apbr"]["grid"]["dims"] == [x, y, z] else 1)
PY
  then :; else return 1; fi
  [[ "$("$apbr" info "$store" | awk '$1 == "steps" {print $2}')" == "$steps" ]]
}
if store_matches; then
  echo "seed_scale.sh: reusing $store ($dims, $steps steps)"
elif [[ -e "$store" ]]; then
  echo "seed_scale.sh: $store exists but is not a complete $dims x $steps store made by this script;" \
       "remove it or give another --store" >&2
  exit 1
else
  # Measured: 518 MB on disk per step of 3072x640x640 (two uint8 fields, LZ4, the level pyramid):
  # 0.41 bytes a voxel. Ask for 1.5 times that plus 1 GiB of room.
  need_mb=$(( (dx * dy * dz / 1000000) * steps * 41 / 100 * 3 / 2 + 1024 ))
  free_mb=$(df -Pm "$roots" | awk 'NR == 2 {print $4}')
  echo "seed_scale.sh: disk: $free_mb MB free in $roots, about $need_mb MB wanted for $dims x $steps steps"
  if (( free_mb < need_mb )); then
    echo "seed_scale.sh: refusing to synthesise: $free_mb MB free in $roots, $need_mb MB needed" >&2
    exit 1
  fi
  /usr/bin/time -f "%e s wall, %U s user, %S s system, %M KB max RSS" -o "$out/synth.time" \
    "$apbr" synth --out "$store" --dims "$dims" --steps "$steps" >"$out/synth.out"
  touch "$store/.complete"
  echo "seed_scale.sh: synthesised $store: $(cat "$out/synth.time")"
fi
store_bytes=$(du -sb "$store" | cut -f1)

# --- the server and the sampler ---------------------------------------------------------------
server_pid=""
sampler_pid=""
client_pid=""
keeper_pid=""
stop_all() {
  if [[ -n "$keeper_pid" ]]; then kill "$keeper_pid" 2>/dev/null || true; wait "$keeper_pid" 2>/dev/null || true; fi
  if [[ -n "$client_pid" ]]; then kill "$client_pid" 2>/dev/null || true; wait "$client_pid" 2>/dev/null || true; fi
  if [[ -n "$sampler_pid" ]]; then kill "$sampler_pid" 2>/dev/null || true; wait "$sampler_pid" 2>/dev/null || true; fi
  if [[ -n "$server_pid" ]]; then kill "$server_pid" 2>/dev/null || true; wait "$server_pid" 2>/dev/null || true; fi
  client_pid="" keeper_pid="" sampler_pid="" server_pid=""
}
trap stop_all EXIT
trap 'exit 130' INT TERM

metric() { awk -v name="$1" '$1 == name {print $2; found = 1} END {if (!found) print ""}' <<<"$2"; }
sampler() { # $1: server pid, $2: port, $3: csv
  echo "epoch,rss_kib,rchar,read_bytes,cpu_ticks,budget_used_bytes,budget_bytes,brick_cache_bytes,load1" >"$3"
  while kill -0 "$1" 2>/dev/null; do
    local text rss io
    text="$(curl -s --max-time 2 "http://127.0.0.1:$2/metrics" || true)"
    rss="$(awk '$1 == "VmRSS:" {print $2}' "/proc/$1/status" 2>/dev/null || true)"
    io="$(awk '$1 == "rchar:" {r = $2} $1 == "read_bytes:" {b = $2} END {print r "," b}' "/proc/$1/io" 2>/dev/null || true)"
    echo "$(date +%s.%N),$rss,$io,$(awk '{print $14 + $15}' "/proc/$1/stat" 2>/dev/null || true)," \
         "$(metric apbr_gpu_budget_used_bytes "$text"),$(metric apbr_gpu_budget_bytes "$text")," \
         "$(metric apbr_brick_cache_bytes "$text"),$(cut -d' ' -f1 /proc/loadavg)" | tr -d ' ' >>"$3"
    sleep 1
  done
}

host="$(nproc) cores, $(awk '/MemTotal/ {printf "%.0f GiB", $2 / 1048576}' /proc/meminfo), $(uname -m)"
load_start="$(cut -d' ' -f1-3 /proc/loadavg)"
echo "seed_scale.sh: $(date -u '+%Y-%m-%d %H:%M UTC'); $host; load average $load_start; results in $out"

session_json() { # $1: file, then mode t0 t1 rc error command
  /usr/bin/python3 - "$@" <<'PY'
import json, sys
path, mode, t0, t1, rc, err, command = sys.argv[1:]
json.dump({"lod": mode, "client_start_epoch": float(t0), "wall_s": float(t1) - float(t0), "client_rc": int(rc),
           "client_error": err if int(rc) else "", "command": command}, open(path, "w"))
PY
}

# One setting: a server, then one apbr-client session per phase, in order. A keeper session
# (64x64, silent) joins once the first phase has its first frame and stays to the end, so that
# the dataset, and with it the brick cache, stays open between the phases' sessions (an open
# dataset lives while a session views it). Each session has a 1 GiB budget (the server's total is
# 2 GiB so that the keeper's share never shrinks the measured session's); the keeper's use is a
# few MB, and the budget figures are the server's total use, keeper included. A phase whose session fails (a server error, a capped command)
# keeps its frames so far and the next phase goes on.
run_lod() { # $1: on | off
  local mode="$1" dir="$out/lod-$1" phases
  rm -rf "$dir"
  mkdir -p "$dir"
  if [[ "$mode" == on ]]; then
    phases=("$here"/bench/seed-scale/[1-5]-*.json)
  else
    phases=("$here/bench/seed-scale/1-zoomed-out.json" "$here/bench/seed-scale/3-orbit.json")
  fi
  "$server" --port "$port" --data-root "$roots" --backend cpu --brick-cache-mb 2048 --gpu-budget-mb 2048 \
    --session-budget-mb 1024 --max-sessions 2 --max-sessions-per-address 2 --idle-timeout-s 7200 \
    --lod "$([[ $mode == on ]] && echo true || echo false)" --log-level info \
    ${particle_cache_mb:+--particle-cache-mb "$particle_cache_mb"} \
    >"$dir/server.out" 2>"$dir/server.log" &
  server_pid=$!
  local p=""
  for _ in $(seq 300); do
    grep -q "listening on" "$dir/server.out" 2>/dev/null && break
    kill -0 "$server_pid" 2>/dev/null || break
    sleep 0.1
  done
  p="$(sed -n 's#^listening on http://.*:\([0-9]*\)/$#\1#p' "$dir/server.out")"
  [[ -n "$p" ]] || { echo "seed_scale.sh: the server did not start (log: $(tail -3 "$dir/server.log"))" >&2; exit 1; }
  sampler "$server_pid" "$p" "$dir/samples.csv" &
  sampler_pid=$!
  sleep 1.5 # an idle sample or two before the sessions
  local cpu0 t_start phase name pdir t0 t1 rc
  keeper_pid=""
  cpu0="$(awk '{print $14 + $15}' "/proc/$server_pid/stat")"
  t_start="$(date +%s.%N)"
  echo '{"viewport": {"width": 64, "height": 64}, "frame_timeout_seconds": 3600, "commands": [{"type": "wait", "seconds": 3600}]}' >"$dir/keeper.json"
  for phase in "${phases[@]}"; do
    name="$(basename "$phase" .json)"
    pdir="$dir/$name"
    mkdir -p "$pdir"
    $report script --out "$pdir/script.json" --phases-out "$pdir/phases.json" --timeout "$cap" "$phase"
    rc=0
    t0="$(date +%s.%N)"
    "$client" --url "ws://127.0.0.1:$p/ws" --dataset flow --script "$pdir/script.json" --out "$pdir/frames" \
      --save png >"$pdir/client.out" 2>"$pdir/client.err" &
    client_pid=$!
    if [[ -z "$keeper_pid" ]]; then
      while kill -0 "$client_pid" 2>/dev/null && (( $( { wc -l <"$pdir/frames/frames.csv"; } 2>/dev/null || echo 0) < 2 )); do
        sleep 0.2
      done
      "$client" --url "ws://127.0.0.1:$p/ws" --dataset flow --script "$dir/keeper.json" --out "$dir/keeper" \
        --save none >"$dir/keeper.out" 2>"$dir/keeper.err" &
      keeper_pid=$!
    fi
    wait "$client_pid" || rc=$?
    client_pid=""
    t1="$(date +%s.%N)"
    session_json "$pdir/run.json" "$mode" "$t0" "$t1" "$rc" "$(tail -1 "$pdir/client.err" 2>/dev/null)" \
      "apbr-client --script $name"
    echo "seed_scale.sh: --lod $mode, $name: client exit $rc, $(cat "$pdir/client.out" 2>/dev/null)$(
      [[ $rc == 0 ]] || tail -1 "$pdir/client.err")"
  done
  local cpu1 t_end
  t_end="$(date +%s.%N)"
  cpu1="$(awk '{print $14 + $15}' "/proc/$server_pid/stat" 2>/dev/null || echo "$cpu0")"
  local keeper_alive=0
  [[ -n "$keeper_pid" ]] && kill -0 "$keeper_pid" 2>/dev/null && keeper_alive=1
  sleep 1.5
  stop_all
  /usr/bin/python3 - "$dir/run.json" "$mode" "$t_start" "$t_end" "$cpu0" "$cpu1" "$(getconf CLK_TCK)" "$keeper_alive" \
    "$(tail -1 "$dir/keeper.err" 2>/dev/null)" "bench/seed_scale.sh --dims $dims --steps $steps --lod $mode --cap $cap" \
    "$(basename -a "${phases[@]}" | sed 's/\.json$//' | tr '\n' ' ')" <<'PY'
import json, sys
path, mode, t0, t1, c0, c1, tck, keeper, kerr, command, phases = sys.argv[1:]
json.dump({"lod": mode, "wall_s": float(t1) - float(t0), "server_cpu_s": (float(c1) - float(c0)) / float(tck),
           "clk_tck": int(tck), "keeper_alive": keeper == "1", "keeper_error": kerr, "command": command,
           "phases": phases.split()}, open(path, "w"))
PY
}

runs=()
if [[ "$lod" == on || "$lod" == both ]]; then run_lod on; runs+=(--run "$out/lod-on"); fi
if [[ "$lod" == off || "$lod" == both ]]; then run_lod off; runs+=(--run "$out/lod-off"); fi

# --- the error of each view against level 0 (server stopped: the CPU is the renders') ---------
errors="$out/errors"
if [[ $do_error == 1 ]]; then
  rm -rf "$errors"
  mkdir -p "$errors"
  $report views --store "$store" --out "$errors" >"$errors/views.txt"
  # The level-0 frames are references, not the server's: a budget that holds level 0 of a step
  # (3 GB of bricks at the seed size); the LOD frame has the server's 1 GiB.
  common=(--dataset "$store" --renderer ipbr --backend cpu --size 512x512 --cache-mb 2048 --ensembles "$ensembles")
  level0=(--budget-mb 16384 --lod off)
  while read -r view camera tfs; do
    tf=()
    [[ "$tfs" == - ]] || read -r -a tf <<<"--tf $tfs"
    base="$errors/$view"
    "$apbr" render "${common[@]}" --camera "$camera" "${tf[@]}" "${level0[@]}" --estimator expected --seed 2 \
      --out "$base.ref.exr" >/dev/null 2>"$base.ref.log" || true
    "$apbr" render "${common[@]}" --camera "$camera" "${tf[@]}" "${level0[@]}" --seed 1 \
      --out "$base.l0.exr" >/dev/null 2>"$base.l0.log" || true
    "$apbr" render "${common[@]}" --camera "$camera" "${tf[@]}" --budget-mb 1024 --lod on --seed 1 \
      --out "$base.lod.exr" >/dev/null 2>"$base.lod.log" || true
    "$apbr" compare "$base.ref.exr" "$base.l0.exr" --json >"$base.l0.cmp.json" 2>/dev/null || true
    "$apbr" compare "$base.ref.exr" "$base.lod.exr" --json >"$base.lod.cmp.json" 2>/dev/null || true
    echo "seed_scale.sh: error of view $view: $(tr -d '\n' <"$base.lod.log" | head -c 200)"
  done <"$errors/views.txt"
  # The level O-PBR plays from (zoomed out, LOD on): what playback needs.
  "$apbr" render --dataset "$store" --renderer opbr --backend cpu --size 512x512 --cache-mb 2048 --budget-mb 1024 \
    --lr 2 --lod on --seed 1 --out "$errors/zoomed-out.opbr.exr" >/dev/null 2>"$errors/zoomed-out.opbr.log" || true
fi

(( ${#runs[@]} )) || runs=(--run "")
$report report --store "$store" "${runs[@]}" --errors "$([[ $do_error == 1 ]] && echo "$errors")" \
  --out "$out/summary.md" --steps "$steps" --dims "$dims" --ensembles "$ensembles" --host "$host" \
  --load-start "$load_start" --load-end "$(cut -d' ' -f1-3 /proc/loadavg)" --store-bytes "$store_bytes"
echo "seed_scale.sh: results in $out (summary.md, lod-*/frames.csv, samples.csv, server.log, errors/)"
