#!/usr/bin/env bash
# Makes librealsense2 available to the build (the camera's `realsense` source, realsense-sys finds
# it with pkg-config as `realsense2`). Idempotent: a second run changes nothing.
#
# - A system install (Intel's librealsense2-dev, or one built from source) that pkg-config finds
#   is used as it is.
# - Else, where apt offers librealsense2-dev, that is installed.
# - Else (Debian bookworm has no librealsense package) a shim over the pyrealsense2 wheel, whose
#   extension module exports librealsense's whole C API (rs2_*): the wheel goes into the tools'
#   venv (as scripts/install-python-tools.sh makes it), $shim/lib gets librealsense2.so and a
#   link under the module's SONAME, both pointing at the module, plus links to the libpython the
#   module's symbols need, and a realsense2.pc naming them goes where pkg-config looks
#   (/usr/local/lib/pkgconfig). Its `edgetrace_shim` and `python_link` variables tell the camera
#   crate's build script to link that libpython into the binaries (so they load it by
#   themselves, no LD_PRELOAD) and to give them an rpath to $shim/lib.
#
# EDGETRACE_VENV, EDGETRACE_REALSENSE_SHIM and EDGETRACE_REALSENSE_PC_DIR (a folder pkg-config
# searches, e.g. one on PKG_CONFIG_PATH) move the venv, the shim and the .pc.
set -euo pipefail

venv="${EDGETRACE_VENV:-$HOME/.cache/edgetrace/venv}"
shim="${EDGETRACE_REALSENSE_SHIM:-$HOME/.cache/edgetrace/realsense2}"
pc_dir="${EDGETRACE_REALSENSE_PC_DIR:-/usr/local/lib/pkgconfig}"
sudo=""
if [ "$(id -u)" -ne 0 ]; then sudo="sudo"; fi

# A realsense2 that pkg-config finds and that is not this shim is a system install.
if pkg-config --exists realsense2 2>/dev/null && [ -z "$(pkg-config --variable=edgetrace_shim realsense2)" ]; then
  exit 0
fi
# One installed after the shim, further down pkg-config's path, replaces it.
IFS=: read -r -a pc_path <<< "${PKG_CONFIG_PATH:+$PKG_CONFIG_PATH:}$(pkg-config --variable pc_path pkg-config)"
for dir in "${pc_path[@]}"; do
  if [ "$dir" != "$pc_dir" ] && [ -f "$dir/realsense2.pc" ] && ! grep -q '^edgetrace_shim=' "$dir/realsense2.pc"; then
    if [ -f "$pc_dir/realsense2.pc" ] && grep -q '^edgetrace_shim=' "$pc_dir/realsense2.pc"; then
      echo "librealsense2 from $dir/realsense2.pc replaces the pyrealsense2 shim" >&2
      pc_sudo="$sudo"
      if [ -w "$pc_dir" ]; then pc_sudo=""; fi
      $pc_sudo rm -f "$pc_dir/realsense2.pc"
    fi
    exit 0
  fi
done
if [ -z "$(pkg-config --variable=edgetrace_shim realsense2 2>/dev/null)" ] \
  && apt-cache policy librealsense2-dev 2>/dev/null | grep -q 'Candidate: [0-9]'; then
  echo "installing librealsense2-dev" >&2
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends librealsense2-dev
  exit 0
fi

if [ ! -x "$venv/bin/python3" ]; then
  python3 -m venv "$venv" >&2
fi
if ! "$venv/bin/python3" -c "import pyrealsense2" 2>/dev/null; then
  echo "installing pyrealsense2 into $venv (librealsense2 for the build)" >&2
  "$venv/bin/python3" -m pip install --quiet --disable-pip-version-check 'pyrealsense2>=2.56,<3' >&2
fi

# The extension module, its version, and the libpython it was built against (the venv's own).
read -r module version python_lib python_soname < <("$venv/bin/python3" - <<'EOF'
import importlib.metadata, importlib.util, os, sysconfig
module = importlib.util.find_spec("pyrealsense2.pyrealsense2").origin
version = ".".join(importlib.metadata.version("pyrealsense2").split(".")[:3])
soname = sysconfig.get_config_var("INSTSONAME") or f"libpython{sysconfig.get_config_var('LDVERSION')}.so.1.0"
candidates = [os.path.join(sysconfig.get_config_var("LIBDIR") or "", soname)]
multiarch = sysconfig.get_config_var("MULTIARCH")
if multiarch:
    candidates.append(os.path.join("/usr/lib", multiarch, soname))
lib = next((c for c in candidates if os.path.isfile(c)), "")
print(module, version, os.path.realpath(lib) if lib else "-", soname)
EOF
)
if [ "$python_lib" = "-" ]; then
  # A Python linked statically (Debian's python3.11 is): Debian's libpython package has the .so.
  pkg="${python_soname%.so.1.0}"
  echo "installing $pkg (the pyrealsense2 module's Python symbols)" >&2
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "$pkg"
  python_lib="/usr/lib/$(gcc -print-multiarch)/$python_soname"
fi
soname="$(readelf -d "$module" | sed -n 's/.*(SONAME).*\[\(.*\)\]/\1/p')"
if [ -z "$soname" ]; then
  echo "$module has no SONAME; cannot make the librealsense2 shim" >&2
  exit 1
fi
python_name="${python_soname%.so.1.0}"   # libpython3.11

# Links, each only rewritten when it points elsewhere.
link() {
  if [ "$(readlink "$2" 2>/dev/null)" != "$1" ]; then
    ln -sfn "$1" "$2"
  fi
}
mkdir -p "$shim/lib"
link "$module" "$shim/lib/librealsense2.so"
link "$module" "$shim/lib/$soname"
link "$python_lib" "$shim/lib/$python_name.so"
link "$python_lib" "$shim/lib/$python_soname"

pc="# librealsense2's C API as exported by the pyrealsense2 $version wheel in $venv
# (written by edgetrace's scripts/librealsense-shim.sh; a system librealsense2 replaces it).
edgetrace_shim=1
libdir=$shim/lib
module=$module
python_lib=$python_lib
python_link=${python_name#lib}

Name: realsense2
Description: Intel RealSense SDK 2.0 C API (pyrealsense2 wheel shim)
Version: $version
Libs: -L\${libdir} -lrealsense2 -l${python_name#lib}
Cflags:
"
if [ "$(cat "$pc_dir/realsense2.pc" 2>/dev/null)" != "${pc%$'\n'}" ]; then
  echo "librealsense2 $version for the build: shim over pyrealsense2 in $shim, $pc_dir/realsense2.pc" >&2
  pc_sudo="$sudo"
  if [ -w "$pc_dir" ] || { [ ! -e "$pc_dir" ] && [ -w "$(dirname "$pc_dir")" ]; }; then pc_sudo=""; fi
  $pc_sudo mkdir -p "$pc_dir"
  printf '%s' "$pc" | $pc_sudo tee "$pc_dir/realsense2.pc" >/dev/null
fi
