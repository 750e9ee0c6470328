#!/usr/bin/env python3
"""
One side of the two-process DDS exchange of tests/test_dds_exchange.py.

``dds_peer.py sub --count N --cameras K`` subscribes to ``/dds_test/camK/image_raw``
(sensor_msgs/Image) for K cameras and ``/dds_test/cloth_mesh`` (clothmocap_msgs/ClothMesh),
answers the publisher's warm-up on ``/dds_test/ready`` and prints one JSON line with what
arrived.

``dds_peer.py pub --count N --cameras K --rate HZ`` sends warm-up frames until the subscriber
says ready, then N 640x480 rgb8 images per camera at HZ and one ClothMesh, and waits until the
mesh is acknowledged.

Each counted image carries its index in ``header.frame_id`` (``'camK_optical_frame:<i>'``) and
pseudo-random pixels seeded by the index (30 distinct images, index modulo 30), so the
subscriber checks every byte (CRC-32). The run uses whatever ROS_DOMAIN_ID /
FASTRTPS_DEFAULT_PROFILES_FILE the environment gives (tests/test_dds_exchange.py,
bench/bench_dds.py).
"""

import argparse
import json
import os
import sys
import time
import zlib

import numpy as np
import rclpy
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import String

WIDTH, HEIGHT = 640, 480
DISTINCT = 30  # distinct pixel contents, cycled by index


def image_bytes(index):
    """Return the rgb8 pixels of counted image ``index``: (480 * 640 * 3,) bytes."""
    rng = np.random.default_rng(index % DISTINCT)
    return rng.integers(0, 256, size=HEIGHT * WIDTH * 3, dtype=np.uint8).tobytes()


def topic(camera):
    return f'/dds_test/cam{camera}/image_raw'


def mesh():
    """Return the ClothMesh both peers agree on (2560 vertices)."""
    from clothmocap_bringup.msgs_demo import skirt_mesh

    return skirt_mesh(rings=40, segments=64, wind_direction=(0.0, 1.0, 0.0), wind_force=0.35,
                      stamp_ns=1_234_567_890)


def image_qos(reliability, depth):
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=(ReliabilityPolicy.RELIABLE if reliability == 'reliable'
                     else ReliabilityPolicy.BEST_EFFORT))


RELIABLE1 = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                       reliability=ReliabilityPolicy.RELIABLE)


def shm_segment_sizes():
    """Return the sizes of the Fast DDS shared-memory segments this process has mapped, B."""
    sizes = set()
    try:
        with open('/proc/self/maps') as f:
            for line in f:
                parts = line.split()
                if len(parts) >= 6 and 'fastrtps_' in parts[5] and parts[5].startswith('/dev/shm'):
                    try:
                        sizes.add(os.stat(parts[5]).st_size)
                    except OSError:
                        pass
    except OSError:
        pass
    return sorted(sizes)


def run_sub(args):
    from clothmocap_msgs.msg import ClothMesh

    node = Node('dds_peer_sub')
    expected_mesh = mesh()
    crcs = [zlib.crc32(image_bytes(i)) for i in range(DISTINCT)]
    images = {c: {} for c in range(args.cameras)}
    got = {'latency_ms': [], 'mesh_ok': None, 'warmup': 0}
    ready = node.create_publisher(String, '/dds_test/ready', RELIABLE1)

    def on_image(camera, msg):
        now = time.time_ns()
        frame, _, index = msg.header.frame_id.partition(':')
        if index == 'warmup':
            got['warmup'] += 1
            ready.publish(String(data='ready'))
            return
        i = int(index)
        ok = (frame == f'cam{camera}_optical_frame' and msg.width == WIDTH
              and msg.height == HEIGHT and msg.encoding == 'rgb8' and msg.step == WIDTH * 3
              and zlib.crc32(msg.data) == crcs[i % DISTINCT])
        images[camera][i] = ok
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        got['latency_ms'].append((now - stamp) / 1e6)

    def on_mesh(msg):
        got['mesh_ok'] = msg == expected_mesh

    for camera in range(args.cameras):
        node.create_subscription(Image, topic(camera),
                                 lambda msg, c=camera: on_image(c, msg),
                                 image_qos(args.reliability, args.depth))
    node.create_subscription(ClothMesh, '/dds_test/cloth_mesh', on_mesh, RELIABLE1)
    print('subscriber ready', flush=True)
    deadline = time.monotonic() + args.timeout
    while time.monotonic() < deadline and not (
            all(len(v) >= args.count for v in images.values())
            and got['mesh_ok'] is not None):
        rclpy.spin_once(node, timeout_sec=0.05)
    shm = shm_segment_sizes()
    node.destroy_node()
    print(json.dumps({
        'received': {c: sorted(v) for c, v in images.items()},
        'corrupt': {c: sorted(i for i, ok in v.items() if not ok) for c, v in images.items()},
        'mesh_ok': got['mesh_ok'],
        'warmup': got['warmup'],
        'latency_ms': got['latency_ms'],
        'shm_segment_sizes': shm,
    }), flush=True)
    return 0


