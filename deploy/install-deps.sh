#!/usr/bin/env bash
# Installs every Debian package the project builds, tests and runs with.
# Idempotent: when everything is present it only checks (a few seconds) and exits.
# Usage: deploy/install-deps.sh [--build-only] [--peers] [--image-tools]
#   --build-only: only what compiles apbr-server and apbr without tests, benchmarks or the web
#   client (cmake -DAPBR_BUILD_TESTS=OFF -DAPBR_BUILD_BENCH=OFF -DAPBR_WEB_CLIENT=OFF): the
#   container image's build stage (deploy/Dockerfile). No browser, fuzzing, Python or test tools.
#   --peers: also the comparison peers the benchmarks run against (VTK 9.1 for Python and a
#   virtual X server for it: bench/peer_vtk.sh); not needed to build, test or run the project.
#   --image-tools: also what deploy/image-smoke.sh builds and runs the container image with
#   (podman, and debootstrap for a base image where no image registry is reachable).
set -euo pipefail

peers=0
build_only=0
image_tools=0
for arg in "$@"; do
  case "$arg" in
    --peers) peers=1 ;;
    --build-only) build_only=1 ;;
    --image-tools) image_tools=1 ;;
    *) echo "install-deps: unknown option '$arg' (known: --build-only, --peers, --image-tools)" >&2; exit 2 ;;
  esac
done

# What compiles the server and the tools (the libraries they link, and their headers).
compile_packages=(
  build-essential cmake ninja-build pkg-config
  libboost-dev libboost-system-dev libssl-dev
  libglm-dev nlohmann-json3-dev libcli11-dev libspdlog-dev libfmt-dev
  libopenimageio-dev libturbojpeg0-dev
  libblosc-dev libdeflate-dev zlib1g-dev libhdf5-dev libnifti2-dev
  libassimp-dev libembree-dev libtbb-dev libhwy-dev
  libepoxy-dev libegl-dev libgl-dev
)

build_packages=(
  build-essential cmake ninja-build pkg-config git
  libboost-dev libboost-system-dev libssl-dev openssl
  libglm-dev nlohmann-json3-dev libcli11-dev libspdlog-dev libfmt-dev
  libopenimageio-dev openimageio-tools libturbojpeg0-dev
  libblosc-dev libdeflate-dev zlib1g-dev libhdf5-dev libnifti2-dev
  libassimp-dev libembree-dev libtbb-dev libhwy-dev
  libepoxy-dev libegl-dev libgl-dev libegl-mesa0 libgl1-mesa-dri libgbm1
  libgtest-dev libgmock-dev libbenchmark-dev
  python3 python3-numpy python3-zarr python3-numcodecs python3-nibabel
  python3-matplotlib python3-scipy python3-jsonschema
  nodejs chromium
)
# npm is its own Debian package, but nodejs from NodeSource bundles npm and conflicts with it.
command -v npm >/dev/null 2>&1 || build_packages+=(npm)

# tests/deploy (manifest schemas) and tests/fuzz (clang's libFuzzer runtime).
build_packages+=(python3-kubernetes python3-yaml clang libclang-rt-14-dev)
# client-python: the package's dependencies, and its tests (pytest; OpenImageIO's bindings read
# apbr render's float images, cjpeg encodes as the server does, venv + pip install the package).
build_packages+=(python3-websockets python3-pil python3-pytest python3-openimageio libjpeg-turbo-progs python3-venv python3-pip)

if [ "$peers" = 1 ]; then build_packages+=(python3-vtk9 xvfb xauth); fi
if [ "$build_only" = 1 ]; then build_packages=("${compile_packages[@]}"); fi
# podman with its rootful defaults (crun, netavark, slirp4netns, fuse-overlayfs come as its
# dependencies or recommends on Debian 12); debootstrap makes the Debian 12 base where no registry
# serves debian:12; uidmap for the user namespaces podman sets up.
if [ "$image_tools" = 1 ]; then build_packages+=(podman runc debootstrap uidmap); fi

missing=()
for p in "${build_packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed'; then
    missing+=("$p")
  fi
done

# tests/deploy lints deploy/Dockerfile with an npm tool (installed below).
# APBR_TEST_TOOLS=0 (the container's build stage) skips it.
test_tools="${APBR_TEST_TOOLS:-1}"
if [ "$build_only" = 1 ]; then test_tools=0; fi

SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#build_packages[@]} Debian packages present"
else
  echo "install-deps: installing ${#missing[@]} packages: ${missing[*]}"
  export DEBIAN_FRONTEND=noninteractive
  $SUDO apt-get update -qq
  $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
  echo "install-deps: done"
fi

# npm tools for the tests, pinned, in a folder of their own (tests/CMakeLists.txt:
# APBR_TEST_TOOLS_DIR); fetched once, then only checked.
if [ "$test_tools" != 0 ]; then
  tools_dir="${APBR_TEST_TOOLS_DIR:-/opt/apbr/test-tools}"
  npm_tools=(dockerfile-utils@0.16.3)
  if [ ! -x "$tools_dir/node_modules/.bin/dockerfile-utils" ]; then
    echo "install-deps: installing npm test tools into $tools_dir: ${npm_tools[*]}"
    $SUDO mkdir -p "$tools_dir"
    $SUDO npm install --prefix "$tools_dir" --no-audit --no-fund --loglevel=error "${npm_tools[@]}" >/dev/null
  fi
fi
