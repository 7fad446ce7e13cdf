#!/usr/bin/env python3
"""A stand-in for a ROS 2 arm: six simulated joints behind ros2_control's
joint_trajectory_controller and joint_state_broadcaster, on the rmw_zenoh middleware.

Written from the ROS 2 and rmw_zenoh documentation, independently of edgetrace's Rust client:
- rmw_zenoh (docs/design.md and its README): data goes on the key
  `<domain>/<topic without leading/trailing '/'>/<DDS type name>/<type hash>`, the DDS type
  name of `pkg/msg/Name` being `pkg::msg::dds_::Name_` and the hash the type's RIHS01 hash
  (Jazzy; Humble has `TypeHashNotSupported`); every node and endpoint holds a liveliness token
  `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/<node>` plus
  `/<topic>/<type>/<hash>/<qos>` for endpoints, '/' inside names written '%'; payloads are CDR
  with the 4-byte encapsulation header; each message has an attachment: sequence number (int64),
  source timestamp (int64 ns) and the publisher's 16-byte gid, in zenoh-ext serialisation.
- The messages are serialised by rosbags (its ROS 2 Jazzy type store, the real definitions)
  and the RIHS01 hashes come from rosbags too.
- joint_trajectory_controller (ros2_controllers docs): a JointTrajectory on
  `/<controller>/joint_trajectory` replaces the running one; a zero header stamp means "start
  now"; between the current state and each point it interpolates (linear with positions only,
  cubic with velocities); an empty trajectory holds the current position; a message naming an
  unknown joint, leaving one out, with the wrong number of values or with time_from_start not
  increasing is rejected. joint_state_broadcaster publishes sensor_msgs/JointState on
  `/joint_states`.

Usage: ros2_arm.py [--connect ENDPOINT] [--rate HZ] [--controller NAME] [--domain N]
                   [--distro jazzy|humble] [--joints a,b,...] [--initial x,y,...]
Without --connect it listens on tcp/127.0.0.1, on a port the system picks. The first stdout line is a locator:
the one it listens on, or the endpoint it connects to. Later lines are events:
  trajectory <points> <attachment sequence number or ->   a trajectory was accepted
  rejected <reason>
  dropped | back <locator>                                 after the commands below
  graph <json>                                             what `ros2 node list` etc. would see
stdin commands: `drop` (undeclare everything, close the session), `back` (open it again),
`graph` (query the liveliness tokens of the domain), `quit` (or end of input).
"""

import argparse
import hashlib
import json
import sys
import threading
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore
from zenoh.ext import Int64, z_serialize

TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
JOINT_STATE = 'sensor_msgs/msg/JointState'
# rclcpp::SystemDefaultsQoS after rmw_zenoh fills in its defaults (reliable, volatile, keep
# last 42): every field default, so every field empty.
SYSTEM_DEFAULT_QOS = '::,:,:,:,,'

store = get_typestore(Stores.ROS2_JAZZY)


def say(line):
    print(line, flush=True)


def dds_name(msgtype):
    pkg, kind, name = msgtype.split('/')
    return f'{pkg}::{kind}::dds_::{name}_'


def mangle(name):
    return name.replace('/', '%')


def demangle(name):
    return name.replace('%', '/')


class Graph:
    """The names this stand-in uses on the wire."""

    def __init__(self, domain, distro, controller):
        self.domain = domain
        self.distro = distro
        self.trajectory_topic = f'/{controller}/joint_trajectory'
        self.controller = controller.split('/')[-1]

    def type_hash(self, msgtype):
        return 'TypeHashNotSupported' if self.distro == 'humble' else store.hash_rihs01(msgtype)

    def data_key(self, topic, msgtype):
        return f'{self.domain}/{topic.strip("/")}/{dds_name(msgtype)}/{self.type_hash(msgtype)}'

    def node_token(self, zid, nid, node):
        return f'@ros2_lv/{self.domain}/{zid}/{nid}/{nid}/NN/%/%/{mangle(node)}'

    def endpoint_token(self, zid, nid, eid, kind, node, topic, msgtype):
        return (f'@ros2_lv/{self.domain}/{zid}/{nid}/{eid}/{kind}/%/%/{mangle(node)}/'
                f'{mangle(topic)}/{dds_name(msgtype)}/{self.type_hash(msgtype)}/'
                f'{SYSTEM_DEFAULT_QOS}')


