#!/usr/bin/env bash
# Installs the system packages edgetrace builds and runs with, if any is missing, then makes
# librealsense2 available to the build (scripts/librealsense-shim.sh: a system install, or a
# shim over the pyrealsense2 wheel). Idempotent: a second run installs nothing and touches no
# package list.
set -euo pipefail

# libusb and libudev: what librealsense2 (and the pyrealsense2 wheel) loads at run time.
# docker-compose and mmdebstrap: the compose test (scripts/compose-test.sh) and its offline images.
# iproute2: the ROS 2 topology tests give the robot a network namespace (`ip netns`).
packages=(libopencv-dev clang libclang-dev protobuf-compiler pkg-config fonts-dejavu-core python3-venv chromium chromium-driver libusb-1.0-0 libudev1 docker-compose mmdebstrap iproute2)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  sudo=""
  if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
  echo "installing: ${missing[*]}"
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"
fi

bash "$(dirname "$0")/librealsense-shim.sh"

if ! command -v cargo >/dev/null 2>&1; then
  echo "cargo is not on PATH: install Rust (https://rustup.rs) and run this again" >&2
  exit 1
fi
