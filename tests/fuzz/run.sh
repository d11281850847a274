#!/usr/bin/env bash
# Builds the libFuzzer targets with clang (build-fuzz/, APBR_FUZZ=ON) and runs each for SECONDS
# (default 60), one after another, starting from its committed seed corpus.
#   tests/fuzz/run.sh [SECONDS] [TARGET...]     targets: protocol transfer_function camera
#                                              zarray zattrs nrrd nifti (default: all)
# New inputs go to $APBR_FUZZ_WORK (default build-fuzz/fuzz-work/<target>), never into the
# committed corpus; a crash, leak or timeout leaves its input beside it as
# <target>-crash-*/-leak-*/-timeout-*/-oom-* and the script exits 1 after the other targets have
# run. A fixed finding's input belongs in tests/fuzz/corpus/<target>/ (ctest replays it). Each run's final statistics are
# printed for bench/RESULTS.md.
set -euo pipefail
cd "$(dirname "$0")/../.."
seconds="${1:-60}"
shift || true
all=(protocol transfer_function camera zarray zattrs nrrd nifti)
targets=("$@")
[ ${#targets[@]} -eq 0 ] && targets=("${all[@]}")

build="${APBR_FUZZ_BUILD:-build-fuzz}"
if [ ! -f "$build/CMakeCache.txt" ]; then
  launcher=()
  if command -v ccache >/dev/null; then
    launcher=(-DCMAKE_C_COMPILER_LAUNCHER=ccache -DCMAKE_CXX_COMPILER_LAUNCHER=ccache)
  fi
  cmake -S . -B "$build" -G Ninja -DCMAKE_BUILD_TYPE=RelWithDebInfo -DCMAKE_C_COMPILER=clang \
        -DCMAKE_CXX_COMPILER=clang++ -DAPBR_FUZZ=ON "${launcher[@]}" >/dev/null
fi
cmake --build "$build" --target "${targets[@]/#/fuzz_}"

work="${APBR_FUZZ_WORK:-$build/fuzz-work}"
# Leaks are findings too; UBSan stops at the first report so libFuzzer keeps the input.
export ASAN_OPTIONS="${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1}"
export UBSAN_OPTIONS="${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}"
failed=()
for target in "${targets[@]}"; do
  mkdir -p "$work/$target" "$work/tmp-$target"
  echo "== fuzz_$target: $seconds s"
  # -max_len 64 kB: headers and messages are far smaller; -rss_limit_mb bounds a runaway
  # allocation as a finding instead of the machine's problem; -timeout 10 s per input.
  if ! TMPDIR="$work/tmp-$target" "$build/tests/fuzz/fuzz_$target" -max_total_time="$seconds" -max_len=65536 -rss_limit_mb=2048 \
        -timeout=10 -print_final_stats=1 -artifact_prefix="$work/$target-" \
        "$work/$target" "tests/fuzz/corpus/$target" 2>"$work/$target.log"; then
    failed+=("$target")
    echo "   FINDING: see $work/$target.log and $work/$target-{crash,leak,timeout,oom}-*"
  fi
  rm -rf "$work/tmp-$target"
  grep -E '^stat::(number_of_executed_units|average_exec_per_sec|new_units_added|peak_rss_mb)' "$work/$target.log" |
    awk '!seen[$0]++ { print "   " $0 }' || true
  grep -E '^(#[0-9]+ +DONE|INFO: Done)|cov: [0-9]+ ft: [0-9]+' "$work/$target.log" | tail -1 | sed 's/^/   /' || true
done
if [ ${#failed[@]} -gt 0 ]; then
  echo "fuzz: findings in ${failed[*]}"
  exit 1
fi
echo "fuzz: ${#targets[@]} targets, no findings"
