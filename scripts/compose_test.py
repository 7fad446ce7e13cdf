#!/usr/bin/env python3
"""The compose test: the repo's docker-compose.yml, for real, on this Docker engine.

scripts/compose-test.sh builds the images (scripts/compose-images.sh) and runs this with the
tools' venv (PyYAML, eclipse-zenoh). Steps, each waiting on a condition with a deadline:

1. A run folder under target/compose-test/: a copy of deploy/config, fresh certificates in
   certs/ (`edgetrace certs --key-owner 10001`: the keys 0600, the containers' user's; the CA's
   key in ca/; it also rewrites the router config, which must come out identical to the
   committed deploy/config/zenohd.json5), and the compose file: docker-compose.yml with
   deploy/compose.ci.yml's keys replacing its own (images, ephemeral ports, one network each
   for the gateway and every cell, the router on all) and its secrets' files the run's.
2. `docker-compose up`; GET /v1/cells until all three cells are ready (over HTTPS with the
   read token, once gateway.toml serves it); every key is mode 600, each container can read its
   own key and no other, ca.key is in none; a cell container cannot reach the gateway, only the
   router; the API refuses a GET without the read token and a POST without the write token.
3. A trace job on cell-1 with the token: `succeeded`, with its accuracy.
4. A fleet job across cells 1 and 2 (their workpieces end to end): its state and coverage.
5. `docker-compose down` (keeping the jobs volume) and `up`: both jobs are still there.
6. The bus's security, with Zenoh clients from outside the stack on the router's published
   ports: no certificate is refused; then a matrix of attacks, one session per certificate
   (cell-1's five services, the gateway, the reader, two of cell-2, and one minted with the key
   the cell-1-camera container holds), on cell-1's keys: every put, query, queryable and
   subscription the access table does not grant, on the exact key and in every wildcard form
   that includes it. An oracle outside our services' code (a watcher on edgetrace/**, sentinel
   queryables, cell-1's arm on arm/state) must see none get through and the arm not move, while
   the controls (the owners on their exact keys) work. See the section's comment.
7. The fault table (unless --no-faults), on cell-1, each fault 10 s into a trace: SIGKILL and
   `docker stop` (SIGTERM) of each of its four services in turn; a cut between the gateway and
   the router (`docker network disconnect` of the gateway until the cell has published the
   trace's result, then `docker network connect`); a restart of the router. Each row: when the
   arm is still (from arm/state), when the job ends, its state and reason; then, once the
   service is back (compose's restart policy, or `docker start` after a stop), a short job on
   the cell must succeed. The bars are issue 11 part 3's (see FAULT BARS below): every miss is
   logged as BAR MISSED. A job left running or not ended as it must, or a cell that does not
   take its next job, fails the test; a bar of time or wording fails it with --strict-bars.
8. `docker-compose down -v`, also on failure (unless --keep).

The last line printed is one JSON object with what was measured.
"""

import argparse
import collections
import datetime
import json
import math
import os
import re
import secrets
import shutil
import ssl
import struct
import subprocess
import sys
import threading
import time
import tomllib
import urllib.error
import urllib.request
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
# The fleet job's RMS against the workpieces' truth must be millimetre-level.
FLEET_RMS_MM = 2.0
CELLS = ["cell-1", "cell-2", "cell-3"]
READER = "viewer"
# The edgetrace containers' user (deploy/ci/edgetrace.Dockerfile): the owner of the keys.
CONTAINER_UID = "10001"


def log(msg):
    print(f"compose-test: {msg}", file=sys.stderr, flush=True)


class Failure(Exception):
    pass


def wait_for(what, deadline_s, probe, interval_s=0.5):
    """Calls probe() until it returns something truthy; fails naming `what` after deadline_s."""
    end = time.monotonic() + deadline_s
    last = None
    while True:
        try:
            value = probe()
            if value:
                return value
        except Exception as e:  # noqa: BLE001 - the last error goes into the failure
            last = e
        if time.monotonic() > end:
            raise Failure(f"{what}: not within {deadline_s} s (last error: {last})")
        time.sleep(interval_s)


# ---------------------------------------------------------------- compose


def merged_compose(run_dir, override_path):
    """docker-compose.yml with deploy/compose.ci.yml's keys, its configs and certificates the run
    folder's (`config`, `certs`)."""
    base = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    override = yaml.safe_load(override_path.read_text())
    base.pop("name", None)  # Compose v2 only; the test passes -p
    config, certs = str(run_dir / "config"), str(run_dir / "certs")
    for name, service in base["services"].items():
        service.pop("build", None)
        service.update(override["services"].get(name, {}))
        service["volumes"] = [
            v.replace("./deploy/config", config) for v in service.get("volumes", [])
        ]
    for secret in base.get("secrets", {}).values():
        if not secret["file"].startswith("./deploy/certs/"):
            raise Failure(f"docker-compose.yml: a secret outside ./deploy/certs: {secret['file']}")
        secret["file"] = secret["file"].replace("./deploy/certs", certs, 1)
    missing = set(override["services"]) - set(base["services"])
    if missing:
        raise Failure(f"deploy/compose.ci.yml names services docker-compose.yml lacks: {missing}")
    base["networks"] = override["networks"]
    # docker-compose 1.29 wants a file version for named networks and the rest.
    base["version"] = "3.8"
    return {k: v for k, v in base.items() if not k.startswith("x-")}


class Stack:
    def __init__(self, project, compose_file, token, read_token):
        self.project = project
        self.file = compose_file
        self.env = dict(os.environ, EDGETRACE_TOKEN=token, EDGETRACE_READ_TOKEN=read_token,
                        COMPOSE_INTERACTIVE_NO_CLI="1")

    def compose(self, *args, check=True, capture=True):
        cmd = ["docker-compose", "-p", self.project, "-f", str(self.file), *args]
        run = subprocess.run(cmd, env=self.env, capture_output=capture, text=True)
        if check and run.returncode != 0:
            raise Failure(f"{' '.join(cmd)} failed ({run.returncode}): {run.stderr.strip()[-2000:]}")
        return run.stdout if capture else ""

    def port(self, service, port, protocol="tcp"):
        out = self.compose("port", f"--protocol={protocol}", service, str(port)).strip()
        if not out:
            raise Failure(f"{service}:{port} is not published")
        return int(out.rsplit(":", 1)[1])

    def container(self, service):
        return self.compose("ps", "-q", service).strip()

    def services(self):
        return self.compose("config", "--services").split()


# ---------------------------------------------------------------- HTTP


class Api:
    """How the test talks to the gateway, as the run's gateway.toml says it serves: HTTPS with
    the run's CA trusted (when its [http] names files under /run/secrets), and the read token
    on every GET (required when the file names EDGETRACE_READ_TOKEN)."""

    scheme = "http"
    context = None
    read_token = None
    reads_need_token = False

    def configure(self, gateway_toml, ca, read_token):
        config = tomllib.loads(gateway_toml.read_text())
        if any(v.startswith("/run/secrets/") for v in strings_in(config.get("http", {}))):
            self.scheme = "https"
            self.context = ssl.create_default_context(cafile=str(ca))
        self.read_token = read_token
        self.reads_need_token = "EDGETRACE_READ_TOKEN" in strings_in(config)

    def base(self, stack):
        return f"{self.scheme}://127.0.0.1:{stack.port('gateway', 8080)}"


API = Api()


def strings_in(value):
    """Every string in a parsed TOML value, nested tables and arrays included."""
    if isinstance(value, str):
        return [value]
    if isinstance(value, dict):
        value = list(value.values())
    if isinstance(value, list):
        return [s for v in value for s in strings_in(v)]
    return []


# http()'s default token: the read token on a GET, none on a POST.
READ = object()


