#!/usr/bin/env bash
# Installs the real Zenoh router, `cargo install zenohd --version 1.10.2 --locked`, into
# $EDGETRACE_ZENOHD_ROOT (default ~/.cache/edgetrace/zenohd), unless the binary there already
# reports that version (~6 min on 2 cores, once). Used by the compose images and by the ROS 2
# topology tests (tests/driver_ros2.rs). Prints the binary's path.
set -euo pipefail

zenohd_version=1.10.2
zenohd_root="${EDGETRACE_ZENOHD_ROOT:-$HOME/.cache/edgetrace/zenohd}"
zenohd="$zenohd_root/bin/zenohd"
if ! "$zenohd" --version 2>/dev/null | grep -q "v$zenohd_version\b\|$zenohd_version"; then
  echo "install-zenohd: cargo install zenohd $zenohd_version into $zenohd_root (once; ~6 min on 2 cores)" >&2
  CARGO_TARGET_DIR="$zenohd_root/target" cargo install zenohd --version "$zenohd_version" \
    --locked --root "$zenohd_root" >&2
fi
echo "$zenohd"
