#!/usr/bin/env bash
# Installs every Debian package the project builds, tests and runs with.
# Idempotent: when everything is present it only checks (a few seconds) and exits.
# Usage: deploy/install-deps.sh [--runtime-only]
set -euo pipefail

build_packages=(
  build-essential cmake ninja-build pkg-config git
  libboost-dev libboost-system-dev
  libglm-dev nlohmann-json3-dev libcli11-dev libspdlog-dev libfmt-dev
  libopenimageio-dev openimageio-tools libturbojpeg0-dev
  libblosc-dev zlib1g-dev libhdf5-dev libnifti2-dev
  libassimp-dev libembree-dev libtbb-dev
  libepoxy-dev libegl-dev libgl-dev libegl-mesa0 libgl1-mesa-dri libgbm1
  libgtest-dev libgmock-dev libbenchmark-dev
  python3 python3-numpy python3-zarr python3-numcodecs python3-nibabel
  python3-matplotlib python3-scipy python3-jsonschema
)

missing=()
for p in "${build_packages[@]}"; do
  if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q 'install ok installed'; then
    missing+=("$p")
  fi
done

if [ ${#missing[@]} -eq 0 ]; then
  echo "install-deps: all ${#build_packages[@]} Debian packages present"
  exit 0
fi

echo "install-deps: installing ${#missing[@]} packages: ${missing[*]}"
SUDO=""
if [ "$(id -u)" -ne 0 ]; then SUDO="sudo"; fi
export DEBIAN_FRONTEND=noninteractive
$SUDO apt-get update -qq
$SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "install-deps: done"
