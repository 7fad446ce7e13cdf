#!/usr/bin/env bash
# Fuzzes the gateway's HTTP API with schemathesis (4.x) against its own /openapi.json: every
# response must not be a server error (5xx) and must match the schema the document declares for
# it. Starts a gateway on loopback with a fresh job store in a temp dir and an API token (so the
# mutating endpoints are exercised past the auth check), runs a bounded schemathesis, stops the
# gateway. Idempotent: scripts/install-python-tools.sh makes the venv and installs schemathesis once.
#
#   scripts/api-fuzz.sh            # uses ./target/release/edgetrace (built if missing)
#   EXAMPLES=50 scripts/api-fuzz.sh
set -euo pipefail

cd "$(dirname "$0")/.."
examples="${EXAMPLES:-25}"
budget_s="${FUZZ_SECONDS:-60}"
bin=./target/release/edgetrace

python="$(bash scripts/install-python-tools.sh)"
venv="$(dirname "$(dirname "$python")")"
if [ ! -x "$bin" ]; then
  "${CARGO:-cargo}" build --release --bin edgetrace
fi

work="$(mktemp -d)"
gateway_pid=""
cleanup() {
  if [ -n "$gateway_pid" ]; then
    kill "$gateway_pid" 2>/dev/null || true
    wait "$gateway_pid" 2>/dev/null || true
  fi
  rm -rf "$work"
}
trap cleanup EXIT

free_port() {
  "$venv/bin/python3" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}
http_port="$(free_port)"
zenoh_port="$(free_port)"
token="fuzz-$("$venv/bin/python3" -c 'import secrets; print(secrets.token_hex(16))')"
cat >"$work/gateway.toml" <<TOML
[http]
listen = "127.0.0.1:$http_port"
[store]
path = "$work/jobs.db"
[bus]
listen = ["tcp/127.0.0.1:$zenoh_port"]
[auth]
token_env = "EDGETRACE_FUZZ_TOKEN"
TOML

EDGETRACE_FUZZ_TOKEN="$token" "$bin" gateway --config "$work/gateway.toml" >"$work/gateway.log" 2>&1 &
gateway_pid=$!
base="http://127.0.0.1:$http_port"
for _ in $(seq 100); do
  if "$venv/bin/python3" -c "import urllib.request; urllib.request.urlopen('$base/openapi.json', timeout=1)" 2>/dev/null; then
    break
  fi
  if ! kill -0 "$gateway_pid" 2>/dev/null; then
    echo "api-fuzz: the gateway exited; its log:" >&2
    cat "$work/gateway.log" >&2
    exit 1
  fi
  sleep 0.2
done

# Seed finished jobs so the per-job operations are also fuzzed past "no such job": one
# succeeded with traced points, one failed, one cancelled. The gateway created the table on
# start; it reads every request from the file, so rows written beside it are served.
"$venv/bin/python3" - "$work/jobs.db" <<'PY'
import json, sqlite3, sys, time
db = sqlite3.connect(sys.argv[1])
now = int(time.time() * 1000)
result = {"success": True, "reason": "", "points": 2,
          "traced_points_world": [[0.5, 0.1, 0.2], [0.5, 0.0, 0.2]],
          "accuracy": None, "timing": {}, "observations": 3, "rejected_commands": 0}
rows = [
    ("fuzz-succeeded", "succeeded", json.dumps(result), None),
    ("fuzz-failed", "failed", None, "the fuzz seed failed it"),
    ("fuzz-cancelled", "cancelled", None, "cancelled by request"),
]
for id, state, res, error in rows:
    db.execute(
        "INSERT INTO jobs (id, cell, mode, state, created_ms, updated_ms, progress, result, error)"
        " VALUES (?, 'cell-1', 'acute', ?, ?, ?, NULL, ?, ?)",
        (id, state, now, now, res, error),
    )
db.commit()
PY
cat >"$work/schemathesis.toml" <<TOML
[dictionaries.jobs]
values = ["fuzz-succeeded", "fuzz-failed", "fuzz-cancelled"]

[parameters]
"path.id" = { dictionary = "jobs", probability = 0.5 }
TOML

echo "api-fuzz: schemathesis against $base/openapi.json (up to $examples examples per operation)" >&2
status=0
timeout $((budget_s + 60)) "$venv/bin/st" --config-file "$work/schemathesis.toml" run "$base/openapi.json" \
  --checks not_a_server_error,response_schema_conformance \
  --header "Authorization: Bearer $token" \
  --max-examples "$examples" \
  --max-time "$budget_s" \
  --request-timeout 10 \
  --seed 1 \
  --workers 1 || status=$?
if [ "$status" -ne 0 ]; then
  echo "api-fuzz: schemathesis failed ($status); the gateway's log:" >&2
  tail -n 40 "$work/gateway.log" >&2
fi
exit "$status"
