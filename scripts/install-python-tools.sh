#!/usr/bin/env bash
# Creates the Python virtual environment of the tools the tests call, and installs into it what
# is missing: pyrealsense2 (librealsense's own deprojection, the reference `edgetrace eval`
# compares ours with), schemathesis 4 (scripts/api-fuzz.sh), mcap with mcap-protobuf-support
# (tests/recording*.rs read a job's recording with the Python MCAP reader), and numpy +
# opencv-python (the Python reference detector, tools/detect_reference.py, that `edgetrace bench
# detector` compares ours with). Idempotent: a second run installs nothing. Prints the venv's
# python.
set -euo pipefail

venv="${EDGETRACE_VENV:-$HOME/.cache/edgetrace/venv}"
if [ ! -x "$venv/bin/python3" ]; then
  python3 -m venv "$venv" >&2
fi
if ! "$venv/bin/python3" -c "import pyrealsense2" 2>/dev/null; then
  echo "installing pyrealsense2 into $venv" >&2
  "$venv/bin/python3" -m pip install --quiet --disable-pip-version-check pyrealsense2 >&2
fi
if ! "$venv/bin/python3" -c "import schemathesis, sys; sys.exit(not schemathesis.__version__.startswith('4.'))" 2>/dev/null; then
  echo "installing schemathesis 4.x into $venv" >&2
  "$venv/bin/python3" -m pip install --quiet --disable-pip-version-check 'schemathesis>=4,<5' >&2
fi
if ! "$venv/bin/python3" -c "import zenoh, sys; from importlib.metadata import version; sys.exit(not version('eclipse-zenoh').startswith('1.10.'))" 2>/dev/null; then
  echo "installing eclipse-zenoh 1.10.x into $venv" >&2
  "$venv/bin/python3" -m pip install --quiet --disable-pip-version-check 'eclipse-zenoh>=1.10,<1.11' >&2
fi
if ! "$venv/bin/python3" -c "import rosbags.typesys, sys; from importlib.metadata import version; sys.exit(not version('rosbags').startswith('0.11.'))" 2>/dev/null; then
  echo "installing rosbags 0.11.x into $venv" >&2
  "$venv/bin/python3" -m pip install --quiet --disable-pip-version-check 'rosbags>=0.11,<0.12' >&2
fi
if ! "$venv/bin/python3" -c "import mcap, mcap_protobuf.decoder, sys; from importlib.metadata import version; sys.exit(not (version('mcap').startswith('1.') and version('mcap-protobuf-support').startswith('0.6.')))" 2>/dev/null; then
  echo "installing mcap 1.x and mcap-protobuf-support 0.6.x into $venv" >&2
  "$venv/bin/python3" -m pip install --quiet --disable-pip-version-check 'mcap>=1.2,<2' 'mcap-protobuf-support>=0.6,<0.7' >&2
fi
if ! "$venv/bin/python3" -c "import numpy, cv2" 2>/dev/null; then
  echo "installing numpy and opencv-python into $venv" >&2
  "$venv/bin/python3" -m pip install --quiet --disable-pip-version-check numpy opencv-python >&2
fi
echo "$venv/bin/python3"