class Joints:
    """Six joints following the active trajectory as a joint_trajectory_controller does."""

    def __init__(self, names, initial):
        self.names = names
        self.lock = threading.Lock()
        # Knots: (monotonic time, positions, velocities or None); before the first knot and
        # after the last the joints rest at the last knot's positions.
        self.knots = [(time.monotonic(), np.array(initial, dtype=float), np.zeros(len(names)))]

    def sample(self, now):
        with self.lock:
            knots = list(self.knots)
        if now >= knots[-1][0]:
            return knots[-1][1].copy(), np.zeros(len(self.names))
        for (t0, p0, v0), (t1, p1, v1) in zip(knots, knots[1:]):
            if now < t1:
                break
        h = t1 - t0
        s = min(max((now - t0) / h, 0.0), 1.0) if h > 0 else 1.0
        if v1 is None:
            return p0 + (p1 - p0) * s, (p1 - p0) / h if h > 0 else np.zeros_like(p0)
        # Cubic Hermite from (p0, v0) to (p1, v1) over h (a knot reached linearly has no
        # velocity of its own: leave it at rest).
        v0 = np.zeros_like(p0) if v0 is None else v0
        h00, h10, h01, h11 = 2 * s**3 - 3 * s**2 + 1, s**3 - 2 * s**2 + s, -2 * s**3 + 3 * s**2, s**3 - s**2
        pos = h00 * p0 + h10 * h * v0 + h01 * p1 + h11 * h * v1
        d00, d10, d01, d11 = 6 * s**2 - 6 * s, 3 * s**2 - 4 * s + 1, -6 * s**2 + 6 * s, 3 * s**2 - 2 * s
        vel = (d00 * p0 + d01 * p1) / h + d10 * v0 + d11 * v1
        return pos, vel

    def accept(self, msg):
        """Returns None when the trajectory runs, else why it was rejected."""
        now = time.monotonic()
        pos, vel = self.sample(now)
        if len(msg.points) == 0:
            with self.lock:
                self.knots = [(now, pos, np.zeros(len(self.names)))]
            return None
        names = list(msg.joint_names)
        unknown = [n for n in names if n not in self.names]
        if unknown:
            return f'unknown joints {unknown}'
        if sorted(names) != sorted(self.names):
            return f'joints {names} do not cover {self.names}'
        order = [names.index(n) for n in self.names]
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        start = now if stamp == 0 else now + (stamp - time.time())
        knots = [(now, pos, vel)]
        previous = -1.0
        for i, point in enumerate(msg.points):
            t = point.time_from_start.sec + point.time_from_start.nanosec * 1e-9
            if t <= previous:
                return f'point {i}: time_from_start does not increase'
            previous = t
            if len(point.positions) != len(names):
                return f'point {i}: {len(point.positions)} positions for {len(names)} joints'
            if len(point.velocities) not in (0, len(names)):
                return f'point {i}: {len(point.velocities)} velocities for {len(names)} joints'
            p = np.array([point.positions[j] for j in order], dtype=float)
            v = np.array([point.velocities[j] for j in order], dtype=float) if len(point.velocities) else None
            if start + t > now:
                knots.append((start + t, p, v))
        with self.lock:
            self.knots = knots
        return None


