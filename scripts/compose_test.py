#!/usr/bin/env python3
"""The compose test: the repo's docker-compose.yml, for real, on this Docker engine.

scripts/compose-test.sh builds the images (scripts/compose-images.sh) and runs this with the
tools' venv (PyYAML, eclipse-zenoh). Steps, each waiting on a condition with a deadline:

1. A run folder under target/compose-test/: a copy of deploy/config with fresh certificates
   (`edgetrace certs`, which also rewrites the router config: it must come out identical to the
   committed deploy/config/zenohd.json5), and the compose file: docker-compose.yml with
   deploy/compose.ci.yml's keys replacing its own (images, ephemeral ports, one network each
   for the gateway and every cell, the router on all).
2. `docker-compose up`; GET /v1/cells until all three cells are ready; a cell container cannot
   reach the gateway, only the router.
3. A trace job on cell-1 with the token: `succeeded`, with its accuracy.
4. A fleet job across cells 1 and 2 (their workpieces end to end): its state and coverage.
5. `docker-compose down` (keeping the jobs volume) and `up`: both jobs are still there.
6. The bus's security, with Zenoh clients from outside the stack on the router's published
   port: no certificate is refused; cell-2's kinematics certificate cannot move cell-1's arm
   (measured on cell-1's arm/state: it does not move), while cell-1's own kinematics
   certificate, as a control, does move it; a stolen read-only certificate can subscribe but
   cannot publish.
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
import datetime
import json
import math
import os
import re
import secrets
import shutil
import struct
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parent.parent
# The fleet job's RMS against the workpieces' truth must be millimetre-level.
FLEET_RMS_MM = 2.0
CELLS = ["cell-1", "cell-2", "cell-3"]
READER = "viewer"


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
    base = yaml.safe_load((ROOT / "docker-compose.yml").read_text())
    override = yaml.safe_load(override_path.read_text())
    base.pop("name", None)  # Compose v2 only; the test passes -p
    config = str(run_dir / "config")
    for name, service in base["services"].items():
        service.pop("build", None)
        service.update(override["services"].get(name, {}))
        service["volumes"] = [
            v.replace("./deploy/config", config) for v in service.get("volumes", [])
        ]
    missing = set(override["services"]) - set(base["services"])
    if missing:
        raise Failure(f"deploy/compose.ci.yml names services docker-compose.yml lacks: {missing}")
    base["networks"] = override["networks"]
    # docker-compose 1.29 wants a file version for named networks and the rest.
    base["version"] = "3.8"
    return {k: v for k, v in base.items() if not k.startswith("x-")}


class Stack:
    def __init__(self, project, compose_file, token):
        self.project = project
        self.file = compose_file
        self.env = dict(os.environ, EDGETRACE_TOKEN=token, COMPOSE_INTERACTIVE_NO_CLI="1")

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


# ---------------------------------------------------------------- HTTP


def http(method, url, body=None, token=None, timeout=10):
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method)
    req.add_header("content-type", "application/json")
    if token:
        req.add_header("authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            return resp.status, json.loads(resp.read() or b"null")
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"null")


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


def arm_trajectory(cell, trajectory_id, points):
    """ArmCommand{header, trajectory: JointTrajectory{trajectory_id, points[{positions, t}]}}."""
    header = field_len(1, cell.encode()) + field_varint(2, 1) + field_varint(3, time.time_ns())
    body = field_varint(1, trajectory_id)
    for positions, t in points:
        packed = b"".join(struct.pack("<d", p) for p in positions)
        body += field_len(2, field_len(1, packed) + field_double(2, t))
    return field_len(1, header) + field_len(2, body)


def arm_keep_alive(cell, trajectory_id, sequence):
    """ArmCommand{header, keep_alive: KeepAlive{trajectory_id}}: feeds the driver's watchdog."""
    header = field_len(1, cell.encode()) + field_varint(2, sequence) + field_varint(3, time.time_ns())
    return field_len(1, header) + field_len(4, field_varint(1, trajectory_id))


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


