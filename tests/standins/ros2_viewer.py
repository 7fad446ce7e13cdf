#!/usr/bin/env python3
"""A stand-in for a ROS 2 user's viewer (RViz, Foxglove): it finds what is published on a ROS 2
graph over rmw_zenoh as `ros2 topic list` does, from the liveliness tokens, subscribes to every
topic it finds and decodes each message with rosbags (its ROS 2 Jazzy type store, the real
definitions). Written from rmw_zenoh's docs/design.md and REP 105/118, independently of
edgetrace's Rust publisher:

- a publisher's token is `@ros2_lv/<domain>/<zid>/<node id>/<entity id>/MP/<enclave>/
  <namespace>/<node>/<topic>/<DDS type>/<type hash>/<qos>`, '/' inside a name written '%';
  a node's is the same up to `<node>` with NN;
- the data goes on `<domain>/<topic without the leading '/'>/<DDS type>/<type hash>`; the DDS
  name of `pkg/msg/Name` is `pkg::msg::dds_::Name_`, the hash its RIHS01 hash on Jazzy;
- each message carries an attachment: sequence number, source timestamp and the publisher's gid.

Usage: ros2_viewer.py --connect ENDPOINT [--domain N]
The first stdout line is `connected <zid>`. stdin commands: `report` (answered by one line
`report <json>`: per topic its type, count, rate, the attachment's sequence numbers in order,
and what the latest message holds; the nodes seen; the latest /tf as a dict of links and the
base -> camera transform it composes for each cell), `quit` (or end of input).
"""

import argparse
import json
import sys
import threading
import time

import numpy as np
import zenoh
from rosbags.typesys import Stores, get_typestore

store = get_typestore(Stores.ROS2_JAZZY)
lock = threading.Lock()
topics = {}  # topic -> dict
nodes = set()
subscribers = []
links = {}  # (parent, child) -> (translation, quaternion xyzw, stamp)


def ros_type(dds_name):
    """`pkg::msg::dds_::Name_` -> `pkg/msg/Name`."""
    pkg, kind, _, name = dds_name.split('::')
    return f'{pkg}/{kind}/{name[:-1]}'


def summary(type_name, message):
    if type_name == 'sensor_msgs/msg/Image':
        return {'width': message.width, 'height': message.height, 'encoding': message.encoding,
                'step': message.step, 'data_len': len(message.data),
                'frame_id': message.header.frame_id,
                'nonzero': int(np.count_nonzero(message.data))}
    if type_name == 'sensor_msgs/msg/CameraInfo':
        return {'width': message.width, 'height': message.height, 'k': list(message.k),
                'd': list(message.d), 'distortion_model': message.distortion_model,
                'frame_id': message.header.frame_id}
    if type_name == 'nav_msgs/msg/Path':
        points = [[p.pose.position.x, p.pose.position.y, p.pose.position.z]
                  for p in message.poses]
        length = float(sum(np.linalg.norm(np.diff(np.array(points), axis=0), axis=1))) \
            if len(points) > 1 else 0.0
        return {'frame_id': message.header.frame_id, 'poses': len(points), 'length_m': length}
    if type_name == 'tf2_msgs/msg/TFMessage':
        for t in message.transforms:
            tr, q = t.transform.translation, t.transform.rotation
            links[(t.header.frame_id, t.child_frame_id)] = (
                [tr.x, tr.y, tr.z], [q.x, q.y, q.z, q.w],
                t.header.stamp.sec + t.header.stamp.nanosec * 1e-9)
        return {'links': [[t.header.frame_id, t.child_frame_id] for t in message.transforms]}
    return {}


def on_data(topic, type_name):
    def callback(sample):
        payload = bytes(sample.payload.to_bytes())
        attachment = sample.attachment
        sequence = int.from_bytes(bytes(attachment.to_bytes())[:8], 'little', signed=True) \
            if attachment is not None else None
        with lock:
            entry = topics[topic]
            try:
                message = store.deserialize_cdr(payload, type_name)
                entry['latest'] = summary(type_name, message)
                entry['count'] += 1
            except Exception as e:  # a message that does not decode is what the test looks for
                entry['errors'].append(repr(e)[:200])
                return
            now = time.monotonic()
            entry.setdefault('first', now)
            entry['last'] = now
            if sequence is not None:
                entry['sequences'].append(sequence)
    return callback


def on_token(session, domain):
    def callback(sample):
        if sample.kind != zenoh.SampleKind.PUT:
            return
        parts = str(sample.key_expr).split('/')
        # @ros2_lv / domain / zid / node / entity / kind / enclave / ns / node name / ...
        kind = parts[5]
        with lock:
            nodes.add(f'{parts[7]}/{parts[8]}')
        if kind != 'MP':
            return
        topic = parts[9].replace('%', '/')
        dds, type_hash = parts[10], parts[11]
        type_name = ros_type(dds)
        with lock:
            if topic in topics:
                return
            expected = store.hash_rihs01(type_name)
            topics[topic] = {'type': type_name, 'count': 0, 'errors': [], 'sequences': [],
                             'hash_ok': type_hash == expected}
        key = f'{domain}/{topic.strip("/")}/{dds}/{type_hash}'
        subscribers.append(session.declare_subscriber(key, on_data(topic, type_name)))
    return callback


def matrix(translation, q):
    x, y, z, w = q
    r = np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
    m = np.eye(4)
    m[:3, :3] = r
    m[:3, 3] = translation
    return m


def report():
    with lock:
        out = {'topics': {}, 'nodes': sorted(nodes), 'cameras': {}}
        for topic, entry in topics.items():
            e = {k: v for k, v in entry.items() if k not in ('first', 'last', 'sequences')}
            span = entry.get('last', 0) - entry.get('first', 0)
            e['rate_hz'] = (entry['count'] - 1) / span if span > 0 else 0.0
            seq = entry['sequences']
            e['sequences_increase'] = all(b > a for a, b in zip(seq, seq[1:]))
            out['topics'][topic] = e
        # base -> flange -> camera, per cell, from the latest /tf
        for (parent, child), (t, q, stamp) in links.items():
            if not child.endswith('/flange'):
                continue
            cell = child[:-len('/flange')]
            camera = links.get((child, f'{cell}/camera_color_optical_frame'))
            if camera is None:
                continue
            m = matrix(t, q) @ matrix(camera[0], camera[1])
            out['cameras'][cell] = {'parent': parent, 'matrix': m.tolist(), 'stamp': stamp}
        out['links'] = sorted([list(k) for k in links])
    return out


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument('--connect', required=True)
    parser.add_argument('--domain', type=int, default=0)
    args = parser.parse_args()
    config = zenoh.Config()
    config.insert_json5('mode', '"client"')
    config.insert_json5('connect/endpoints', json.dumps([args.connect]))
    config.insert_json5('scouting/multicast/enabled', 'false')
    session = zenoh.open(config)
    tokens = session.liveliness().declare_subscriber(
        f'@ros2_lv/{args.domain}/**', on_token(session, args.domain), history=True)
    print(f'connected {session.zid()}', flush=True)
    for line in sys.stdin:
        command = line.strip()
        if command == 'report':
            print('report ' + json.dumps(report()), flush=True)
        elif command == 'quit':
            break
    tokens.undeclare()
    session.close()


if __name__ == '__main__':
    main()