def run_pub(args):
    from clothmocap_msgs.msg import ClothMesh

    node = Node('dds_peer_pub')
    image_pubs = [node.create_publisher(Image, topic(c), image_qos(args.reliability, args.depth))
                  for c in range(args.cameras)]
    mesh_pub = node.create_publisher(ClothMesh, '/dds_test/cloth_mesh', RELIABLE1)
    state = {'ready': False}
    node.create_subscription(String, '/dds_test/ready',
                             lambda msg: state.update(ready=True), RELIABLE1)

    def image(camera, label, data):
        msg = Image()
        msg.header.frame_id = f'cam{camera}_optical_frame:{label}'
        msg.height, msg.width, msg.encoding, msg.step = HEIGHT, WIDTH, 'rgb8', WIDTH * 3
        msg.data = data
        return msg

    warm = image(0, 'warmup', bytes(HEIGHT * WIDTH * 3))
    deadline = time.monotonic() + args.timeout
    next_warm = 0.0
    while not state['ready']:
        if time.monotonic() > deadline:
            print('publisher: subscriber never became ready', file=sys.stderr)
            return 2
        if time.monotonic() >= next_warm:
            image_pubs[0].publish(warm)
            next_warm = time.monotonic() + 0.1
        rclpy.spin_once(node, timeout_sec=0.02)
    # pre-build the pixel buffers so that publishing keeps the rate
    pixels = [image_bytes(i) for i in range(min(DISTINCT, args.count))]
    period = 1.0 / args.rate
    start = time.monotonic() + 0.1
    late = 0
    for i in range(args.count):
        frames = [image(c, i, pixels[i % DISTINCT]) for c in range(args.cameras)]
        tick = start + i * period
        while time.monotonic() < tick:
            rclpy.spin_once(node, timeout_sec=max(0.0, min(0.005, tick - time.monotonic())))
        late += time.monotonic() - tick > period
        for pub, msg in zip(image_pubs, frames):
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(time.time_ns(),
                                                                    1_000_000_000)
            pub.publish(msg)
    mesh_pub.publish(mesh())
    acked = mesh_pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0))
    if args.reliability == 'reliable':
        for pub in image_pubs:
            acked = pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0)) and acked
    sent_for = time.monotonic() - start
    node.destroy_node()
    print(json.dumps({'sent': args.count, 'cameras': args.cameras, 'seconds': sent_for,
                      'late': late, 'acked': acked}), flush=True)
    return 0


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('role', choices=['pub', 'sub'])
    parser.add_argument('--count', type=int, default=90, help='images per camera')
    parser.add_argument('--cameras', type=int, default=1)
    parser.add_argument('--rate', type=float, default=30.0, help='Hz')
    parser.add_argument('--reliability', choices=['best_effort', 'reliable'],
                        default='best_effort')
    parser.add_argument('--depth', type=int, default=5, help='QoS history depth of images')
    parser.add_argument('--timeout', type=float, default=20.0, help='s')
    args = parser.parse_args(argv)
    rclpy.init()
    try:
        return run_pub(args) if args.role == 'pub' else run_sub(args)
    finally:
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