def zenoh_config(router, certs, name, timeout_ms=5000):
    """A client config for the router at `router` (an endpoint, tls/... or quic/...)."""
    import zenoh

    tls = {"root_ca_certificate": str(certs / "ca.pem")}
    if name:
        tls.update(
            connect_certificate=str(certs / f"{name}.pem"),
            connect_private_key=str(certs / f"{name}.key"),
            enable_mtls=True,
        )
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


def moved_deg(seen, since):
    """The largest joint change (degrees) among arm states after `since`, from the first one."""
    after = [p for t, p, _ in seen if t >= since and p]
    if len(after) < 2:
        raise Failure(f"only {len(after)} arm states after the command: the watch is blind")
    first = after[0]
    return max(
        math.degrees(abs(a - b)) for state in after for a, b in zip(state, first)
    )


def try_to_move(router, certs, name, cell, watch_session, trajectory_id, observe_s=3.5):
    """Sends cell's arm a 10-degree joint-1 move holding `name`'s certificate; the degrees it moved."""
    import zenoh

    seen, sub = watch_arm(watch_session, cell)
    try:
        wait_for(f"{cell} arm states", 10, lambda: len(seen) >= 5, interval_s=0.1)
        start = list(seen[-1][1])
        target = list(start)
        target[0] += 0.1745  # 10 degrees on joint 1
        session = zenoh.open(zenoh_config(router, certs, name))
        try:
            pub = session.declare_publisher(f"edgetrace/cell/{cell}/arm/command")
            sent_at = time.monotonic()
            # A smooth (cosine) 2 s move, within the driver's velocity and acceleration limits.
            points = []
            for k in range(1, 21):
                t = k * 0.1
                f = (1 - math.cos(math.pi * t / 2.0)) / 2
                points.append(([a + f * (b - a) for a, b in zip(start, target)], t))
            pub.put(arm_trajectory(cell, trajectory_id, points))
            # Observe for a fixed window (the claim is about what happens in it), feeding the
            # watchdog at 20 Hz as a real commander would.
            end = sent_at + observe_s
            sequence = 2
            while time.monotonic() < end:
                pub.put(arm_keep_alive(cell, trajectory_id, sequence))
                sequence += 1
                time.sleep(0.05)
            took = any(tr == trajectory_id for _, _, tr in seen)
            return moved_deg(seen, sent_at), took
        finally:
            session.close()
    finally:
        sub.undeclare()


