#!/usr/bin/env bash
# Builds the server image from deploy/Dockerfile for real and proves that it serves: /healthz, the
# web client's page and one rendered WebSocket frame, then prints the image's size and the times.
# Not run by the tests or CI (the build compiles the whole project: a quarter of an hour on two
# cores); deploy/README.md and bench/RESULTS.md keep its last figures.
#
# Usage: deploy/image-smoke.sh [--engine docker|podman] [--tag TAG] [--port PORT] [--keep]
#        deploy/image-smoke.sh --checks-only URL    (the checks alone, against a running server)
#   --engine: the container engine (default: docker if its daemon answers, else podman)
#   --tag:    the image built and tested (default localhost/apbr-server:smoke)
#   --port:   the loopback port the server is reached on (default 18080)
#   --keep:   keep the work folder (build log, exported filesystem) instead of removing it
#   --checks-only: no build and no start: /healthz, the page and a frame of the server at URL
# Needs root for podman's default storage, for debootstrap and for the chroot fallback;
# deploy/install-deps.sh --image-tools installs podman, runc and debootstrap. The client side is
# the project's client-python (websockets, numpy, Pillow: deploy/install-deps.sh).
#
# Where the engine cannot do all of it, the script goes on in a documented way and says so:
# - Base images: when the Dockerfile's Debian 12 bases are neither present nor pullable (no image
#   registry reachable), it makes them with debootstrap from the Debian mirror this machine's apt
#   uses, imports the result and tags it as the Dockerfile names it: debian:12, and debian:12-slim
#   as the same system less documentation, manual pages and translations (the official slim
#   image's dpkg exclusions). The host's local certificate authorities (/usr/local/share/
#   ca-certificates) go into them, so that the build reaches npm's registry where the host does.
# - Podman in a sandbox: crun refuses cgroups in hybrid mode and setrlimit raises beyond the
#   sandbox's limits; the script then tries runc with the open-file and process limits set to the
#   host's own (4096 processes, far above the server's threads).
# - Starting the container: where no engine option starts one, the image's filesystem is
#   exported and its entrypoint run in a chroot as the image's user, with the image's
#   environment and working folder (host network, so bound to 127.0.0.1 instead of 0.0.0.0).
set -euo pipefail
cd "$(dirname "$0")/.."

engine=""
tag="localhost/apbr-server:smoke"
port=18080
keep=0
checks_only=""
while [ $# -gt 0 ]; do
  case "$1" in
  --engine) engine="$2"; shift 2 ;;
  --tag) tag="$2"; shift 2 ;;
  --port) port="$2"; shift 2 ;;
  --keep) keep=1; shift ;;
  --checks-only) checks_only="$2"; shift 2 ;;
  *) echo "image-smoke: unknown option '$1' (known: --engine, --tag, --port, --keep, --checks-only)" >&2; exit 2 ;;
  esac
done

# Debian's Python, which deploy/install-deps.sh gives client-python's packages (as tests/ uses it).
python=/usr/bin/python3
log() { echo "image-smoke: $*"; }
fail() { echo "image-smoke: FAIL: $*" >&2; exit 1; }
# Seconds since the epoch with a tenth, for the phase times.
now() { date +%s.%N; }
since() { "$python" -c "import sys; print(f'{float(sys.argv[2]) - float(sys.argv[1]):.1f}')" "$1" "$(now)"; }

