#!/usr/bin/env bash
# Bit-identity check for refactors: two builds of `apbr` must make the same stores and render the
# same images.
#
#   tools/check-image-identity.sh OLD_APBR NEW_APBR [OUT_DIR]
#
# Each binary makes the same small stores (a synthetic scene; with the real data in
# ../shared/data, or $APBR_SHARED_DATA, also the brain ch2 + aal, the nucleon and the CT head
# NRRDs and two ocean steps), and the stores and what the commands printed (timings left out) are
# compared byte for byte. Then both binaries render a fixed list of requests from OLD's stores
# to EXR (reference; I-PBR stochastic and expected; O-PBR; dataset meshes and a --mesh; two
# fields; several sizes; GPU renderers on --gpu software, llvmpipe, which is deterministic for a
# fixed seed) and OLD's `apbr compare A B --json` compares each pair. Where OpenImageIO's idiff is
# installed, all channels (depth included) are compared too; `apbr compare` looks at RGBA only.
#
# Prints one line per store and per request; exits 0 only if every store and every image pair is
# identical (max_error 0), 1 otherwise, 2 on a usage error. Files and logs stay in OUT_DIR
# (default: a new folder under /tmp, printed at the end).
set -euo pipefail

usage() { sed -n '2,18p' "${BASH_SOURCE[0]}" | sed 's/^# \{0,1\}//' >&2; exit "$1"; }
[[ $# -ge 1 && ( $1 == -h || $1 == --help ) ]] && usage 0
[[ $# -eq 2 || $# -eq 3 ]] || usage 2
for binary in "$1" "$2"; do
  [[ -x "$binary" && ! -d "$binary" ]] || { echo "check-image-identity.sh: $binary is not an executable" >&2; exit 2; }
done
old="$(realpath "$1")"
new="$(realpath "$2")"
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
data="${APBR_SHARED_DATA:-$root/../shared/data}"
out="${3:-$(mktemp -d /tmp/apbr-identity.XXXXXX)}"
mkdir -p "$out"
out="$(realpath "$out")"
rm -rf "$out/old" "$out/new" "$out/logs"
mkdir -p "$out/old/stores" "$out/new/stores" "$out/logs"

failures=0
checked=0
report() { # STATUS NAME DETAIL
  printf '%-9s %-34s %s\n' "$1" "$2" "$3"
  checked=$((checked + 1))
  [[ $1 == identical ]] || failures=$((failures + 1))
}

# ------------------------------------------------------------------ stores
# Made inside each side's stores/ with relative names, so that the printed paths agree.
# name|command after the binary (split on spaces; no argument holds one).
stores=("flow|synth --out flow.zarr --dims 64,32,32 --steps 2")
brain="$data/brain"
if [[ -f $brain/ch2.nii.gz && -f $brain/aal.nii.gz ]]; then
  stores+=("brain|convert --out brain.zarr --field ch2 $brain/ch2.nii.gz --field aal $brain/aal.nii.gz")
fi
if [[ -f $data/nucleon/nucleon.nrrd ]]; then
  stores+=("nucleon|convert --out nucleon.zarr $data/nucleon/nucleon.nrrd")
fi
if [[ -f $data/headsq/quarter.nhdr ]]; then
  stores+=("headsq|convert --out headsq.zarr $data/headsq/quarter.nhdr")
fi
if [[ -f $data/ocean/ocean_temp_t00.nhdr && -f $data/ocean/ocean_temp_t01.nhdr ]]; then
  stores+=("ocean|convert --out ocean.zarr --field temperature $data/ocean/ocean_temp_t00.nhdr $data/ocean/ocean_temp_t01.nhdr --axis-positions z:0,0.1,0.2,0.3,0.5,0.75,1,1.25,1.5,2,2.5,3,4,5,6,7,8,9,10")
fi
[[ ${#stores[@]} -gt 1 ]] || echo "note: no real data in $data; the synthetic scene only"

# Timings ("in 0.14 s (17.4 MB/s)") differ between runs; everything else printed must not.
without_timings() { sed -E 's/ in [0-9.]+ s \([0-9.]+ [A-Za-z]+\/s\)//' "$1"; }

made=()
for entry in "${stores[@]}"; do
  name="${entry%%|*}"
  read -r -a command <<<"${entry#*|}"
  ok=1
  for side in old new; do
    binary="$old"; [[ $side == new ]] && binary="$new"
    if ! (cd "$out/$side/stores" && "$binary" "${command[@]}") >"$out/logs/$side.store.$name.log" 2>&1; then
      ok=0
      report FAILED "store $name" "$side binary failed: $out/logs/$side.store.$name.log"
      break
    fi
  done
  [[ $ok == 1 ]] || continue
  made+=("$name")
  if ! diff -r -q "$out/old/stores/$name.zarr" "$out/new/stores/$name.zarr" >"$out/logs/diff.store.$name" 2>&1; then
    report DIFFERS "store $name" "$(wc -l <"$out/logs/diff.store.$name") files differ: $out/logs/diff.store.$name"
  elif ! diff <(without_timings "$out/logs/old.store.$name.log") <(without_timings "$out/logs/new.store.$name.log") \
         >"$out/logs/diff.output.$name"; then
    report DIFFERS "store $name" "same files, different messages: $out/logs/diff.output.$name"
  else
    report identical "store $name" "$(find "$out/old/stores/$name.zarr" -type f | wc -l) files, same messages"
  fi
done
has_store() { local s; for s in "${made[@]}"; do [[ $s == "$1" ]] && return 0; done; return 1; }

# ------------------------------------------------------------------ requests
# name|store|render options (split on spaces). The GPU renderers run on llvmpipe (--gpu software)
# so that both binaries use the same, deterministic device.
gpu="--gpu software"
requests=(
  "flow.reference|flow|--renderer reference --size 96x96"
  "flow.reference.step1.no-meshes|flow|--renderer reference --step 1 --no-meshes --size 96x96"
  "flow.reference.64x40.no-shading|flow|--renderer reference --size 64x40 --no-shading"
  "flow.ipbr.stochastic|flow|--renderer ipbr --estimator stochastic --ensembles 4 --seed 3 --size 96x96 $gpu"
  "flow.ipbr.expected|flow|--renderer ipbr --estimator expected --ensembles 4 --size 96x96 $gpu"
  "flow.opbr|flow|--renderer opbr --lr 4 --seed 5 --size 96x96 $gpu"
  "flow.opbr.step1|flow|--renderer opbr --lr 4 --seed 5 --step 1 --size 80x64 $gpu"
)
mesh="$brain/simplify_brain.obj"
brain_tf="--tf mri-brain --tf atlas-labels"
if has_store brain && [[ -f $mesh ]]; then
  requests+=(
    "brain.reference.mesh|brain|--renderer reference $brain_tf --mesh $mesh --size 96x96"
    "brain.ipbr.stochastic.mesh|brain|--renderer ipbr --ensembles 4 --seed 3 $brain_tf --mesh $mesh --size 96x96 $gpu"
  )
fi
if has_store brain; then
  requests+=(
    "brain.ipbr.expected|brain|--renderer ipbr --estimator expected --ensembles 4 $brain_tf --size 96x96 $gpu"
    "brain.opbr|brain|--renderer opbr --lr 4 --seed 5 $brain_tf --size 96x96 $gpu"
  )
fi
has_store nucleon && requests+=("nucleon.reference|nucleon|--renderer reference --size 96x96")
if has_store headsq; then
  requests+=(
    "headsq.reference|headsq|--renderer reference --size 96x96"
    "headsq.ipbr.expected|headsq|--renderer ipbr --estimator expected --ensembles 4 --size 96x96 $gpu"
  )
fi
has_store ocean && requests+=("ocean.reference.step1|ocean|--renderer reference --step 1 --tf ocean-temperature --size 96x96")

idiff="$(command -v idiff || true)"
value() { sed -n "s/.*\"$1\": *\([^,]*\),*$/\1/p" "$2"; } # one number of compare's JSON
for entry in "${requests[@]}"; do
  IFS='|' read -r name store options <<<"$entry"
  has_store "$store" || continue
  read -r -a args <<<"$options"
  rendered=1
  for side in old new; do
    binary="$old"; [[ $side == new ]] && binary="$new"
    if ! "$binary" render --dataset "$out/old/stores/$store.zarr" "${args[@]}" --out "$out/$side/$name.exr" \
         >"$out/logs/$side.$name.log" 2>&1; then
      report FAILED "$name" "$side binary failed: $out/logs/$side.$name.log"
      rendered=0
      break
    fi
  done
  [[ $rendered == 1 ]] || continue
  json="$out/logs/compare.$name.json"
  if ! "$old" compare "$out/old/$name.exr" "$out/new/$name.exr" --json >"$json" 2>&1; then
    report FAILED "$name" "apbr compare failed: $json"
    continue
  fi
  max_error="$(value max_error "$json")"
  detail="max_error $max_error rmse $(value rmse "$json") differing_pixels $(value differing_pixels "$json")"
  if [[ $max_error != 0.0 && $max_error != 0 ]]; then
    report DIFFERS "$name" "$detail"
  elif [[ -n $idiff ]] && ! "$idiff" -q -fail 0 -warn 0 "$out/old/$name.exr" "$out/new/$name.exr" \
                              >"$out/logs/idiff.$name" 2>&1; then
    report DIFFERS "$name" "$detail; other channels (depth) differ: $out/logs/idiff.$name"
  else
    report identical "$name" "$detail${idiff:+, all channels equal}"
  fi
done

echo "old: $old"
echo "new: $new"
echo "files: $out"
if [[ $failures -gt 0 ]]; then
  echo "$failures of $checked checks not identical"
  exit 1
fi
echo "all $checked checks identical"
