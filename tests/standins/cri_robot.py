#!/usr/bin/env python3
"""A stand-in for an igus Robot Control (CPR Mover6) speaking CRI over TCP, for tests.

Python 3 standard library only. Written from the CRI protocol as documented (V17 framing:
frames ``CRISTART <counter> <TYPE> ... CRIEND``, each side counting 1..9999 and wrapping) and
the public descriptions of the controller's behaviour, not from any client:

* listens on 127.0.0.1, port 0 (or ``--port``), and prints ``listening on <port>`` as its
  first line on stdout; several clients may connect, one after another or at once;
* sends every client a STATUS frame at ``--status-hz`` (20) with MODE, POSJOINTSETPOINT,
  POSJOINTCURRENT (16 values, degrees), POSCARTROBOT, POSCARTPLATTFORM, OVERRIDE, DIN, DOUT,
  ESTOP (bit 0: e-stop circuit closed, bit 1: main relay on), SUPPLY, CURRENTALL,
  CURRENTJOINTS, ERROR (summary word, then one error byte per axis: bit 1 e-stop / low
  voltage, bit 2 motor not enabled) and KINSTATE (0 ok, 13/14 joint at its min/max limit,
  99 motion not allowed);
* answers each ``CMD`` with ``CMDACK <client counter>`` or ``CMDERROR <client counter>
  <reason>``: Connect, Disconnect, SetActive, Reset, Enable, Disable, MotionTypeJoint /
  CartBase / CartTool / Platform, Override, ``Move Joint <9 axes, deg> <velocity %> [acc %]``
  (EXECACK when it starts, EXECEND when it arrives) and ``Move Stop``;
* moves only after Reset and then Enable; an emergency stop or an error latches until the
  cause is gone and a Reset clears it;
* integrates ``ALIVEJOG`` joint velocities (percent of each joint's maximum speed, scaled by
  the override) in joint mode on six simulated joints with the Mover6's speeds (30, 30, 30,
  30, 40, 100 deg/s), software limits and an acceleration limit (``--accel``, deg/s^2);
* stops jogging when no ALIVEJOG arrived for ``--watchdog`` seconds (0.2), as the
  controller's watchdog does.

Control channel, one line on stdin each (answered ``ok <line>`` on stdout):
``estop`` press the emergency stop; ``clear`` release it; ``error <text>`` a drive error
(summary ``<text>``, spaces as ``_``); ``drop`` close every client connection;
``override <percent>``. End of stdin ends the process.
"""

import argparse
import socket
import sys
import threading
import time

MAX_SPEED = [30.0, 30.0, 30.0, 30.0, 40.0, 100.0]  # deg/s
LIMITS = [(-130.0, 130.0), (-50.0, 60.0), (-110.0, 75.0), (-140.0, 140.0), (-70.0, 60.0),
          (-120.0, 120.0)]
AXES = 16          # values in every joint array of a STATUS
JOG_AXES = 9       # A1..A6, E1..E3 in ALIVEJOG and Move Joint
PHYSICS_HZ = 250.0

BIT_ESTOP = 1 << 1
BIT_MNE = 1 << 2


def out(line):
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


class Counter:
    def __init__(self):
        self.lock = threading.Lock()
        self.value = 1

    def next(self):
        with self.lock:
            v = self.value
            self.value = 1 if v >= 9999 else v + 1
            return v