class Arm:
    def __init__(self, args):
        self.args = args
        self.graph = Graph(args.domain, args.distro, args.controller)
        self.joints = Joints(args.joints.split(','), [float(x) for x in args.initial.split(',')])
        self.lock = threading.Lock()
        self.session = None
        self.publisher = None
        self.port = None
        self.sequence = 1
        self.gid = b''
        self.declared = []

    def config(self):
        """The session's config and, when it connects, the endpoint it connects to."""
        c = zenoh.Config()
        c.insert_json5('mode', '"peer"')
        c.insert_json5('scouting/multicast/enabled', 'false')
        if self.args.connect:
            c.insert_json5('connect/endpoints', json.dumps([self.args.connect]))
            c.insert_json5('listen/endpoints', '["tcp/127.0.0.1:0"]')
            return c, self.args.connect
        # Port 0 the first time (the system picks it); the same port again after `back`, so a
        # client that connected before finds it there. The admin space tells which it got.
        c.insert_json5('listen/endpoints', json.dumps([f'tcp/127.0.0.1:{self.port or 0}']))
        c.insert_json5('adminspace/enabled', 'true')
        return c, None

    def listening(self, session):
        """The tcp locator the session listens on, from its admin space."""
        for reply in session.get(f'@/{session.zid()}/peer', timeout=5.0):
            if reply.ok is not None:
                for locator in json.loads(reply.ok.payload.to_string())['locators']:
                    if locator.startswith('tcp/'):
                        return locator
        raise RuntimeError('the session reports no tcp locator')

    def open(self):
        config, locator = self.config()
        session = zenoh.open(config)
        if locator is None:
            locator = self.listening(session)
            self.port = int(locator.rsplit(':', 1)[1])
        zid = str(session.zid())
        g = self.graph
        # Two nodes, as ros2_control runs them: the controller subscribes, the broadcaster
        # publishes. Entity ids count from 0 per session.
        tokens = [
            g.node_token(zid, 0, g.controller),
            g.endpoint_token(zid, 0, 1, 'MS', g.controller, g.trajectory_topic, TRAJECTORY),
            g.node_token(zid, 2, 'joint_state_broadcaster'),
            g.endpoint_token(zid, 2, 3, 'MP', 'joint_state_broadcaster', '/joint_states', JOINT_STATE),
        ]
        declared = [session.liveliness().declare_token(t) for t in tokens]
        declared.append(session.declare_subscriber(
            g.data_key(g.trajectory_topic, TRAJECTORY), self.on_trajectory))
        publisher = session.declare_publisher(g.data_key('/joint_states', JOINT_STATE))
        with self.lock:
            self.session, self.publisher, self.declared = session, publisher, declared
            # The gid only has to be unique and stable per publisher.
            self.gid = hashlib.blake2b(tokens[3].encode(), digest_size=16).digest()
            self.sequence = 1
        return locator

    def close(self):
        with self.lock:
            session, publisher, declared = self.session, self.publisher, self.declared
            self.session, self.publisher, self.declared = None, None, []
        if session is None:
            return
        publisher.undeclare()
        for d in declared:
            d.undeclare()
        session.close()

    def on_trajectory(self, sample):
        try:
            msg = store.deserialize_cdr(bytes(sample.payload.to_bytes()), TRAJECTORY)
        except Exception as e:  # noqa: BLE001 - any undecodable payload is rejected
            say(f'rejected undecodable payload: {e}')
            return
        seq = '-'
        if sample.attachment is not None:
            try:
                seq, _stamp, gid = zenoh.ext.z_deserialize(
                    tuple[Int64, Int64, bytes], sample.attachment)
                seq = str(seq) if len(gid) == 16 else '-'
            except Exception:  # noqa: BLE001
                seq = '-'
        reason = self.joints.accept(msg)
        if reason is None:
            say(f'trajectory {len(msg.points)} {seq}')
        else:
            say(f'rejected {reason}')

    def publish_forever(self):
        period = 1.0 / self.args.rate
        JointState = store.types[JOINT_STATE]
        Header = store.types['std_msgs/msg/Header']
        Time = store.types['builtin_interfaces/msg/Time']
        next_tick = time.monotonic()
        while True:
            next_tick += period
            time.sleep(max(0.0, next_tick - time.monotonic()))
            pos, vel = self.joints.sample(time.monotonic())
            now_ns = time.time_ns()
            msg = JointState(
                header=Header(stamp=Time(sec=now_ns // 10**9, nanosec=now_ns % 10**9), frame_id=''),
                name=self.joints.names,
                position=pos,
                velocity=vel,
                effort=np.zeros(len(pos)),
            )
            payload = bytes(store.serialize_cdr(msg, JOINT_STATE))
            with self.lock:
                if self.publisher is None:
                    continue
                attachment = z_serialize((Int64(self.sequence), Int64(now_ns), self.gid))
                self.sequence += 1
                self.publisher.put(payload, attachment=attachment)

    def graph_view(self):
        """What rmw_zenoh's graph cache would make of the domain's liveliness tokens."""
        with self.lock:
            session = self.session
        if session is None:
            return {}
        nodes, publishers, subscriptions = set(), {}, {}
        for reply in session.liveliness().get(f'@ros2_lv/{self.args.domain}/**', timeout=2.0):
            if reply.ok is None:
                continue
            parts = str(reply.ok.key_expr).split('/')
            ns, name = demangle(parts[7]), demangle(parts[8])
            nodes.add(ns.rstrip('/') + '/' + name)
            if parts[5] in ('MP', 'MS') and len(parts) >= 13:
                topics = publishers if parts[5] == 'MP' else subscriptions
                topics.setdefault(demangle(parts[9]), set()).add(parts[10])
        return {
            'nodes': sorted(nodes),
            'publishers': {t: sorted(v) for t, v in publishers.items()},
            'subscriptions': {t: sorted(v) for t, v in subscriptions.items()},
        }


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--connect')
    parser.add_argument('--rate', type=float, default=100.0)
    parser.add_argument('--controller', default='joint_trajectory_controller')
    parser.add_argument('--domain', type=int, default=0)
    parser.add_argument('--distro', choices=['jazzy', 'humble'], default='jazzy')
    parser.add_argument('--joints', default='joint_1,joint_2,joint_3,joint_4,joint_5,joint_6')
    parser.add_argument('--initial', default='0,0,0,0,0,0')
    args = parser.parse_args()
    if not 50 <= args.rate <= 1000:
        parser.error('--rate must be within 50..1000 Hz')
    arm = Arm(args)
    say(arm.open())
    threading.Thread(target=arm.publish_forever, daemon=True).start()
    for line in sys.stdin:
        command = line.strip()
        if command == 'drop':
            arm.close()
            say('dropped')
        elif command == 'back':
            if arm.session is None:
                say(f'back {arm.open()}')
        elif command == 'graph':
            say('graph ' + json.dumps(arm.graph_view()))
        elif command == 'quit':
            break
        elif command:
            print(f'unknown command {command!r}', file=sys.stderr, flush=True)
    arm.close()


if __name__ == '__main__':
    main()
