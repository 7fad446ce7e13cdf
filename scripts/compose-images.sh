#!/usr/bin/env bash
# Builds, offline (no image registry), the three images the compose test runs, each cached by
# tag so that a second run only rebuilds what changed:
#
# - edgetrace-base:bookworm-<n>  a Debian bookworm root file system from Debian's packages
#   (mmdebstrap, piped into `docker import`); built once.
# - edgetrace-zenohd:1.10.2      the real router (scripts/install-zenohd.sh) on top of the base;
#   built once.
# - edgetrace:ci                 the base plus target/release/edgetrace as `make test` built it,
#   with every shared library it loads (its ldd closure, the pyrealsense2 shim included) under
#   /opt/edgetrace/lib, run as the user uid 10001 that owns the keys. Docker's layer cache makes
#   a rebuild with the same binary instant.
#
# Prints nothing on stdout but the three tags, one a line (base, router, runtime).
set -euo pipefail
cd "$(dirname "$0")/.."

zenohd_version=1.10.2
# Bump the suffix when the package set changes.
base_tag="edgetrace-base:bookworm-1"
router_tag="edgetrace-zenohd:$zenohd_version"
runtime_tag="edgetrace:ci"
binary="${EDGETRACE_BINARY:-target/release/edgetrace}"

log() { echo "compose-images: $*" >&2; }
has_image() { docker image inspect "$1" >/dev/null 2>&1; }

if [ ! -x "$binary" ]; then
  log "$binary is missing: build it first (cargo build --release --workspace)"
  exit 1
fi

# 1. The base.
if ! has_image "$base_tag"; then
  if ! command -v mmdebstrap >/dev/null 2>&1; then
    log "installing mmdebstrap"
    sudo=""; if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi
    $sudo apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends mmdebstrap
  fi
  log "building $base_tag with mmdebstrap (once)"
  start=$(date +%s)
  mmdebstrap --quiet --variant=minbase --include=ca-certificates,fonts-dejavu-core \
    --aptopt='Acquire::Retries "3"' --customize-hook='rm -rf "$1"/var/lib/apt/lists/*' \
    bookworm - | docker import -c 'CMD ["/bin/bash"]' - "$base_tag" >/dev/null
  log "$base_tag built in $(( $(date +%s) - start )) s"
fi

# 2. The runtime: the binary and its ldd closure, glibc excepted (the base has the same one).
ctx=$(mktemp -d)
trap 'rm -rf "$ctx"' EXIT
mkdir -p "$ctx/lib"
cp "$binary" "$ctx/edgetrace"
missing=$(ldd "$binary" | awk '/not found/ {print $1}')
if [ -n "$missing" ]; then
  log "$binary needs libraries this host does not have: $missing"
  exit 1
fi
ldd "$binary" | awk '$2 == "=>" && $3 ~ /^\// {print $1, $3}' | while read -r name path; do
  case "$name" in
    libc.so.*|libm.so.*|libdl.so.*|libpthread.so.*|librt.so.*|libresolv.so.*|ld-linux*) continue ;;
  esac
  cp -L "$path" "$ctx/lib/$name"
done
docker build -q -t "$runtime_tag" --build-arg BASE="$base_tag" \
  -f deploy/ci/edgetrace.Dockerfile "$ctx" >/dev/null
docker run --rm "$runtime_tag" --help >/dev/null || {
  log "$runtime_tag: 'edgetrace --help' failed in the container"
  exit 1
}
# The keys are given to uid 10001 (`edgetrace certs --key-owner 10001`, mode 0600): the image's
# user must be that one, or no service can read its key.
uid=$(docker run --rm --entrypoint id "$runtime_tag" -u)
if [ "$uid" != 10001 ]; then
  log "$runtime_tag runs as uid $uid, not 10001 (deploy/ci/edgetrace.Dockerfile)"
  exit 1
fi
log "$runtime_tag built ($(du -sh "$ctx" | cut -f1) of binary and libraries)"
rm -rf "$ctx"; trap - EXIT

# 3. The router.
zenohd=$(bash scripts/install-zenohd.sh)
if ! has_image "$router_tag"; then
  ctx=$(mktemp -d)
  trap 'rm -rf "$ctx"' EXIT
  cp "$zenohd" "$ctx/zenohd"
  docker build -q -t "$router_tag" --build-arg BASE="$base_tag" \
    -f deploy/ci/zenohd.Dockerfile "$ctx" >/dev/null
  rm -rf "$ctx"; trap - EXIT
  log "$router_tag built"
fi

echo "$base_tag"
echo "$router_tag"
echo "$runtime_tag"