class Robot:
    def __init__(self, initial, accel, watchdog):
        self.lock = threading.Lock()
        self.pos = list(initial)
        self.vel = [0.0] * 6
        self.accel = accel
        self.watchdog = watchdog
        self.jog = [0.0] * JOG_AXES
        self.jog_at = 0.0
        self.mode = "joint"
        self.override = 100.0
        self.enabled = False
        self.reset_needed = True
        self.estop_pressed = False
        self.estop_latched = False
        self.error = None
        self.kinstate = 0
        self.move = None  # (target, velocity per joint, client)

    # -- state as STATUS shows it (lock held) --

    def summary(self):
        if self.error is not None:
            return self.error
        if self.estop_pressed or self.estop_latched:
            return "EStop"
        if not self.enabled:
            return "MNE"
        return "NoError"

    def axis_errors(self):
        bits = 0
        if self.estop_pressed:
            bits |= BIT_ESTOP
        if not self.enabled:
            bits |= BIT_MNE
        return [bits] * 6 + [0] * (AXES - 6)

    def estop_bits(self):
        return (0 if self.estop_pressed else 1) | (2 if self.enabled else 0)

    def can_move(self):
        return self.enabled and not self.estop_pressed and self.error is None

    def halt(self):
        """Drives off: motion ends at once (lock held)."""
        self.enabled = False
        self.vel = [0.0] * 6
        self.jog = [0.0] * JOG_AXES
        self.move = None

    # -- physics --

    def step(self, dt, now):
        """Advances the joints by dt; returns the client whose Move Joint arrived, if any."""
        arrived = None
        with self.lock:
            wanted = [0.0] * 6
            if self.can_move():
                if self.move is not None:
                    target, speed, _ = self.move
                    for j in range(6):
                        d = target[j] - self.pos[j]
                        # Cruise, and brake in time to stop on the target.
                        s = min(speed[j], abs(d) / dt, (2.0 * self.accel * abs(d)) ** 0.5)
                        wanted[j] = s if d > 0 else -s
                elif self.mode == "joint" and now - self.jog_at <= self.watchdog:
                    for j in range(6):
                        wanted[j] = self.jog[j] / 100.0 * MAX_SPEED[j] * self.override / 100.0
            dv = self.accel * dt
            self.kinstate = 0 if self.can_move() else 99
            for j in range(6):
                v = self.vel[j] + max(-dv, min(dv, wanted[j] - self.vel[j]))
                p = self.pos[j] + v * dt
                lo, hi = LIMITS[j]
                if p <= lo or p >= hi:
                    p = min(hi, max(lo, p))
                    if v != 0.0 or wanted[j] != 0.0:
                        self.kinstate = 13 if p <= lo else 14
                    v = 0.0
                self.pos[j] = p
                self.vel[j] = v
            if self.move is not None:
                target, _, client = self.move
                if all(abs(target[j] - self.pos[j]) < 1e-4 for j in range(6)):
                    self.pos = list(target)
                    self.vel = [0.0] * 6
                    self.move = None
                    arrived = client
        return arrived

    def status_body(self):
        with self.lock:
            pos = self.pos + [0.0] * (AXES - 6)
            nums = lambda vals, fmt="%.4f": " ".join(fmt % v for v in vals)
            return (
                "STATUS MODE %s POSJOINTSETPOINT %s POSJOINTCURRENT %s "
                "POSCARTROBOT 0.0 0.0 0.0 0.0 0.0 0.0 POSCARTPLATTFORM 0.0 0.0 0.0 "
                "OVERRIDE %.1f DIN 0000000000000000 DOUT 0000000000000000 ESTOP %d "
                "SUPPLY 24000 CURRENTALL %d CURRENTJOINTS %s ERROR %s %s KINSTATE %d"
                % (
                    self.mode, nums(pos), nums(pos), self.override, self.estop_bits(),
                    300 if self.enabled else 100, nums([0] * AXES, "%d"), self.summary(),
                    nums(self.axis_errors(), "%d"), self.kinstate,
                )
            )


class Client:
    def __init__(self, sock, counter):
        self.sock = sock
        self.counter = counter
        self.send_lock = threading.Lock()
        self.alive = True

    def send(self, body):
        data = ("CRISTART %d %s CRIEND\n" % (self.counter.next(), body)).encode()
        with self.send_lock:
            try:
                self.sock.sendall(data)
                return True
            except OSError:
                self.alive = False
                return False

    def close(self):
        self.alive = False
        try:
            self.sock.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass
        self.sock.close()