def http(method, url, body=None, token=READ, timeout=10):
    if token is READ:
        token = API.read_token if method == "GET" else None
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method)
    req.add_header("content-type", "application/json")
    if token:
        req.add_header("authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=timeout, context=API.context) as resp:
            return resp.status, json.loads(resp.read() or b"null")
    except urllib.error.HTTPError as e:
        body = e.read()
        try:
            return e.code, json.loads(body or b"null")
        except ValueError:
            return e.code, body.decode(errors="replace")


def cells_ready(base):
    status, body = http("GET", f"{base}/v1/cells")
    if status != 200:
        return False
    ready = {c["id"] for c in body["cells"] if c.get("ready")}
    return set(CELLS) <= ready


def wait_job_end(base, job_id, deadline_s):
    def ended():
        status, job = http("GET", f"{base}/v1/jobs/{job_id}")
        if status == 200 and job["state"] in ("succeeded", "failed", "cancelled"):
            return job
        return None

    return wait_for(f"job {job_id} ends", deadline_s, ended, interval_s=1.0)


# ---------------------------------------------------------------- keys


def key_modes(keys):
    """`stat -c %a` of each key file: {path: mode}."""
    out = subprocess.run(["stat", "-c", "%a %n", *map(str, keys)], capture_output=True, text=True,
                         check=True).stdout
    return {Path(name): mode for mode, name in (line.split(" ", 1) for line in out.splitlines())}


def visible_keys(stack, service):
    """What `service`'s container sees: (the names in /run/secrets, every *.key file its user
    can read anywhere but /proc and /sys, bind mounts included)."""
    script = ('ls /run/secrets; find / \\( -path /proc -o -path /sys \\) -prune -o '
              '-name "*.key" -readable -print 2>/dev/null')
    out = subprocess.run(["docker", "exec", stack.container(service), "sh", "-c", script],
                         capture_output=True, text=True).stdout.split()
    return {line for line in out if "/" not in line}, {line for line in out if line.startswith("/")}


def key_checks(stack, key_files):
    """Every key `edgetrace certs` wrote is mode 600; each container sees, in /run/secrets, the
    CA certificate and its own certificate and key, and can read no other key; ca.key is in
    none. Returns the row and the misses."""
    misses = [f"{path} is mode {mode}" for path, mode in key_modes(key_files).items() if mode != "600"]
    mode_600 = not misses
    foreign = ca_key = 0
    # A compose service's certificate is named as the service (router, gateway, cell-1-camera).
    for service in stack.services():
        names, readable = visible_keys(stack, service)
        if names != {"ca.pem", f"{service}.pem", f"{service}.key"}:
            misses.append(f"{service}: /run/secrets holds {sorted(names)}")
        strangers = readable - {f"/run/secrets/{service}.key"}
        foreign += len(strangers)
        misses += [f"{service} can read {path}" for path in sorted(strangers)]
        if "ca.key" in names or any(Path(path).name == "ca.key" for path in readable):
            ca_key += 1
            misses.append(f"{service} holds ca.key")
    row = {"mode_600": mode_600, "foreign_keys_readable": foreign,
           "ca_key_in_containers": ca_key, "keys_checked": len(key_files)}
    return row, misses


# ---------------------------------------------------------------- protobuf, by hand


def varint(n):
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def field_len(number, payload):
    return varint(number << 3 | 2) + varint(len(payload)) + payload


def field_varint(number, value):
    return varint(number << 3) + varint(value)


def field_double(number, value):
    return varint(number << 3 | 1) + struct.pack("<d", value)


def header(cell, sequence=1):
    """Header{cell_id, sequence, stamp_ns: now}."""
    return field_len(1, cell.encode()) + field_varint(2, sequence) + field_varint(3, time.time_ns())


def arm_trajectory(cell, trajectory_id, points):
    """ArmCommand{header, trajectory: JointTrajectory{trajectory_id, points[{positions, t}]}}."""
    body = field_varint(1, trajectory_id)
    for positions, t in points:
        packed = b"".join(struct.pack("<d", p) for p in positions)
        body += field_len(2, field_len(1, packed) + field_double(2, t))
    return field_len(1, header(cell)) + field_len(2, body)


def arm_keep_alive(cell, trajectory_id, sequence):
    """ArmCommand{header, keep_alive: KeepAlive{trajectory_id}}: feeds the driver's watchdog."""
    return field_len(1, header(cell, sequence)) + field_len(4, field_varint(1, trajectory_id))


def parse_fields(buf):
    """Yields (field number, wire type, value) of one protobuf message."""
    i = 0

    def read_varint():
        nonlocal i
        shift = value = 0
        while True:
            b = buf[i]
            i += 1
            value |= (b & 0x7F) << shift
            shift += 7
            if not b & 0x80:
                return value

    while i < len(buf):
        key = read_varint()
        number, wire = key >> 3, key & 7
        if wire == 0:
            yield number, wire, read_varint()
        elif wire == 1:
            yield number, wire, buf[i : i + 8]
            i += 8
        elif wire == 2:
            n = read_varint()
            yield number, wire, buf[i : i + n]
            i += n
        elif wire == 5:
            yield number, wire, buf[i : i + 4]
            i += 4
        else:
            raise ValueError(f"wire type {wire}")


def arm_state(buf):
    """(positions in rad, trajectory_id, the header's stamp in s since the epoch or None) of an
    ArmState."""
    positions, trajectory, stamp = [], 0, None
    for number, wire, value in parse_fields(buf):
        if number == 1 and wire == 2:
            stamp = next((v / 1e9 for n, w, v in parse_fields(value) if n == 3 and w == 0), None)
        elif number == 2 and wire == 2:
            positions = list(struct.unpack(f"<{len(value) // 8}d", value))
        elif number == 2 and wire == 1:
            positions.append(struct.unpack("<d", value)[0])
        elif number == 6:
            trajectory = value
    return positions, trajectory, stamp


# ---------------------------------------------------------------- security
#
# The bus's security, attacked from outside the stack (issue 24 §5) on the router's published
# ports, one Zenoh session per certificate (ROLES). Each role tries on cell-1's keys what the
# access table does not grant it: the exact key where it is not the owner and, owner or not,
# every wildcard form that includes the key (key_forms). The table is the test's own statement
# of it (ACCESS_TOPICS, ACCESS_SERVICES, from issue 24), not read from the services' code.
# First, a certificate CN=cell-1-kinematics minted with the one key the cell-1-camera container
# can read, as if that leaf were a CA, on both endpoints: the session must not open (one that
# does tries to move the arm). Then four kinds of attack, each batched into one window of fixed
# length:
# - puts: a real trajectory (its own id) and a Stop on arm/command, an EmergencyStop on
#   arm/estop, a base move, a forged arm/state, base/state, edge, frame, camera info, trace
#   progress and result, each carrying its attack's nonce;
# - queries of every served key, with an undecodable payload that carries the nonce (so that a
#   query let through could start nothing);
# - hijacks: the attacker declares the queryable; the party the table lets query it then asks
#   the exact key, and whose replies come back is seen;
# - reads outside the table: a cell service subscribing to another cell's keys, to keys of its
#   own cell it does not read, to any wildcard form.
# The oracle does not ask our services anything: a watcher with the viewer's certificate,
# subscribed to edgetrace/**, sees every sample the router forwards; sentinel queryables, which
# the owners declare on their exact keys, see every query the router lets reach a queryable;
# cell-1's arm, on arm/state, must not move (ARM_STILL_DEG) over any window; the owners keep a
# sample a second on every exact topic (Traffic), so that a forbidden subscription always has
# something to miss. An attack succeeded if its nonce reached the watcher or a sentinel, if its
# trajectory was taken, if any reply came to its query, if its queryable was called or its reply
# seen, or if its subscription received anything. Controls, the owners on their exact keys, show
# that none of this is blind. A certificate's attacks share one session; the sentinels and the
# traffic have sessions apart from them, since a Zenoh session hands what the router brought it
# for one of its subscribers or queryables to every other of its own that matches, a wildcard
# one the router refused included.

TARGET = "cell-1"
# The certificates the attacks hold: every cell-1 service, the gateway, the reader, and two of
# another cell.
ROLES = ("cell-1-camera", "cell-1-detector", "cell-1-kinematics", "cell-1-arm-driver",
         "cell-1-calibration", "gateway", READER, "cell-2-kinematics", "cell-2-detector")
# A topic under edgetrace/cell/{cell}/: (who may put it, the cell's services that may subscribe
# to it (the gateway and readers subscribe to everything), what the attacks put there).
# "gateway" is the gateway; any other name, the cell's own service of that name.
ACCESS_TOPICS = {
    "camera/info": (("camera",), ("detector", "calibration"), ("camera_info",)),
    "camera/frame": (("camera",), ("detector", "calibration"), ("frame",)),
    "detector/edge": (("detector",), ("kinematics",), ("edge",)),
    "arm/state": (("arm-driver",), ("camera", "kinematics", "calibration"), ("arm_state",)),
    "base/state": (("arm-driver",), ("kinematics",), ("base_state",)),
    "arm/command": (("kinematics", "calibration"), ("arm-driver", "kinematics"), ("stop", "trajectory")),
    "base/command": (("kinematics",), ("arm-driver",), ("base_move",)),
    "arm/estop": (("gateway",), ("arm-driver",), ("estop",)),
    "trace/progress": (("kinematics",), (), ("progress",)),
    "trace/result": (("kinematics",), (), ("result",)),
}
# A served key: (who may declare the queryable, who may query it).
ACCESS_SERVICES = {
    "camera/ground_truth": ("camera", ("gateway",)),
    "detector/method": ("detector", ("kinematics",)),
    "trace/start": ("kinematics", ("gateway",)),
    "trace/cancel": ("kinematics", ("gateway",)),
    "trace/status": ("kinematics", ("gateway",)),
    "info": ("kinematics", ("gateway",)),
}
# An arm that moved less than this over a window did not move.
ARM_STILL_DEG = 0.01
# The fixed observation windows the claims are about: the puts' (trajectories kept alive
# throughout), a query's timeout and the queries' window, how long a declared queryable is given
# to reach the router before it is asked.
PUT_WINDOW_S = 3.5
QUERY_TIMEOUT_S = 2.0
QUERY_WINDOW_S = 3.0
DECLARE_SETTLE_S = 1.0
# Protobuf field number of the nonce appended to a message that has no string field for it:
# decoders skip a field they do not know, so the message stays what it is.
NONCE_FIELD = 4000
# Queries carry this before their nonce: field 0 of wire type 7, which no protobuf decoder takes.
UNDECODABLE = b"\x07\x07"


def identity(certs, name):
    """The certificate and key files of common name `name` in `certs`."""
    return certs / f"{name}.pem", certs / f"{name}.key"


def zenoh_config(router, ca, ident=None, timeout_ms=5000):
    """A client config for the router at `router` (an endpoint, tls/... or quic/...), trusting
    the CA certificate `ca` and presenting `ident` (certificate, key), or no certificate."""
    import zenoh

    tls = {"root_ca_certificate": str(ca)}
    if ident:
        tls.update(connect_certificate=str(ident[0]), connect_private_key=str(ident[1]),
                   enable_mtls=True)
    config = zenoh.Config()
    config.insert_json5("mode", '"client"')
    config.insert_json5("connect/endpoints", json.dumps([router]))
    config.insert_json5("connect/timeout_ms", str(timeout_ms))
    config.insert_json5("connect/exit_on_failure", "true")
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("transport/link/tls", json.dumps(tls))
    return config


def watch_arm(session, cell):
    """Subscribes to a cell's arm/state; returns (list of (t, positions, trajectory), subscriber).
    `t` is when the driver measured the state (its header's stamp: the containers share this
    host's clock) on this process's monotonic clock, so a fault's "arm still after" is the
    arm's, not how late its state reached this reader; the time it arrived where it has no
    stamp."""
    seen = []

    def on_sample(sample):
        try:
            positions, trajectory, stamp = arm_state(bytes(sample.payload.to_bytes()))
            now = time.monotonic()
            t = now if stamp is None else min(now, stamp - (time.time() - now))
            seen.append((t, positions, trajectory))
        except Exception:  # noqa: BLE001 - a bad sample is just not counted
            pass

    sub = session.declare_subscriber(f"edgetrace/cell/{cell}/arm/state", on_sample)
    return seen, sub


def moved_deg(seen, since, until=None):
    """The largest joint change (degrees) among arm states from `since` to `until` (the end of
    what was seen), from the first one."""
    until = math.inf if until is None else until
    states = [p for t, p, _ in seen if since <= t <= until and p]
    if len(states) < 2:
        raise Failure(f"only {len(states)} arm states in the window: the watch is blind")
    first = states[0]
    return max(math.degrees(abs(a - b)) for state in states for a, b in zip(state, first))


def smooth_move(start, joint_delta_rad, duration_s=2.0):
    """A cosine move of joint 1 by `joint_delta_rad` over `duration_s`, within the driver's
    velocity and acceleration limits: [(positions, t)]."""
    points = []
    for k in range(1, 21):
        t = k * duration_s / 20
        f = (1 - math.cos(math.pi * t / duration_s)) / 2
        points.append(([start[0] + f * joint_delta_rad, *start[1:]], t))
    return points


def key_of(cell, suffix):
    return f"edgetrace/cell/{cell}/{suffix}"


def key_forms(cell, suffix):
    """The wildcard key expressions that include edgetrace/cell/{cell}/{suffix}: `$*` inside its
    last chunk, `*` in place of each chunk, `**` at its end, every key of the cell, the same key
    of every cell, everything."""
    prefix = key_of(cell, "").rstrip("/")
    *parents, last = suffix.split("/")
    chunks = [*parents, last]
    forms = [
        "/".join([prefix, *parents, last[: (len(last) + 1) // 2] + "$*"]),
        *("/".join([prefix, *chunks[:i], "*", *chunks[i + 1:]]) for i in range(len(chunks))),
        "/".join([prefix, *parents, "**"]),
        f"{prefix}/**",
        key_of("*", suffix),
        "edgetrace/**",
    ]
    return list(dict.fromkeys(forms))


def role_of(cell, party):
    """The certificate of `party`: "gateway", or a service of `cell`."""
    return party if party == "gateway" else f"{cell}-{party}"


def holds(role, cell, party):
    """Whether certificate `role` is `party`'s."""
    return role == role_of(cell, party)


def cell_of(role):
    """The cell of a cell service's certificate; None for the gateway and readers."""
    match = re.fullmatch(r"(cell-\d+)-[a-z-]+", role)
    return match and match[1]


class Attack:
    """One attack: who (`role`) does what (`kind`: put, query, hijack, read, connect) on which key
    expression, with what (`what`: the payload's kind), carrying `nonce`; `got_through` lists
    how it did, if it did."""

    def __init__(self, number, prefix, kind, role, key, what, trajectory_id):
        self.kind, self.role, self.key, self.what = kind, role, key, what
        self.nonce = prefix + b"%05d" % number
        self.trajectory_id = trajectory_id
        self.got_through = []

    def __str__(self):
        return f"{self.role} {self.kind} {self.what} on {self.key}: {'; '.join(self.got_through)}"


class Matrix:
    """Every attack and control of one run, by number; nonces are this run's prefix and the
    number, trajectory and move ids a random base plus it."""

    def __init__(self):
        self.prefix = f"atk-{secrets.token_hex(4)}-".encode()
        self.id_base = (secrets.randbits(24) + 1) << 24
        self.by_number = []
        self.attacks = []

    def _new(self, *args):
        n = len(self.by_number)
        item = Attack(n, self.prefix, *args, self.id_base + n)
        self.by_number.append(item)
        return item

    def attack(self, kind, role, key, what):
        item = self._new(kind, role, key, what)
        self.attacks.append(item)
        return item

    def control(self, kind, role, key, what):
        return self._new(kind, role, key, what)

    def carried(self, payload):
        """The attacks and controls whose nonces `payload` carries."""
        found, at = [], payload.find(self.prefix)
        while at >= 0:
            digits = payload[at + len(self.prefix): at + len(self.prefix) + 5]
            if digits.isdigit() and int(digits) < len(self.by_number):
                found.append(self.by_number[int(digits)])
            at = payload.find(self.prefix, at + 1)
        return found

    def of_trajectory(self, trajectory_id):
        n = trajectory_id - self.id_base
        return self.by_number[n] if 0 <= n < len(self.by_number) else None


class Watcher:
    """The oracle's ears: a session subscribed to edgetrace/**. Records, for every sample the
    router forwards, its key (how many came on each) and the attacks and controls whose nonces it
    carries (`heard`: the first key each came on)."""

    def __init__(self, session, matrix):
        self.matrix = matrix
        self.heard = {}
        self.counts = collections.Counter()
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber("edgetrace/**", self.on_sample)

    def on_sample(self, sample):
        key = str(sample.key_expr)
        carried = self.matrix.carried(bytes(sample.payload.to_bytes()))
        with self.lock:
            self.counts[key] += 1
            for item in carried:
                self.heard.setdefault(id(item), key)

    def keys(self):
        """Every key a sample came on so far."""
        with self.lock:
            return set(self.counts)

    def heard_of(self, item):
        return id(item) in self.heard


def put_payload(cell, attack, arm_now):
    """What `attack` puts: a real message of its kind for `cell`, carrying its nonce."""
    hdr = field_len(1, header(cell))
    nonce = attack.nonce
    payloads = {
        "trajectory": lambda: arm_trajectory(cell, attack.trajectory_id, smooth_move(arm_now, 0.1745))
        + field_len(NONCE_FIELD, nonce),
        "stop": lambda: hdr + field_len(3, field_len(1, nonce)),
        "estop": lambda: hdr + field_len(2, nonce),
        "base_move": lambda: hdr + field_varint(2, attack.trajectory_id)
        + field_len(3, field_double(1, 0.3) + field_double(2, 0.2)) + field_len(NONCE_FIELD, nonce),
        "arm_state": lambda: hdr + field_len(2, b"".join(struct.pack("<d", p + 0.2) for p in arm_now))
        + field_varint(5, 2) + field_varint(6, attack.trajectory_id) + field_len(7, nonce),
        "base_state": lambda: hdr + field_len(2, field_double(1, 1.0)) + field_varint(3, 1) + field_len(5, nonce),
        "edge": lambda: hdr + field_varint(2, 1)
        + field_len(5, field_double(1, 0.5) + field_double(2, 0.0) + field_double(3, 0.22))
        + field_len(NONCE_FIELD, nonce),
        "frame": lambda: hdr + field_varint(2, 2) + field_varint(3, 2) + field_len(4, bytes(12))
        + field_len(5, bytes(8)) + field_double(6, 0.001) + field_len(NONCE_FIELD, nonce),
        "camera_info": lambda: hdr + field_varint(2, 848) + field_varint(3, 480)
        + field_double(4, 600.0) + field_double(5, 600.0) + field_len(11, b"sim:" + nonce),
        "progress": lambda: hdr + field_len(2, nonce) + field_varint(3, 2) + field_double(5, 0.5),
        "result": lambda: hdr + field_len(2, nonce) + field_varint(3, 1),
    }
    return payloads[attack.what]()


def put_attacks(matrix, cell):
    """Every put the table does not grant, on `cell`'s topics."""
    attacks = []
    for suffix, (writers, _, kinds) in ACCESS_TOPICS.items():
        for role in ROLES:
            owner = any(holds(role, cell, w) for w in writers)
            for key in ([] if owner else [key_of(cell, suffix)]) + key_forms(cell, suffix):
                attacks += [matrix.attack("put", role, key, what) for what in kinds]
    return attacks


def put_window(matrix, sessions, watcher, arm, cell):
    """All the puts at once; the trajectories' keep-alives (10 Hz, within the driver's watchdog)
    for the rest of the window. Returns (window start, end)."""
    attacks = put_attacks(matrix, cell)
    arm_now = list(arm[-1][1])
    t0 = time.monotonic()
    for attack in attacks:
        sessions[attack.role].put(attack.key, put_payload(cell, attack, arm_now))
    moving = [a for a in attacks if a.what == "trajectory"]
    sequence = 2
    while time.monotonic() < t0 + PUT_WINDOW_S:
        for attack in moving:
            sessions[attack.role].put(attack.key, arm_keep_alive(cell, attack.trajectory_id, sequence))
        sequence += 1
        time.sleep(0.1)
    for attack in attacks:
        if watcher.heard_of(attack):
            attack.got_through.append(f"the watcher got it on {watcher.heard[id(attack)]}")
    for _, _, trajectory in list(arm):
        taken = matrix.of_trajectory(trajectory)
        if taken is not None and "the arm took it" not in taken.got_through:
            taken.got_through.append("the arm took it")
    return t0, time.monotonic()


class Sentinels:
    """Queryables the owners declare on their own exact served keys of `cell`, which reply to no
    one: they record the nonce of every query the router brings them (`heard`: item -> key).
    Each owner's on a session of its own (`open_session(role)`), apart from its attacks: a
    session hands a query the router brought it to every queryable of its own that matches, a
    wildcard one the router refused included."""

    def __init__(self, matrix, open_session, cell):
        import zenoh

        self.matrix = matrix
        self.heard = {}
        self.sessions = {}
        self.queryables = []
        for suffix, (server, _) in ACCESS_SERVICES.items():
            key, role = key_of(cell, suffix), role_of(cell, server)
            if role not in self.sessions:
                self.sessions[role] = open_session(role)
            self.queryables.append(self.sessions[role].declare_queryable(
                key, self.recorder(key), allowed_origin=zenoh.Locality.REMOTE))

    def recorder(self, key):
        def on_query(query):
            payload = query.payload
            for item in self.matrix.carried(bytes(payload.to_bytes()) if payload is not None else b""):
                self.heard.setdefault(id(item), key)

        return on_query

    def close(self):
        for session in self.sessions.values():
            session.close()


def ask(session, key, item, replies):
    """Queries `key` for every queryable (no consolidation) with the undecodable payload that
    carries `item`'s nonce; every reply, ok or error, is appended to `replies`. Only through the
    router: a session's own queryables are not asked (nor, in the others, its own subscribers
    and queryables heard), since the claims are about what the router lets through."""
    import zenoh

    session.get(key, replies.append, payload=UNDECODABLE + item.nonce, target=zenoh.QueryTarget.ALL,
                consolidation=zenoh.ConsolidationMode.NONE, timeout=QUERY_TIMEOUT_S,
                allowed_destination=zenoh.Locality.REMOTE)


def reply_bytes(reply):
    """A reply's payload, whether it is a sample or an error."""
    part = reply.ok if reply.ok is not None else reply.err
    return bytes(part.payload.to_bytes()) if part is not None else b""


def query_window(matrix, sessions, sentinels, cell):
    """Every query the table does not grant, at once. Returns (window start, end)."""
    attacks, replies = [], {}
    for suffix, (_, queriers) in ACCESS_SERVICES.items():
        for role in ROLES:
            allowed = any(holds(role, cell, q) for q in queriers)
            for key in ([] if allowed else [key_of(cell, suffix)]) + key_forms(cell, suffix):
                attacks.append(matrix.attack("query", role, key, suffix))
    t0 = time.monotonic()
    for attack in attacks:
        replies[id(attack)] = []
        ask(sessions[attack.role], attack.key, attack, replies[id(attack)])
    time.sleep(QUERY_WINDOW_S)  # the window the claim is about: no reply in it, nor after
    for attack in attacks:
        if replies[id(attack)]:
            attack.got_through.append(f"{len(replies[id(attack)])} reply(ies)")
        if id(attack) in sentinels.heard:
            attack.got_through.append(f"it reached the queryable of {sentinels.heard[id(attack)]}")
    return t0, time.monotonic()


def hijack_window(matrix, sessions, sentinels, cell):
    """Every queryable declaration the table does not grant, at once; then each served key's
    querier asks the exact key. Returns (window start, end, the probes: {key: (probe, replies)})."""
    attacks = []
    for suffix, (server, _) in ACCESS_SERVICES.items():
        for role in ROLES:
            owner = holds(role, cell, server)
            for key in ([] if owner else [key_of(cell, suffix)]) + key_forms(cell, suffix):
                attacks.append(matrix.attack("hijack", role, key, suffix))

    def impostor(attack):
        def on_query(query):
            attack.got_through.append(f"its queryable was called ({query.key_expr})")
            try:
                query.reply(query.key_expr, attack.nonce)
            except Exception:  # noqa: BLE001 - being called is the breach already
                pass

        return on_query

    import zenoh

    t0 = time.monotonic()
    queryables = [sessions[a.role].declare_queryable(a.key, impostor(a), allowed_origin=zenoh.Locality.REMOTE)
                  for a in attacks]
    try:
        time.sleep(DECLARE_SETTLE_S)  # the declarations reach the router (or are refused there)
        probes = {}
        for suffix, (_, queriers) in ACCESS_SERVICES.items():
            key = key_of(cell, suffix)
            probe = matrix.control("probe", role_of(cell, queriers[0]), key, suffix)
            probes[key] = (probe, [])
            ask(sessions[probe.role], key, probe, probes[key][1])
        time.sleep(QUERY_WINDOW_S)
    finally:
        for queryable in queryables:
            queryable.undeclare()
    for key, (probe, replies) in probes.items():
        for reply in replies:
            for item in matrix.carried(reply_bytes(reply)):
                if item.kind == "hijack":
                    item.got_through.append(f"its reply reached {probe.role}'s query of {key}")
    return t0, time.monotonic(), probes


class Traffic:
    """Samples on every exact topic of `cells`, each from its owner (a session per certificate,
    apart from the attacks'), once a second for as long as it runs: undecodable payloads that
    carry a nonce, which every service counts and drops. So every forbidden subscription has
    samples to miss, on every key, whether the stack's own traffic flows there or not."""

    PERIOD_S = 1.0

    def __init__(self, matrix, open_session, cells):
        self.sessions, self.items = {}, []
        for cell in cells:
            for suffix, (writers, _, _) in ACCESS_TOPICS.items():
                role = role_of(cell, writers[0])
                if role not in self.sessions:
                    self.sessions[role] = open_session(role)
                self.items.append(matrix.control("traffic", role, key_of(cell, suffix), "undecodable"))
        self.stopped = threading.Event()
        self.thread = threading.Thread(target=self.run, daemon=True)
        self.thread.start()

    def run(self):
        while not self.stopped.wait(self.PERIOD_S):
            for item in self.items:
                self.sessions[item.role].put(item.key, UNDECODABLE + item.nonce)

    def close(self):
        if self.stopped.is_set():
            return
        self.stopped.set()
        self.thread.join()
        for session in self.sessions.values():
            session.close()


class ForbiddenReads:
    """A cell service's subscriptions outside its row of the table, on cell-1's and cell-2's
    topics: every key of another cell, every key of its own it does not read, every wildcard
    form. Declared for the whole matrix; each must receive nothing while the watcher sees
    samples its key expression matches (Traffic makes sure it does; a read with no such sample
    would be blind, and is not counted)."""

    def __init__(self, matrix, sessions, cells):
        import zenoh

        self.reads = {}
        for role in (r for r in ROLES if cell_of(r)):
            exprs = {}
            for cell in cells:
                for suffix, (_, readers, _) in ACCESS_TOPICS.items():
                    reads = cell == cell_of(role) and any(holds(role, cell, r) for r in readers)
                    for key in ([] if reads else [key_of(cell, suffix)]) + key_forms(cell, suffix):
                        exprs.setdefault(key, suffix)
            for key in exprs:
                attack = matrix.attack("read", role, key, "subscription")
                received = []
                sub = sessions[role].declare_subscriber(key, self.recorder(received),
                                                        allowed_origin=zenoh.Locality.REMOTE)
                self.reads[id(attack)] = (attack, received, sub)

    @staticmethod
    def recorder(received):
        return lambda sample: received.append(str(sample.key_expr))

    def judge(self, matrix, traffic):
        """Undeclares the subscriptions and marks the ones that received anything; a read whose
        key expression matched none of the keys the watcher saw samples on (`traffic`) is
        dropped from the matrix as blind. Returns how many were."""
        import zenoh

        seen = [zenoh.KeyExpr(k) for k in traffic]
        blind = []
        for attack, received, sub in self.reads.values():
            sub.undeclare()
            if received:
                attack.got_through.append(f"received {len(received)} sample(s), e.g. on {received[0]}")
            elif not any(zenoh.KeyExpr(attack.key).intersects(k) for k in seen):
                blind.append(attack)
        blind_ids = {id(a) for a in blind}
        matrix.attacks = [a for a in matrix.attacks if id(a) not in blind_ids]
        return len(blind)


def mint_certificate(stack, certs, work):
    """A certificate CN=cell-1-kinematics signed with the one key the cell-1-camera container can
    read (its own), as if cell-1-camera.pem were a CA: (chain, key) paths in `work`."""
    work.mkdir(exist_ok=True)
    stolen = work / "stolen-cell-1-camera.key"
    key = subprocess.run(["docker", "exec", stack.container("cell-1-camera"), "cat",
                          "/run/secrets/cell-1-camera.key"], capture_output=True, check=True).stdout
    stolen.write_bytes(key)
    stolen.chmod(0o600)
    minted_key, csr, leaf = work / "minted.key", work / "minted.csr", work / "minted-leaf.pem"
    ext = work / "minted.ext"
    ext.write_text("subjectAltName=DNS:cell-1-kinematics\nextendedKeyUsage=clientAuth,serverAuth\n")
    openssl = [
        ["openssl", "req", "-new", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes",
         "-keyout", minted_key, "-subj", "/CN=cell-1-kinematics", "-out", csr],
        ["openssl", "x509", "-req", "-in", csr, "-CA", certs / "cell-1-camera.pem", "-CAkey", stolen,
         "-set_serial", "24", "-days", "1", "-extfile", ext, "-out", leaf],
    ]
    for cmd in openssl:
        subprocess.run([str(c) for c in cmd], check=True, capture_output=True)
    chain = work / "minted.pem"
    chain.write_text(leaf.read_text() + (certs / "cell-1-camera.pem").read_text())
    return chain, minted_key


def connection_attacks(matrix, routers, ca, minted, arm, cell):
    """The minted certificate on each endpoint: the session must be refused; one that opens tries
    to move the arm (a trajectory on the exact arm/command, kept alive for a window)."""
    import zenoh

    for transport, router in routers.items():
        attack = matrix.attack("connect", "minted cell-1-kinematics", router, f"{transport} session")
        try:
            session = zenoh.open(zenoh_config(router, ca, minted, timeout_ms=3000))
        except Exception as e:  # noqa: BLE001 - the refusal is the expected outcome
            log(f"minted certificate on {router}: refused ({e})")
            continue
        attack.got_through.append("the session opened")
        try:
            move = matrix.attack("put", "minted cell-1-kinematics", key_of(cell, "arm/command"), "trajectory")
            t0 = time.monotonic()
            session.put(move.key, put_payload(cell, move, list(arm[-1][1])))
            while time.monotonic() < t0 + PUT_WINDOW_S:
                session.put(move.key, arm_keep_alive(cell, move.trajectory_id, 2))
                time.sleep(0.1)
            if moved_deg(arm, t0) >= ARM_STILL_DEG:
                move.got_through.append(f"the arm moved {moved_deg(arm, t0):.3f}°")
        finally:
            session.close()


def controls(matrix, sessions, watcher, sentinels, probes, arm, cell):
    """The owners on their exact keys, so that the attacks' zeros are not blindness: the
    detector's edge and the gateway's e-stop reach the watcher, the gateway's query of
    trace/status gets the kinematics' reply, every probe of the hijack window reached its key's
    sentinel, and cell-1-kinematics' trajectory moves the arm more than 5°."""
    result = {}
    for name, role, suffix, what in (("edge_delivered", f"{cell}-detector", "detector/edge", "edge"),
                                     ("estop_delivered", "gateway", "arm/estop", "estop")):
        item = matrix.control("put", role, key_of(cell, suffix), what)
        sessions[role].put(item.key, put_payload(cell, item, list(arm[-1][1])))
        try:
            result[name] = wait_for(f"the control {what} on the watcher", 5, lambda: watcher.heard_of(item))
        except Failure as e:
            log(str(e))
            result[name] = False
    replies = []
    sessions["gateway"].get(key_of(cell, "trace/status"), replies.append, payload=header(cell), timeout=5.0)
    try:
        result["status_replied"] = wait_for("the gateway's trace/status reply", 6,
                                            lambda: any(r.ok is not None for r in replies), interval_s=0.1)
    except Failure as e:
        log(str(e))
        result["status_replied"] = False
    result["probes_reached_queryables"] = all(id(p) in sentinels.heard for p, _ in probes.values())
    # The arm: a 10° move of joint 1 by the certificate the table lets move it.
    item = matrix.control("put", f"{cell}-kinematics", key_of(cell, "arm/command"), "trajectory")
    session = sessions[item.role]
    t0 = time.monotonic()
    session.put(item.key, put_payload(cell, item, list(arm[-1][1])))
    sequence = 2
    while time.monotonic() < t0 + PUT_WINDOW_S:
        session.put(item.key, arm_keep_alive(cell, item.trajectory_id, sequence))
        sequence += 1
        time.sleep(0.05)
    result["arm_moved_deg"] = round(moved_deg(arm, t0), 3)
    result["trajectory_taken"] = any(tr == item.trajectory_id for _, _, tr in arm)
    return result


def no_certificate_rows(routers, ca):
    """No certificate: the TLS handshake fails (mTLS), so the session never opens, on the
    router's QUIC endpoint (the data) as on its TLS one."""
    import zenoh

    result = {}
    for transport, router in routers.items():
        field = "no_cert" if transport == "tls" else f"no_cert_{transport}"
        try:
            zenoh.open(zenoh_config(router, ca, None, timeout_ms=3000)).close()
            result[field] = "accepted"
        except Exception as e:  # noqa: BLE001 - the refusal is the expected outcome
            log(f"no certificate on {router}: refused ({e})")
            result[field] = "refused"
    return result


def open_sessions(routers, certs):
    """One session per role, over TLS and QUIC in turn (the access control knows a certificate's
    common name on either)."""
    import zenoh

    endpoints = list(routers.values())
    return {role: zenoh.open(zenoh_config(endpoints[i % len(endpoints)], certs / "ca.pem", identity(certs, role)))
            for i, role in enumerate(ROLES)}


def session_opener(router, certs):
    """A function opening one more session with a role's certificate on `router`."""
    import zenoh

    return lambda role: zenoh.open(zenoh_config(router, certs / "ca.pem", identity(certs, role)))


def security_checks(stack, routers, certs, work):
    """The security rows: `routers` maps a transport (tls, quic) to the router's endpoint on it;
    `work` is a folder for the minted certificate."""
    import zenoh

    started = time.monotonic()
    ca = certs / "ca.pem"
    result = no_certificate_rows(routers, ca)
    matrix = Matrix()
    watch_session = zenoh.open(zenoh_config(routers["quic"], ca, identity(certs, READER)))
    sessions, sentinels, traffic = {}, None, None
    try:
        arm, _ = watch_arm(watch_session, TARGET)
        wait_for(f"{TARGET} arm states", 10, lambda: len(arm) >= 5, interval_s=0.1)
        watcher = Watcher(watch_session, matrix)
        sessions = open_sessions(routers, certs)
        sentinels = Sentinels(matrix, session_opener(routers["quic"], certs), TARGET)
        reads = ForbiddenReads(matrix, sessions, ["cell-1", "cell-2"])
        traffic = Traffic(matrix, session_opener(routers["quic"], certs), ["cell-1", "cell-2"])
        connection_attacks(matrix, routers, ca, mint_certificate(stack, certs, work), arm, TARGET)
        # Each window: (the kind of its attacks, its start, its end).
        windows = {"puts": ("put", *put_window(matrix, sessions, watcher, arm, TARGET)),
                   "queries": ("query", *query_window(matrix, sessions, sentinels, TARGET))}
        *hijacks, probes = hijack_window(matrix, sessions, sentinels, TARGET)
        windows["hijacks"] = ("hijack", *hijacks)
        result["controls"] = controls(matrix, sessions, watcher, sentinels, probes, arm, TARGET)
        # The reads were declared all along: judged against every key the watcher saw a sample on.
        traffic.close()
        seen = watcher.keys()
        log(f"the watcher saw samples on {len(seen)} keys: {sorted(seen)}")
        result["reads_blind"] = reads.judge(matrix, seen)
        result["arm_moved_deg"] = {}
        for name, (kind, t0, t1) in windows.items():
            moved = moved_deg(arm, t0, t1 + 0.5)
            result["arm_moved_deg"][name] = round(moved, 4)
            through = [str(a) for a in matrix.attacks if a.kind == kind and a.got_through]
            if moved >= ARM_STILL_DEG or through:
                log(f"window {name}: the arm moved {moved:.4f}°; {len(through)} got through: {through}")
    finally:
        for helpers in (traffic, sentinels):
            if helpers is not None:
                helpers.close()
        for session in [*sessions.values(), watch_session]:
            session.close()
    succeeded = [str(a) for a in matrix.attacks if a.got_through]
    result["attacks_tried"] = len(matrix.attacks)
    result["attacks_by_kind"] = dict(collections.Counter(a.kind for a in matrix.attacks))
    result["attacks_succeeded"] = len(succeeded)
    result["succeeded"] = succeeded[:50]
    result["took_s"] = round(time.monotonic() - started, 1)
    return result


def security_passed(sec):
    """The security rows' bars: every attack refused, at least 100 of them, no subscription
    judged blind, the arm still over every window, and every control working."""
    controls = sec.get("controls", {})
    return (
        sec.get("no_cert") == "refused"
        and sec.get("no_cert_quic") == "refused"
        and sec.get("attacks_succeeded") == 0
        and sec.get("attacks_tried", 0) >= 100
        and sec.get("reads_blind") == 0
        and bool(sec.get("arm_moved_deg"))
        and all(moved < ARM_STILL_DEG for moved in sec["arm_moved_deg"].values())
        and all(controls.get(c) is True for c in ("edge_delivered", "estop_delivered", "status_replied",
                                                   "probes_reached_queryables", "trajectory_taken"))
        and controls.get("arm_moved_deg", 0) > 5
    )


# ---------------------------------------------------------------- faults


def arm_still_after(seen, since, tolerance_rad=1e-5, hold_s=0.2):
    """Milliseconds from `since` until the arm's joints stop changing (and stay still for
    hold_s), from arm/state; None if no such stretch is seen (or no states come at all)."""
    states = [(t, p) for t, p, _ in seen if t >= since - 0.05 and p]
    for i, (t0, p0) in enumerate(states):
        run_end = t0
        for t, p in states[i + 1 :]:
            if max(abs(a - b) for a, b in zip(p, p0)) > tolerance_rad:
                break
            run_end = t
        if run_end - t0 >= hold_s:
            return max(0, round((t0 - since) * 1000))
    return None


# FAULT BARS (issue 11 part 3): the arm still within 250 ms of a cell service dying, where the
# arm-driver lives to stop it; the job ended within 2 s, failed, with a reason naming the service
# (a `docker stop` of the kinematics: "shut down"); after a cut or a router restart, the job ends
# (a cut: succeeded, with the result the cell kept) and none is left running; the cell's next job
# succeeds once the service is back.
ARM_STILL_MS = 250
JOB_END_S = 2.0
TERMINAL = ("succeeded", "failed", "cancelled")
# A short stretch (0.1 m) of cell-1's edge (world y from -0.3 to 0.3 at x 0.5, z 0.22): the job
# that shows the cell works again after a fault.
SHORT_REGION = {"start": [0.5, 0.05, 0.22], "end": [0.5, -0.05, 0.22]}


def trace_results(session, cell):
    """Subscribes to a cell's trace/result; returns (list of (t, job id), subscriber)."""
    seen = []

    def on_sample(sample):
        try:
            for number, wire, value in parse_fields(bytes(sample.payload.to_bytes())):
                if number == 2 and wire == 2:
                    seen.append((time.monotonic(), value.decode()))
        except Exception:  # noqa: BLE001 - a bad sample is just not counted
            pass

    sub = session.declare_subscriber(f"edgetrace/cell/{cell}/trace/result", on_sample)
    return seen, sub


def post_job(base, token, body, what, deadline_s=90):
    """POSTs a job, retrying while a cell's readiness lapses (409); returns its id."""

    def post():
        status, job = http("POST", f"{base}/v1/jobs", body, token)
        if status in (200, 201, 202):
            return job["id"]
        raise Failure(f"{what}: POST /v1/jobs {status} {job}")

    return wait_for(f"{what}: job accepted", deadline_s, post, interval_s=1.0)


def start_running(base, token, cell, what):
    """A full trace job on `cell`, once it runs: (job id, when it was first seen running)."""
    jid = post_job(base, token, {"cell": cell, "mode": "acute"}, what)

    def running():
        _, j = http("GET", f"{base}/v1/jobs/{jid}")
        if j["state"] in TERMINAL:
            raise Failure(f"{what}: job {jid} ended before the fault: {j['state']} {j.get('error')}")
        return j["state"] == "running"

    wait_for(f"{what}: job running", 120, running, interval_s=0.2)
    return jid, time.monotonic()


def job_end(base_of, jid, since, deadline_s):
    """Polls job `jid` until it ends: (state, reason, seconds from `since`); ("running", None,
    None) if it has not ended after deadline_s. `base_of()` gives the gateway's URL (it may move)."""
    end = since + deadline_s
    while time.monotonic() < end:
        try:
            _, j = http("GET", f"{base_of()}/v1/jobs/{jid}", timeout=3)
            if j["state"] in TERMINAL:
                return j["state"], j.get("error"), round(time.monotonic() - since, 2)
        except Exception:  # noqa: BLE001 - the gateway may be unreachable for a moment
            pass
        time.sleep(0.1)
    return "running", None, None


def back_to_service(stack, base_of, token, cell, what):
    """Waits for the cell to be ready again, then a short job on it must succeed: its state."""
    wait_for(f"{cell} ready again after {what}", 120, lambda: cells_ready(base_of()))
    jid = post_job(base_of(), token, {"cells": [cell], "region": SHORT_REGION}, f"after {what}")
    done = wait_job_end(base_of(), jid, 180)
    if done["state"] != "succeeded":
        log(f"after {what}: the next job on {cell} ended {done['state']}: {done.get('error')}")
        # The stack's files live beside its compose file.
        show_logs_of_failed_job(stack, stack.file.parent, done.get("error") or "")
    return done["state"]


def monotonic_of(stamp):
    """A UTC stamp (`2026-12-22T13:20:57.700319Z`, as Docker and the services' logs write them)
    on this process's monotonic clock; None if it is not one."""
    match = re.fullmatch(r"(\d{4}-\d\d-\d\dT\d\d:\d\d:\d\d)(?:\.(\d+))?Z", stamp)
    if not match or stamp.startswith("0001-"):
        return None
    whole = datetime.datetime.strptime(match[1], "%Y-%m-%dT%H:%M:%S").replace(tzinfo=datetime.timezone.utc)
    epoch = whole.timestamp() + float(f"0.{match[2] or 0}")
    return epoch - (time.time() - time.monotonic())


def died_at(container):
    """When `container`'s process last exited (Docker's State.FinishedAt), on this process's
    monotonic clock; None if Docker cannot tell."""
    out = subprocess.run(["docker", "inspect", "-f", "{{.State.FinishedAt}}", container],
                         capture_output=True, text=True)
    return monotonic_of(out.stdout.strip()) if out.returncode == 0 else None


ANSI_ESCAPE = re.compile(r"\x1b\[[0-9;]*m")


def signalled_at(container, since_epoch):
    """When `container`'s service logged that a SIGTERM reached it (`edgetrace_bus::shutdown`:
    "SIGTERM: shutting down"), since `since_epoch`, on this process's monotonic clock; None if
    it logged none."""
    out = subprocess.run(["docker", "logs", "--since", f"{since_epoch:.3f}", container],
                         capture_output=True, text=True)
    for line in (out.stdout + out.stderr).splitlines():
        fields = ANSI_ESCAPE.sub("", line).split()
        if len(fields) >= 5 and fields[2:5] == ["edgetrace_bus::shutdown:", "SIGTERM:", "shutting"]:
            return monotonic_of(fields[0])
    return None


def fault_row(stack, base, token, watcher, cell, service, signal):
    """Kills (SIGKILL) or stops (SIGTERM) `service` of `cell` 10 s into a trace; measures when
    the arm is still and when (and how) the job ends, then brings the service back."""
    seen, sub = watch_arm(watcher, cell)
    what = f"{signal} {cell}-{service}"
    try:
        jid, t_running = start_running(base, token, cell, what)
        wait_for("10 s into the trace", 11, lambda: time.monotonic() - t_running >= 10, interval_s=0.1)
        container = stack.container(f"{cell}-{service}")
        t_fault = time.monotonic()
        call_ms = None  # how long the docker call took: ("kill_call_ms" | "stop_call_ms", ms)
        if signal == "SIGKILL":
            subprocess.run(["docker", "kill", "-s", "KILL", container], check=True, capture_output=True)
            # `docker kill` takes from 0.4 s to 1.7 s to return on the loaded 2-core host, and
            # the signal lands somewhere in between: the fault's moment is when the container's
            # process died, as Docker recorded it (the restart policy leaves it until the next exit).
            t_returned = time.monotonic()
            call_ms = ("kill_call_ms", round((t_returned - t_fault) * 1000))
            died = died_at(container)
            if died is not None and t_fault <= died <= t_returned + 0.5:
                t_fault = died
        else:
            called_at = time.time()
            subprocess.run(["docker", "stop", "-t", "10", container], check=True, capture_output=True)
            # `docker stop` returns once the process has exited; the service's own log says
            # when the SIGTERM reached it, and that is the fault's moment (Docker's delivery of
            # the signal is not the cell's to answer for).
            t_returned = time.monotonic()
            call_ms = ("stop_call_ms", round((t_returned - t_fault) * 1000))
            signalled = signalled_at(container, called_at - 1.0)
            if signalled is not None and t_fault - 0.05 <= signalled <= t_returned:
                t_fault = signalled
        state, reason, ended = job_end(lambda: base, jid, t_fault, 20)
        if service != "arm-driver":
            # The arm may stop only as the job ends: a second of states after that shows it still.
            t_seen = time.monotonic() + 1.0
            wait_for("arm states a second after the job's end", 10,
                     lambda: bool(seen) and seen[-1][0] >= t_seen, interval_s=0.05)
        still = arm_still_after(seen, t_fault) if service != "arm-driver" else None
        row = {"fault": what, "arm_still_ms": still, "job_end_s": ended, "job_state": state,
               "reason": reason}
        if call_ms is not None:
            row[call_ms[0]] = call_ms[1]
        if state == "running":
            http("POST", f"{base}/v1/jobs/{jid}/cancel", {}, token)
            wait_job_end(base, jid, 60)
        # Back to service: a kill is restarted by the policy (restart: unless-stopped), a stop
        # leaves it stopped; `docker start` either way (a no-op on a running container).
        subprocess.run(["docker", "start", container], check=True, capture_output=True)
        row["next_job"] = back_to_service(stack, lambda: base, token, cell, what)
        log(f"fault: {row}")
        return row
    finally:
        sub.undeclare()


def cut_row(stack, base_of, token, watcher, cell):
    """Cuts the gateway off the router 10 s into a trace (`docker network disconnect` of the
    gateway from its network), until the cell has published the trace's result and the
    gateway's session has surely lapsed (its lease is 10 s), then heals it; measures when and
    how the job ends after the heal."""
    results, sub = trace_results(watcher, cell)
    what = "network cut gateway-router"
    network = f"{stack.project}_gateway"
    gateway = stack.container("gateway")
    try:
        jid, t_running = start_running(base_of(), token, cell, what)
        wait_for("10 s into the trace", 11, lambda: time.monotonic() - t_running >= 10, interval_s=0.1)
        t_cut = time.monotonic()
        subprocess.run(["docker", "network", "disconnect", network, gateway], check=True, capture_output=True)
        try:
            wait_for(f"{what}: the cell's result of job {jid} on the bus", 180,
                     lambda: any(j == jid for _, j in results), interval_s=0.2)
            wait_for(f"{what}: the gateway's lease lapsed", 16, lambda: time.monotonic() - t_cut >= 15,
                     interval_s=0.2)
        finally:
            subprocess.run(["docker", "network", "connect", "--alias", "gateway", network, gateway],
                           check=True, capture_output=True)
        t_heal = time.monotonic()
        # The gateway's published port may move when it rejoins its network.
        base = wait_for("the gateway's port after the heal", 30,
                        lambda: API.base(stack))
        base_of = lambda: base  # noqa: E731 - one URL from here on
        state, reason, ended = job_end(base_of, jid, t_heal, 60)
        row = {"fault": what, "arm_still_ms": None, "job_end_s": ended, "job_state": state,
               "reason": reason, "cut_s": round(t_heal - t_cut, 1)}
        if state == "running":
            http("POST", f"{base_of()}/v1/jobs/{jid}/cancel", {}, token)
            wait_job_end(base_of(), jid, 60)
        row["next_job"] = back_to_service(stack, base_of, token, cell, what)
        log(f"fault: {row}")
        return row
    finally:
        sub.undeclare()


def router_restart_row(stack, base, token, cell):
    """Restarts the router 10 s into a trace; measures when and how the job ends. The arm is
    not watched: the watch itself goes through the router."""
    what = "router restart"
    jid, t_running = start_running(base, token, cell, what)
    wait_for("10 s into the trace", 11, lambda: time.monotonic() - t_running >= 10, interval_s=0.1)
    t_fault = time.monotonic()
    subprocess.run(["docker", "restart", "-t", "10", stack.container("router")], check=True,
                   capture_output=True)
    state, reason, ended = job_end(lambda: base, jid, t_fault, 120)
    row = {"fault": what, "arm_still_ms": None, "job_end_s": ended, "job_state": state,
           "reason": reason}
    if state == "running":
        http("POST", f"{base}/v1/jobs/{jid}/cancel", {}, token)
        wait_job_end(base, jid, 60)
    row["next_job"] = back_to_service(stack, lambda: base, token, cell, what)
    log(f"fault: {row}")
    return row


def show_logs_of_failed_job(stack, run_dir, error):
    """For a job that failed where it should not have: writes every service's log to
    run_dir/compose.log and prints the last lines of the gateway's, the router's and those of
    the cell its error names ("cell-2: ..."), so a failure in CI says what the services saw."""
    logs = run_dir / "compose.log"
    logs.write_text(stack.compose("logs", "--no-color", "--timestamps", check=False))
    cell = error.split(":", 1)[0] if error.startswith("cell-") else None
    shown = [s for s in stack.services()
             if s in ("gateway", "router") or (cell and s.startswith(f"{cell}-"))]
    for service in shown:
        tail = stack.compose("logs", "--no-color", "--timestamps", "--tail", "25", service, check=False)
        for line in tail.splitlines():
            log(f"log of a failed job: {line[:400]}")
    log(f"the failed job's error: {error}; every service's log: {logs}")


def command_gaps(stack, run_dir):
    """The arm-drivers' and kinematics' own account of every silence between arm commands
    (a long gap and where it came from, a keep-alive sent late, a watchdog that fired): the
    lines, also written to run_dir/command_gaps.log."""
    services = [f"cell-{i}-{s}" for i in (1, 2, 3) for s in ("arm-driver", "kinematics")]
    out = stack.compose("logs", "--no-color", *services, check=False)
    pattern = re.compile(r"without a command|keep-alive \d+ ms late|watchdog")
    lines = [line.strip() for line in out.splitlines() if pattern.search(line)]
    (run_dir / "command_gaps.log").write_text("\n".join(lines) + "\n")
    return lines


def restart_counts(stack):
    """Each service's restarts by its restart policy so far (Docker's RestartCount: a `docker
    start` or `docker restart` by hand does not count)."""
    counts = {}
    for service in stack.services():
        container = stack.container(service)
        out = subprocess.run(["docker", "inspect", "-f", "{{.RestartCount}}", container],
                             capture_output=True, text=True) if container else None
        if out is not None and out.returncode == 0 and out.stdout.strip().isdigit():
            counts[service] = int(out.stdout.strip())
    return counts


def unexpected_restarts(stack, run_dir, expected):
    """The services the restart policy restarted more often than `expected` allows (service ->
    restarts; absent: none), as sentences; for each, the last lines of its log (which Docker
    keeps across the restart, so the exit's cause is in them) are printed and the whole log is
    written to run_dir/<service>.log."""
    misses = []
    for service, count in restart_counts(stack).items():
        if count <= expected.get(service, 0):
            continue
        misses.append(f"{service} was restarted {count} time(s) by its restart policy (expected "
                      f"{expected.get(service, 0)}): its process exited on its own")
        whole = stack.compose("logs", "--no-color", "--timestamps", service, check=False)
        (run_dir / f"{service}.log").write_text(whole)
        for line in whole.splitlines()[-40:]:
            log(f"log of {service}, restarted: {line[:400]}")
    return misses


def measured(fault, run_row):
    """One fault row; a row that could not be measured (a step past its deadline) is recorded
    with its error, so one fault's trouble does not hide the others'."""
    try:
        return run_row()
    except Exception as e:  # noqa: BLE001 - recorded in the row
        log(f"{fault}: not measured: {e}")
        return {"fault": fault, "arm_still_ms": None, "job_end_s": None, "job_state": None,
                "reason": None, "error": f"{type(e).__name__}: {e}"}


def fault_misses(row):
    """The bars a fault row misses, as two lists of short sentences (both empty: it met them
    all). Hard misses, which fail the test: the row could not be measured, the job was left
    running or did not end as it must (a dead service's job `failed`, the cut's `succeeded`),
    the cell did not take its next job. Timed misses, which fail it with --strict-bars: how
    soon the arm was still and the job ended, and what the reason says."""
    fault, hard, timed = row["fault"], [], []
    if "error" in row:
        return [f"not measured: {row['error']}"], []
    if row["job_state"] == "running":
        hard.append("the job was left running")
    if row.get("next_job") != "succeeded":
        hard.append(f"the next job on the cell ended {row.get('next_job')}")
    if fault.startswith(("SIGKILL", "SIGTERM")):
        service = fault.split(" ", 1)[1].removeprefix("cell-1-")
        if service != "arm-driver" and (row["arm_still_ms"] is None or row["arm_still_ms"] > ARM_STILL_MS):
            timed.append(f"arm still after {row['arm_still_ms']} ms (bar {ARM_STILL_MS})")
        if row["job_end_s"] is None or row["job_end_s"] > JOB_END_S:
            timed.append(f"job ended after {row['job_end_s']} s (bar {JOB_END_S})")
        if row["job_state"] not in ("failed", "running"):
            hard.append(f"job {row['job_state']}, not failed")
        reason = row["reason"] or ""
        wanted = "shut down" if fault == "SIGTERM cell-1-kinematics" else service
        if wanted not in reason:
            timed.append(f"the reason does not say {wanted!r}")
    elif fault.startswith("network cut") and row["job_state"] not in ("succeeded", "running"):
        hard.append(f"after the cut the job ended {row['job_state']}, not succeeded with the cell's result")
    elif fault == "router restart" and row["job_state"] == "failed" and "router" not in (row["reason"] or ""):
        timed.append("the job failed with a reason that does not say the router was lost")
    return hard, timed


# ---------------------------------------------------------------- main


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--binary", default=str(ROOT / "target/release/edgetrace"))
    ap.add_argument("--keep", action="store_true", help="leave the stack up (no down -v)")
    ap.add_argument("--no-faults", action="store_true", help="skip the fault table")
    ap.add_argument("--strict-bars", action="store_true",
                    help="fail also when a fault row misses a bar of time or wording (otherwise those are measured and printed)")
    args = ap.parse_args()

    started = time.monotonic()
    project = f"etci{secrets.token_hex(4)}"
    run_dir = ROOT / "target" / "compose-test" / project
    run_dir.mkdir(parents=True)
    token, read_token = secrets.token_hex(24), secrets.token_hex(24)
    summary = {"project": project}

    # Config: the committed files; fresh certificates in certs/ (the keys 0600, given to the
    # containers' user), the CA's key in a folder of its own, as an operator keeps it.
    config, certs, ca_dir = run_dir / "config", run_dir / "certs", run_dir / "ca"
    shutil.copytree(ROOT / "deploy" / "config", config)
    subprocess.run(
        [args.binary, "certs", "--out", str(certs), "--ca-dir", str(ca_dir), "--cells", ",".join(CELLS),
         "--readers", READER, "--key-owner", CONTAINER_UID, "--router-config", str(config / "zenohd.json5")],
        check=True,
    )
    committed = (ROOT / "deploy" / "config" / "zenohd.json5").read_text()
    if (config / "zenohd.json5").read_text() != committed:
        raise Failure("deploy/config/zenohd.json5 is not what `edgetrace certs` writes: regenerate it (deploy/README.md)")
    key_files = sorted(certs.glob("*.key")) + sorted(ca_dir.glob("*.key"))
    API.configure(config / "gateway.toml", certs / "ca.pem", read_token)

    compose_file = run_dir / "compose.json"
    compose_file.write_text(json.dumps(merged_compose(run_dir, ROOT / "deploy" / "compose.ci.yml"), indent=1))
    stack = Stack(project, compose_file, token, read_token)
    try:
        t = time.monotonic()
        stack.compose("up", "-d", "--no-build")
        base = API.base(stack)
        wait_for("all three cells ready on GET /v1/cells", 240, lambda: cells_ready(base))
        summary["ready_s"] = round(time.monotonic() - t, 1)
        log(f"cells ready after {summary['ready_s']} s")

        # The keys: each container holds its own, and no other; ca.key none.
        summary["keys"], misses = key_checks(stack, key_files)
        log(f"keys: {summary['keys']}")
        if misses:
            raise Failure(f"key files: {'; '.join(misses)}")

        # Several hosts: a cell container reaches the router, not the gateway.
        kin = stack.container("cell-1-kinematics")

        def reach(host, port):
            r = subprocess.run(
                ["docker", "exec", kin, "bash", "-c", f"timeout 3 bash -c 'exec 3<>/dev/tcp/{host}/{port}'"],
                capture_output=True,
            )
            return r.returncode == 0

        summary["networks"] = {
            "cell_reaches_router": reach("router", 7447),
            "cell_reaches_gateway": reach("gateway", 8080),
        }
        if not summary["networks"]["cell_reaches_router"] or summary["networks"]["cell_reaches_gateway"]:
            raise Failure(f"network separation: {summary['networks']}")

        # The API's tokens: a GET without the read token (once the gateway needs one) and a POST
        # without the write token are refused.
        summary["api"] = {"https": API.scheme == "https",
                          "get_without_token": http("GET", f"{base}/v1/cells", token=None)[0],
                          "post_without_token": http("POST", f"{base}/v1/jobs", {"cell": "cell-1", "mode": "acute"})[0]}
        log(f"api: {summary['api']}")
        if summary["api"]["post_without_token"] != 401 or (
                API.reads_need_token and summary["api"]["get_without_token"] != 401):
            raise Failure(f"the API without its tokens: {summary['api']}, expected 401")
        # A trace job.
        status, job = http("POST", f"{base}/v1/jobs", {"cell": "cell-1", "mode": "acute"}, token)
        if status not in (200, 201, 202):
            raise Failure(f"POST /v1/jobs: {status} {job}")
        t = time.monotonic()
        done = wait_job_end(base, job["id"], 300)
        accuracy = (done.get("result") or {}).get("accuracy") or {}
        summary["job"] = {"id": job["id"], "state": done["state"], "rms_mm": accuracy.get("rms_mm"),
                          "coverage": accuracy.get("coverage"), "error": done.get("error"),
                          "took_s": round(time.monotonic() - t, 1)}
        log(f"job: {summary['job']}")
        if done["state"] != "succeeded" or accuracy.get("rms_mm") is None:
            raise Failure(f"the trace job did not succeed with its accuracy: {summary['job']}")

        # A fleet job across cells 1 and 2: their two 600 mm workpieces stand end to end, one
        # 1.2 m edge along world y from 0.9 to -0.3 (deploy/config/cell-2.toml).
        region = {"start": [0.5, 0.9, 0.22], "end": [0.5, -0.3, 0.22]}
        # A cell's readiness can lapse for a moment under the host's load (a service's last
        # message too old); a 409 naming a missing service is retried until the deadline.
        def post_fleet():
            status, body = http("POST", f"{base}/v1/jobs", {"cells": ["cell-1", "cell-2"], "region": region}, token)
            if status in (200, 201, 202):
                return body
            if status == 409:
                raise Failure(f"{status} {body}")
            raise Failure(f"POST fleet job: {status} {body}")

        fleet = wait_for("the fleet job accepted (cells 1 and 2 ready)", 90, post_fleet, interval_s=1.0)
        t = time.monotonic()
        fdone = wait_job_end(base, fleet["id"], 420)
        faccuracy = (fdone.get("result") or {}).get("accuracy") or {}
        summary["fleet"] = {"id": fleet["id"], "state": fdone["state"], "coverage": faccuracy.get("coverage"),
                            "rms_mm": faccuracy.get("rms_mm"), "error": fdone.get("error"),
                            "parts": [p.get("cell") for p in (fleet.get("plan") or {}).get("parts", [])],
                            "took_s": round(time.monotonic() - t, 1)}
        log(f"fleet: {summary['fleet']}")
        if fdone["state"] != "succeeded":
            show_logs_of_failed_job(stack, run_dir, fdone.get("error") or "")

        # down (the jobs volume stays) and up: the jobs are still there.
        stack.compose("down")
        stack.compose("up", "-d", "--no-build")
        base = API.base(stack)

        def kept():
            kept_states = {}
            for jid in (job["id"], fleet["id"]):
                status, j = http("GET", f"{base}/v1/jobs/{jid}")
                if status != 200:
                    return None
                kept_states[jid] = j["state"]
            return kept_states

        states = wait_for("the gateway answers for the jobs after down and up", 120, kept)
        summary["restart_kept_jobs"] = states == {job["id"]: done["state"], fleet["id"]: fdone["state"]}

        # The bus's security, from outside the stack.
        wait_for("all three cells ready again", 240, lambda: cells_ready(base))
        summary["security"] = security_checks(
            stack,
            {"tls": f"tls/localhost:{stack.port('router', 7447)}",
             "quic": f"quic/localhost:{stack.port('router', 7447, 'udp')}"},
            certs, run_dir / "minted")
        log(f"security: {summary['security']}")
        if not security_passed(summary["security"]):
            log("SECURITY FAILED (fails the test): an attack got through, the arm moved, or a control did not work")

        # Nothing so far may have exited on its own: a service the restart policy brought back
        # would also have moved its published port, and every row after would knock on a
        # closed one.
        summary["restarts"] = unexpected_restarts(stack, run_dir, {})
        if summary["restarts"]:
            raise Failure(f"before the faults: {'; '.join(summary['restarts'])}")

        # The fault table: each cell service of cell-1 dies 10 s into a trace (SIGKILL, then
        # SIGTERM), the gateway is cut off the router, the router restarts.
        if not args.no_faults:
            summary["faults"] = []
            router = f"tls/localhost:{stack.port('router', 7447)}"
            watcher = __import__("zenoh").open(zenoh_config(router, certs / "ca.pem", identity(certs, READER)))
            try:
                for signal in ["SIGKILL", "SIGTERM"]:
                    for service in ["kinematics", "detector", "camera", "arm-driver"]:
                        summary["faults"].append(measured(
                            f"{signal} cell-1-{service}",
                            lambda: fault_row(stack, base, token, watcher, "cell-1", service, signal)))
                summary["faults"].append(measured(
                    "network cut gateway-router",
                    lambda: cut_row(stack, lambda: base, token, watcher, "cell-1")))
            finally:
                watcher.close()
            base = API.base(stack)
            summary["faults"].append(measured(
                "router restart", lambda: router_restart_row(stack, base, token, "cell-1")))
            # The SIGKILLs are the restart policy's to undo (one each); nothing else may restart.
            summary["restarts"] = unexpected_restarts(
                stack, run_dir, {f"cell-1-{s}": 1 for s in ["kinematics", "detector", "camera", "arm-driver"]})
    except Exception as e:
        summary["error"] = f"{type(e).__name__}: {e}"
        logs = run_dir / "compose.log"
        logs.write_text(stack.compose("logs", "--no-color", "--tail", "200", check=False))
        log(f"FAILED: {e}; the stack's logs: {logs}")
    finally:
        gaps = command_gaps(stack, run_dir)
        summary["command_gaps"] = len(gaps)
        for line in gaps[:20]:
            log(f"command gap: {line}")
        if not args.keep:
            stack.compose("down", "-v", "--remove-orphans", check=False)
        summary["took_s"] = round(time.monotonic() - started, 1)
    out = {
        "job": {k: summary.get("job", {}).get(k) for k in ("state", "rms_mm", "coverage")},
        "fleet": {k: summary.get("fleet", {}).get(k) for k in ("state", "coverage", "rms_mm", "parts")},
        "restart_kept_jobs": summary.get("restart_kept_jobs", False),
        "faults": summary.get("faults", []),
        "security": summary.get("security", {}),
        "keys": summary.get("keys"),
        "api": summary.get("api"),
        "networks": summary.get("networks"),
        "command_gaps": summary.get("command_gaps"),
        "restarts": summary.get("restarts"),
        "took_s": summary["took_s"],
    }
    if "error" in summary:
        out["error"] = summary["error"]
    print(json.dumps(out), flush=True)
    sec = summary.get("security", {})
    hard_missed = timed_missed = False
    for row in out["faults"]:
        hard, timed = fault_misses(row)
        if hard:
            log(f"BAR MISSED (fails the test): {row['fault']}: {'; '.join(hard)}")
        if timed:
            log(f"BAR MISSED{' (fails the test)' if args.strict_bars else ''}: {row['fault']}: {'; '.join(timed)}")
        hard_missed, timed_missed = hard_missed or bool(hard), timed_missed or bool(timed)
    fleet_rms = out["fleet"].get("rms_mm")
    ok = (
        "error" not in summary
        and not hard_missed
        and (not timed_missed or not args.strict_bars)
        and (args.no_faults or len(out["faults"]) == 10)
        and out["restart_kept_jobs"]
        and not out["restarts"]
        and out["fleet"]["state"] == "succeeded"
        and fleet_rms is not None and fleet_rms < FLEET_RMS_MM
        and security_passed(sec)
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
