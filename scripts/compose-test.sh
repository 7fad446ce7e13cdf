#!/usr/bin/env bash
# The compose test (`make test` runs it): builds the offline images (scripts/compose-images.sh:
# a Debian base, the real zenohd 1.10.2, the edgetrace binary `make test` built), then runs
# docker-compose.yml for real with deploy/compose.ci.yml's changes (scripts/compose_test.py).
# The last line printed is the JSON summary; the exit status says whether the stack's jobs,
# fleet job, restart, key files, API tokens and security checks (no attack on the bus got
# through, every control worked) passed, and that no fault left a job running, ended it
# wrongly or kept the cell from its next job (with --strict-bars, also the bars of time and wording).
#   bash scripts/compose-test.sh [--no-faults] [--strict-bars] [--keep]
set -euo pipefail
cd "$(dirname "$0")/.."
if ! docker info >/dev/null 2>&1; then
  echo "compose-test: the Docker engine is not reachable (docker info failed)" >&2
  exit 1
fi
if ! command -v docker-compose >/dev/null 2>&1; then
  echo "compose-test: docker-compose is not installed (Debian: apt-get install docker-compose)" >&2
  exit 1
fi
if ! command -v openssl >/dev/null 2>&1; then
  echo "compose-test: openssl is not installed (Debian: apt-get install openssl); the security checks mint a certificate with it" >&2
  exit 1
fi
bash scripts/compose-images.sh >/dev/null
python="$(bash scripts/install-python-tools.sh)"
exec "$python" scripts/compose_test.py "$@"