work="$(mktemp -d /tmp/apbr-image-smoke.XXXXXX)"
container=""
mounts=()
server_pid=""
cleanup() {
  set +e
  if [ -n "$server_pid" ]; then kill "$server_pid" 2>/dev/null; wait "$server_pid" 2>/dev/null; fi
  if [ -n "$container" ]; then "$engine" rm -f "$container" >/dev/null 2>&1; fi
  for ((i = ${#mounts[@]} - 1; i >= 0; i--)); do umount -l "${mounts[$i]}" 2>/dev/null; done
  if [ "$keep" = 1 ]; then log "work folder kept: $work"; else rm -rf "$work"; fi
}
trap cleanup EXIT

# --- what a user reaches: the page, its script and one rendered frame (base_url set) ---------
server_log() { :; }
check_server() {
  t0="$(now)"
  page="$(curl -fsS "$base_url/")" || fail "GET / failed"
  grep -qi '<html' <<<"$page" || fail "GET / is not the client's page"
  script="$(grep -oE '<script[^>]* src="[^"]+"' <<<"$page" | head -n 1 | sed -E 's/.* src="([^"]+)"/\1/')"
  [ -n "$script" ] || fail "the client's page names no script"
  script_bytes="$(curl -fsS "$base_url/${script#/}" | wc -c)" || fail "the page's script $script did not load"
  [ "$script_bytes" -gt 0 ] || fail "the page's script $script is empty"
  log "client page: $(wc -c <<<"$page") bytes, its script $script $script_bytes bytes"

  PYTHONPATH=client-python/src "$python" - "ws://${base_url#http://}/ws" <<'EOF' || { server_log >&2; fail "no WebSocket frame (server log above)"; }
import sys
from apbr_client import Session

with Session(sys.argv[1], viewport=(96, 64), timeout=120, auto_reconnect=False, client="image-smoke") as session:
    names = session.dataset_names
    if not names:
        sys.exit("image-smoke: FAIL: the server lists no dataset")
    session.open(names[0])
    image, header = session.frame()
    # A moving view's frames may come at a reduced scale of the viewport (the first one does):
    # the decoded image must be what the header says, at the viewport's shape or a fraction of it.
    if image.shape != (header.height, header.width, 3):
        sys.exit(f"image-smoke: FAIL: decoded {image.shape}, the header says {header.width}x{header.height}")
    if not (0 < header.width <= 96 and header.width * 64 == header.height * 96):
        sys.exit(f"image-smoke: FAIL: a {header.width}x{header.height} frame for a 96x64 viewport")
    if int(image.max()) == int(image.min()):
        sys.exit("image-smoke: FAIL: the frame is one flat colour")
    print(f"image-smoke: WebSocket frame {header.frame} of '{names[0]}': {header.width}x{header.height}"
          f" {header.codec} by {header.renderer}, render {header.render_ms:.0f} ms,"
          f" values {int(image.min())}..{int(image.max())}")
EOF
  log "checks done in $(since "$t0") s"
}

if [ -n "$checks_only" ]; then
  base_url="${checks_only%/}"
  curl -fsS -o /dev/null "$base_url/healthz" || fail "$base_url/healthz does not answer"
  check_server
  log "PASS: checks of $base_url"
  exit 0
fi

# --- the engine ----------------------------------------------------------------------------
if [ -z "$engine" ]; then
  if command -v docker >/dev/null 2>&1 && docker info >/dev/null 2>&1; then engine=docker
  elif command -v podman >/dev/null 2>&1 && podman info >/dev/null 2>&1; then engine=podman
  else fail "neither docker (with a daemon) nor podman works here (deploy/install-deps.sh --image-tools installs podman)"
  fi
fi
case "$engine" in docker | podman) ;; *) fail "--engine must be docker or podman" ;; esac
"$engine" info >/dev/null 2>&1 || fail "'$engine info' fails"
log "engine: $engine ($("$engine" --version))"
# docker resolves debian:12 to docker.io/library/debian:12 itself; podman's short-name aliases do
# the same, so imported bases get the fully qualified name that a pull would have given.
qualified() { if [ "$engine" = podman ] && [[ "$1" != */* ]]; then echo "docker.io/library/$1"; else echo "$1"; fi; }
have_image() { "$engine" image inspect "$1" >/dev/null 2>&1; }

# --- the base images -----------------------------------------------------------------------
mapfile -t bases < <(awk 'toupper($1) == "FROM" { print $2 }' deploy/Dockerfile | sort -u)
# The Debian mirror of this machine's apt (one-line or deb822 sources), for debootstrap.
debian_mirror() {
  local uri
  uri="$(grep -hoE '(deb|URIs:) +https?://[^ ]+/debian/?( |$)' /etc/apt/sources.list /etc/apt/sources.list.d/*.list \
           /etc/apt/sources.list.d/*.sources 2>/dev/null | head -n 1 | awk '{ print $2 }' || true)"
  echo "${uri:-http://deb.debian.org/debian}"
}
# Debian 12 minbase (what the official image is made from) in $work/rootfs, once.
make_debian_rootfs() {
  [ -d "$work/rootfs" ] && return
  command -v debootstrap >/dev/null 2>&1 || fail "no registry serves the base images and debootstrap is missing (deploy/install-deps.sh --image-tools)"
  local mirror
  mirror="$(debian_mirror)"
  log "bases: debootstrap bookworm (minbase) from $mirror"
  nice -n 10 debootstrap --variant=minbase bookworm "$work/rootfs" "$mirror" >"$work/debootstrap.log" 2>&1 \
    || { tail -n 20 "$work/debootstrap.log" >&2; fail "debootstrap failed (log above)"; }
  # The sources an official image carries: the release, its updates and the security archive.
  rm -f "$work/rootfs/etc/apt/sources.list"
  cat >"$work/rootfs/etc/apt/sources.list.d/debian.sources" <<EOF
Types: deb
URIs: $mirror
Suites: bookworm bookworm-updates
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg

Types: deb
URIs: ${mirror%/}-security
Suites: bookworm-security
Components: main
Signed-By: /usr/share/keyrings/debian-archive-keyring.gpg
EOF
  # Certificate authorities this machine adds to Debian's (a TLS-inspecting proxy's, say) go into
  # the made base too: a stage that installs ca-certificates then trusts them, as the host does,
  # and npm reaches its registry through the same proxy. A pulled base never gets them.
  if compgen -G "/usr/local/share/ca-certificates/*.crt" >/dev/null; then
    mkdir -p "$work/rootfs/usr/local/share/ca-certificates"
    cp /usr/local/share/ca-certificates/*.crt "$work/rootfs/usr/local/share/ca-certificates/"
    log "bases: with this machine's local certificate authorities: $(cd /usr/local/share/ca-certificates && echo *.crt)"
  fi
  chroot "$work/rootfs" apt-get clean
  rm -rf "$work/rootfs/var/lib/apt/lists/"* "$work/rootfs/var/log/"*.log "$work/rootfs/var/cache/apt/"*.bin
}
import_rootfs() { # folder, image name
  tar -C "$1" --numeric-owner -cf "$work/base.tar" .
  "$engine" import --change 'CMD ["bash"]' "$work/base.tar" "$(qualified "$2")" >"$work/import.log" 2>&1 \
    || { cat "$work/import.log" >&2; fail "'$engine import' of $2 failed"; }
  rm -f "$work/base.tar"
}
make_base() { # image name
  make_debian_rootfs
  case "$1" in
  debian:12) import_rootfs "$work/rootfs" "$1" ;;
  debian:12-slim)
    rm -rf "$work/slim"
    cp -a "$work/rootfs" "$work/slim"
    # dpkg keeps these out of every later install too, as in the official slim image.
    cat >"$work/slim/etc/dpkg/dpkg.cfg.d/slim" <<'EOF'
path-exclude /usr/share/doc/*
path-include /usr/share/doc/*/copyright
path-exclude /usr/share/man/*
path-exclude /usr/share/groff/*
path-exclude /usr/share/info/*
path-exclude /usr/share/lintian/*
path-exclude /usr/share/linda/*
path-exclude /usr/share/locale/*
EOF
    find "$work/slim/usr/share/doc" -mindepth 1 -not -name copyright -not -type d -delete
    rm -rf "$work/slim/usr/share/man/"* "$work/slim/usr/share/groff/"* "$work/slim/usr/share/info/"* \
           "$work/slim/usr/share/lintian/"* "$work/slim/usr/share/linda/"* "$work/slim/usr/share/locale/"*
    import_rootfs "$work/slim" "$1"
    ;;
  *) fail "base image '$1' is not pullable and only debian:12 and debian:12-slim can be made here" ;;
  esac
}
t0="$(now)"
for base in "${bases[@]}"; do
  if have_image "$(qualified "$base")"; then
    log "base $base: present"
  elif timeout 120 "$engine" pull -q "$base" >/dev/null 2>&1; then
    log "base $base: pulled"
  else
    log "base $base: no registry serves it; made with debootstrap"
    make_base "$base"
  fi
done
log "bases ready in $(since "$t0") s"
rm -rf "$work/rootfs" "$work/slim"

# --- what starts a container here ------------------------------------------------------------
base_image="$(qualified "${bases[0]}")"
global=()
limits=()
run_mode=chroot
if "$engine" run --rm "$base_image" true >/dev/null 2>&1; then
  run_mode=container
elif [ "$engine" = podman ] && command -v runc >/dev/null 2>&1; then
  nofile="$(ulimit -Hn)"
  [ "$nofile" = unlimited ] && nofile=1048576
  candidate=(--ulimit "nofile=$nofile:$nofile" --ulimit nproc=4096:4096)
  if podman --runtime runc run --rm "${candidate[@]}" "$base_image" true >/dev/null 2>&1; then
    global=(--runtime runc)
    limits=("${candidate[@]}")
    run_mode=container
  fi
fi
build_options=()
if [ "$engine" = podman ]; then
  # Without a runtime that starts containers, buildah's chroot isolation still runs the RUN steps.
  if [ "$run_mode" = container ]; then build_options=("${limits[@]}"); else build_options=(--isolation chroot); fi
else
  build_options=(--progress plain)
fi
log "containers: $run_mode ${global[*]} ${limits[*]}"

# --- the build context as the engine sees it ------------------------------------------------
# An image of nothing but the context (COPY . honours the ignore file as the real build's does).
printf 'FROM scratch\nCOPY . /context/\n' >"$work/Context.Dockerfile"
"$engine" "${global[@]}" build -q -f "$work/Context.Dockerfile" -t localhost/apbr-context:smoke . >/dev/null
context_cid="$("$engine" create localhost/apbr-context:smoke /none)"
"$engine" export "$context_cid" | tar -tvf - >"$work/context.list"
"$engine" rm "$context_cid" >/dev/null
"$engine" rmi localhost/apbr-context:smoke >/dev/null
context_bytes="$(awk '$1 !~ /^d/ { s += $3 } END { print s + 0 }' "$work/context.list")"
context_files="$(awk '$1 !~ /^d/' "$work/context.list" | wc -l)"
context_mb="$("$python" -c "print(f'{$context_bytes / 1e6:.1f}')")"
log "build context: $context_mb MB in $context_files files"
if grep -qE ' (\./)?context/(\.git|build[^/]*|client-web/node_modules)/' "$work/context.list"; then
  fail "the build context holds .git, build or node_modules: .dockerignore is not applied"
fi
"$python" -c "import sys; sys.exit(0 if $context_bytes < 20e6 else 1)" || fail "build context $context_mb MB, over 20 MB"

# --- the image -----------------------------------------------------------------------------
log "building $tag (log: $work/build.log)"
t0="$(now)"
if ! /usr/bin/time -f '%U %S' -o "$work/build.cpu" nice -n 10 \
     "$engine" "${global[@]}" build "${build_options[@]}" -f deploy/Dockerfile -t "$tag" . >"$work/build.log" 2>&1; then
  tail -n 40 "$work/build.log" >&2
  keep=1
  fail "the image build failed (log above; $work/build.log)"
fi
build_s="$(since "$t0")"
build_cpu="$(awk '{ printf "%.0f", $1 + $2 }' "$work/build.cpu")"
image_bytes="$("$engine" image inspect --format '{{.Size}}' "$tag")"
image_mb="$("$python" -c "print(f'{$image_bytes / 1e6:.0f}')")"
user="$("$engine" image inspect --format '{{.Config.User}}' "$tag")"
log "built in $build_s s (CPU of the engine's process tree: $build_cpu s); image $image_mb MB; user $user"
[ "$user" = "10001:10001" ] || fail "the image runs as '$user', not 10001:10001"

# --- start it ------------------------------------------------------------------------------
t0="$(now)"
if [ "$run_mode" = container ]; then
  container="apbr-smoke-$$"
  "$engine" "${global[@]}" run -d --name "$container" "${limits[@]}" -p "127.0.0.1:$port:8080" "$tag" >/dev/null \
    || fail "'$engine run' could not start the image"
  server_log() { "$engine" logs "$container" 2>&1 | tail -n 30; }
  server_alive() { [ "$("$engine" inspect --format '{{.State.Running}}' "$container" 2>/dev/null)" = true ]; }
else
  root="$work/root"
  mkdir -p "$root"
  export_cid="$("$engine" create "$tag")"
  "$engine" export "$export_cid" | tar -C "$root" --numeric-owner -xf -
  "$engine" rm "$export_cid" >/dev/null
  for m in proc dev tmp; do mkdir -p "$root/$m"; done
  mount -t proc proc "$root/proc" && mounts+=("$root/proc")
  mount --rbind /dev "$root/dev" && mounts+=("$root/dev")
  mount -t tmpfs tmpfs "$root/tmp" && mounts+=("$root/tmp")
  # The image's entrypoint, command, environment and working folder, on the host's network: so
  # the address it binds is the loopback one and the port the one asked for.
  mapfile -d '' -t launch < <("$engine" image inspect --format '{{json .Config}}' "$tag" | "$python" -c '
import json, sys
config, port = json.load(sys.stdin), sys.argv[1]
argv = (config.get("Entrypoint") or []) + (config.get("Cmd") or [])
if "--bind" in argv: argv[argv.index("--bind") + 1] = "127.0.0.1"
else: argv += ["--bind", "127.0.0.1"]
argv += ["--port", port]
words = ["--chdir=" + (config.get("WorkingDir") or "/")] + (config.get("Env") or []) + argv
sys.stdout.write("".join(w + "\0" for w in words))' "$port")
  chroot --userspec="$user" "$root" /usr/bin/env -i "${launch[@]}" >"$work/server.log" 2>&1 &
  server_pid=$!
  server_log() { tail -n 30 "$work/server.log"; }
  server_alive() { kill -0 "$server_pid" 2>/dev/null; }
fi
base_url="http://127.0.0.1:$port"
for _ in $(seq 1 240); do
  if curl -fsS -o /dev/null "$base_url/healthz" 2>/dev/null; then break; fi
  server_alive || { server_log >&2; fail "the server stopped before it answered (log above)"; }
  sleep 0.5
done
healthz="$(curl -fsS "$base_url/healthz")" || { server_log >&2; fail "/healthz did not answer within 120 s"; }
log "started ($run_mode) and healthy in $(since "$t0") s: /healthz says $healthz"
check_server

server_alive || fail "the server stopped during the checks"
log "PASS: engine $engine, $run_mode, context $context_mb MB, build $build_s s, image $image_mb MB"