class Server:
    def __init__(self, robot, status_hz):
        self.robot = robot
        self.status_period = 1.0 / status_hz
        self.counter = Counter()
        self.clients = []
        self.clients_lock = threading.Lock()

    # -- commands --

    def command(self, client, ccnt, words):
        r = self.robot
        name = " ".join(words[:2]) if words[:1] == ["Move"] else (words[0] if words else "")
        with r.lock:
            if name in ("Connect", "Disconnect", "SetActive"):
                reply = None
            elif name == "Reset":
                if r.estop_pressed:
                    reply = "emergency stop is pressed"
                else:
                    r.error = None
                    r.estop_latched = False
                    r.reset_needed = False
                    reply = None
            elif name == "Enable":
                if r.estop_pressed:
                    reply = "emergency stop is pressed"
                elif r.reset_needed or r.error is not None or r.estop_latched:
                    reply = "reset required"
                else:
                    r.enabled = True
                    reply = None
            elif name == "Disable":
                r.halt()
                reply = None
            elif name.startswith("MotionType") and name[10:].lower() in (
                    "joint", "cartbase", "carttool", "platform"):
                r.mode = name[10:].lower()
                r.jog = [0.0] * JOG_AXES
                reply = None
            elif name == "Override":
                try:
                    r.override = max(0.0, min(100.0, float(words[1])))
                    reply = None
                except (IndexError, ValueError):
                    reply = "bad override"
            elif name == "Move Joint":
                reply = self.move_joint(client, words[2:])
            elif name == "Move Stop":
                r.move = None
                r.jog = [0.0] * JOG_AXES
                reply = None
            else:
                reply = "unknown command " + " ".join(words)
        if reply is None:
            client.send("CMDACK %d" % ccnt)
            if name == "Move Joint":
                client.send("EXECACK")
        else:
            client.send("CMDERROR %d %s" % (ccnt, reply))

    def move_joint(self, client, args):
        """Starts a synchronised point-to-point move (lock held); a refusal's reason or None."""
        r = self.robot
        try:
            values = [float(a) for a in args]
        except ValueError:
            return "bad Move Joint values"
        if len(values) not in (JOG_AXES + 1, JOG_AXES + 2):
            return "Move Joint needs 9 axes and a velocity"
        target, velocity = values[:6], values[JOG_AXES]
        if not r.can_move():
            return "drives not enabled"
        if not 0.0 < velocity <= 100.0:
            return "velocity out of range"
        for j in range(6):
            lo, hi = LIMITS[j]
            if not lo <= target[j] <= hi:
                return "A%d target outside its limits" % (j + 1)
        scale = velocity / 100.0 * r.override / 100.0
        duration = max(abs(target[j] - r.pos[j]) / (MAX_SPEED[j] * scale) for j in range(6))
        duration = max(duration, 1e-3)
        speed = [abs(target[j] - r.pos[j]) / duration for j in range(6)]
        r.move = (target, speed, client)
        return None

    # -- threads --

    def serve(self, listener):
        while True:
            sock, _ = listener.accept()
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            client = Client(sock, self.counter)
            with self.clients_lock:
                self.clients.append(client)
            threading.Thread(target=self.read, args=(client,), daemon=True).start()

    def read(self, client):
        buf = b""
        while client.alive:
            try:
                data = client.sock.recv(4096)
            except OSError:
                break
            if not data:
                break
            buf += data
            while True:
                start = buf.find(b"CRISTART")
                if start < 0:
                    buf = buf[-7:]
                    break
                end = buf.find(b"CRIEND", start)
                if end < 0:
                    buf = buf[start:]
                    break
                frame = buf[start:end].decode("ascii", "replace").split()
                buf = buf[end + 6:]
                self.frame(client, frame[1:])
        client.alive = False
        with self.clients_lock:
            if client in self.clients:
                self.clients.remove(client)
        with self.robot.lock:
            # The link is gone: its jog and its move end.
            self.robot.jog = [0.0] * JOG_AXES
            if self.robot.move is not None and self.robot.move[2] is client:
                self.robot.move = None

    def frame(self, client, tokens):
        if len(tokens) < 2:
            return
        try:
            ccnt = int(tokens[0])
        except ValueError:
            return
        kind, args = tokens[1], tokens[2:]
        if kind == "ALIVEJOG":
            try:
                jog = [float(a) for a in args[:JOG_AXES]]
            except ValueError:
                return
            if len(jog) == JOG_AXES:
                with self.robot.lock:
                    self.robot.jog = [max(-100.0, min(100.0, v)) for v in jog]
                    self.robot.jog_at = time.monotonic()
        elif kind == "CMD":
            self.command(client, ccnt, args)
        # Other types (INFO, CONFIG, QUIT, ...) are not needed here and go unanswered.

    def physics(self):
        dt = 1.0 / PHYSICS_HZ
        next_at = time.monotonic()
        while True:
            next_at += dt
            arrived = self.robot.step(dt, time.monotonic())
            if arrived is not None:
                arrived.send("EXECEND")
            delay = next_at - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_at = time.monotonic()

    def status(self):
        next_at = time.monotonic()
        while True:
            next_at += self.status_period
            body = self.robot.status_body()
            with self.clients_lock:
                clients = list(self.clients)
            for c in clients:
                c.send(body)
            delay = next_at - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            else:
                next_at = time.monotonic()

    def drop(self):
        with self.clients_lock:
            clients, self.clients = self.clients, []
        for c in clients:
            c.close()


def control(server):
    r = server.robot
    for line in sys.stdin:
        words = line.split()
        if not words:
            continue
        cmd = words[0]
        if cmd == "estop":
            with r.lock:
                r.estop_pressed = True
                r.estop_latched = True
                r.halt()
        elif cmd == "clear":
            with r.lock:
                r.estop_pressed = False
        elif cmd == "error":
            with r.lock:
                r.error = "_".join(words[1:]) or "Error"
                r.halt()
        elif cmd == "drop":
            server.drop()
        elif cmd == "override" and len(words) == 2:
            with r.lock:
                r.override = max(0.0, min(100.0, float(words[1])))
        else:
            out("unknown " + line.strip())
            continue
        out("ok " + line.strip())


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--port", type=int, default=0)
    ap.add_argument("--status-hz", type=float, default=20.0)
    ap.add_argument("--accel", type=float, default=1000.0, help="deg/s^2")
    ap.add_argument("--watchdog", type=float, default=0.2, help="seconds")
    ap.add_argument("--initial", default="0,0,0,0,0,0", help="joint angles, deg")
    args = ap.parse_args()
    initial = [float(v) for v in args.initial.split(",")]
    if len(initial) != 6:
        ap.error("--initial needs six values")
    robot = Robot(initial, args.accel, args.watchdog)
    server = Server(robot, args.status_hz)
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind(("127.0.0.1", args.port))
    listener.listen(4)
    out("listening on %d" % listener.getsockname()[1])
    for target in (lambda: server.serve(listener), server.physics, server.status):
        threading.Thread(target=target, daemon=True).start()
    control(server)  # returns at the end of stdin


if __name__ == "__main__":
    main()
