#!/usr/bin/env bash
# Installs the system packages edgetrace builds and runs with, if any is missing. Idempotent:
# a second run installs nothing and touches no package list.
set -euo pipefail

packages=(libopencv-dev clang libclang-dev protobuf-compiler pkg-config fonts-dejavu-core python3-venv chromium chromium-driver)
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -eq 0 ]; then
  exit 0
fi
sudo=""
if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
echo "installing: ${missing[*]}"
$sudo apt-get update -qq
DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${missing[@]}"

if ! command -v cargo >/dev/null 2>&1; then
  echo "cargo is not on PATH: install Rust (https://rustup.rs) and run this again" >&2
  exit 1
fi