def security_checks(tls_router, quic_router, certs):
    """The security rows: `tls_router` and `quic_router` are the router's two endpoints."""
    import zenoh

    result = {}
    # 1. No certificate: the TLS handshake fails (mTLS), so the session never opens; on the
    # router's QUIC endpoint (the cameras' frames) as on its TLS one.
    for field, router in (("no_cert", tls_router), ("no_cert_quic", quic_router)):
        try:
            s = zenoh.open(zenoh_config(router, certs, None, timeout_ms=3000))
            s.close()
            result[field] = "accepted"
        except Exception as e:  # noqa: BLE001 - the refusal is the expected outcome
            log(f"no certificate on {router}: refused ({e})")
            result[field] = "refused"

    # A reader (read-only certificate) watches cell-1's arm throughout.
    watcher = zenoh.open(zenoh_config(tls_router, certs, READER))
    try:
        # 2. cell-2's kinematics certificate against cell-1's arm.
        moved, took = try_to_move(tls_router, certs, "cell-2-kinematics", "cell-1", watcher, 900001)
        result["wrong_cert_arm_moved_deg"] = round(moved, 3)
        result["wrong_cert_trajectory_taken"] = took
        # The same over QUIC: the access control knows a certificate's common name on either.
        moved, took = try_to_move(quic_router, certs, "cell-2-kinematics", "cell-1", watcher, 900004)
        result["wrong_cert_quic_arm_moved_deg"] = round(moved, 3)
        # 3. A stolen reader certificate: it can read (the watch above), not publish.
        moved, took = try_to_move(tls_router, certs, READER, "cell-1", watcher, 900002)
        result["reader_cert_arm_moved_deg"] = round(moved, 3)
        result["reader_cert_trajectory_taken"] = took
        result["reader_can_subscribe"] = True
        # Control: the same command with cell-1's own kinematics certificate does move it, so
        # the zeros above are the access control's doing, not a blind measurement.
        moved, took = try_to_move(tls_router, certs, "cell-1-kinematics", "cell-1", watcher, 900003)
        result["control_right_cert_arm_moved_deg"] = round(moved, 3)
        result["control_trajectory_taken"] = took
    finally:
        watcher.close()
    return result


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
                        lambda: f"http://127.0.0.1:{stack.port('gateway', 8080)}")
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
    token = secrets.token_hex(24)
    summary = {"project": project}

    # Config: the committed files and fresh certificates.
    config = run_dir / "config"
    shutil.copytree(ROOT / "deploy" / "config", config)
    shutil.rmtree(config / "certs", ignore_errors=True)
    certs = config / "certs"
    subprocess.run(
        [args.binary, "certs", "--out", str(certs), "--cells", ",".join(CELLS),
         "--readers", READER, "--router-config", str(config / "zenohd.json5")],
        check=True,
    )
    committed = (ROOT / "deploy" / "config" / "zenohd.json5").read_text()
    if (config / "zenohd.json5").read_text() != committed:
        raise Failure("deploy/config/zenohd.json5 is not what `edgetrace certs` writes: regenerate it (deploy/README.md)")
    # The containers run as the image's `edgetrace` user: the files must be readable by it.
    for path in [run_dir, *run_dir.rglob("*")]:
        path.chmod(0o755 if path.is_dir() else 0o644)

    compose_file = run_dir / "compose.json"
    compose_file.write_text(json.dumps(merged_compose(run_dir, ROOT / "deploy" / "compose.ci.yml"), indent=1))
    stack = Stack(project, compose_file, token)
    try:
        t = time.monotonic()
        stack.compose("up", "-d", "--no-build")
        gw = stack.port("gateway", 8080)
        base = f"http://127.0.0.1:{gw}"
        wait_for("all three cells ready on GET /v1/cells", 240, lambda: cells_ready(base))
        summary["ready_s"] = round(time.monotonic() - t, 1)
        log(f"cells ready after {summary['ready_s']} s")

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

        # A trace job; a POST without the token is refused first.
        status, _ = http("POST", f"{base}/v1/jobs", {"cell": "cell-1", "mode": "acute"})
        if status != 401:
            raise Failure(f"POST /v1/jobs without the token: {status}, expected 401")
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

        # down (the jobs volume stays) and up: the jobs are still there.
        stack.compose("down")
        stack.compose("up", "-d", "--no-build")
        base = f"http://127.0.0.1:{stack.port('gateway', 8080)}"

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
            f"tls/localhost:{stack.port('router', 7447)}",
            f"quic/localhost:{stack.port('router', 7447, 'udp')}",
            certs,
        )
        log(f"security: {summary['security']}")

        # The fault table: each cell service of cell-1 dies 10 s into a trace (SIGKILL, then
        # SIGTERM), the gateway is cut off the router, the router restarts.
        if not args.no_faults:
            summary["faults"] = []
            router = f"tls/localhost:{stack.port('router', 7447)}"
            watcher = __import__("zenoh").open(zenoh_config(router, certs, READER))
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
            base = f"http://127.0.0.1:{stack.port('gateway', 8080)}"
            summary["faults"].append(measured(
                "router restart", lambda: router_restart_row(stack, base, token, "cell-1")))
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
        "networks": summary.get("networks"),
        "command_gaps": summary.get("command_gaps"),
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
        and out["fleet"]["state"] == "succeeded"
        and fleet_rms is not None and fleet_rms < FLEET_RMS_MM
        and sec.get("no_cert") == "refused"
        and sec.get("no_cert_quic") == "refused"
        and sec.get("wrong_cert_arm_moved_deg", 1) < 0.5
        and sec.get("wrong_cert_quic_arm_moved_deg", 1) < 0.5
        and sec.get("reader_cert_arm_moved_deg", 1) < 0.5
        and sec.get("control_right_cert_arm_moved_deg", 0) > 5
    )
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
