"""
Interface round-trip demo: the clothmocap_msgs types through rclpy and through an mcap bag.

``clothmocap msgs-demo`` builds one message of each custom type (a draped skirt as ClothMesh,
its Wind, a TrackingStatus), serializes it with rclpy, writes the CDR into an mcap rosbag2 with
rosbags (types registered from the package's own .msg files), reads it back and checks that
both routes give back the message that went in, and that rosbags and rosidl agree on the type
hash of each type.
"""

import json
import math
import os
import tempfile
import time

from clothmocap_bringup.interfaces import msg_dir, typestore

TOPICS = {
    'clothmocap_msgs/msg/ClothMesh': '/cloth_mesh',
    'clothmocap_msgs/msg/Wind': '/wind',
    'clothmocap_msgs/msg/TrackingStatus': '/tracking_status',
}


def skirt_mesh(rings=6, segments=24, waist_radius=0.16, hem_radius=0.32, length=0.5,
               waist_height=1.0, wind_direction=(1.0, 0.0, 0.0), wind_force=0.2, stamp_ns=0):
    """
    Return a ClothMesh of a conical skirt hanging from the waist.

    Ring 0 (the waistband, at ``waist_height`` m) is fixed, the rings below are free. The
    triangles wind counter-clockwise seen from outside.

    Returns
    -------
    clothmocap_msgs.msg.ClothMesh
        ``rings * segments`` vertices and ``2 * (rings - 1) * segments`` triangles.
    """
    from clothmocap_msgs.msg import ClothMesh
    from geometry_msgs.msg import Point
    from shape_msgs.msg import MeshTriangle

    msg = ClothMesh()
    msg.header.frame_id = 'world'
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    msg.garment_type = ClothMesh.GARMENT_SKIRT
    for r in range(rings):
        t = r / (rings - 1)
        radius = waist_radius + t * (hem_radius - waist_radius)
        z = waist_height - t * length
        for s in range(segments):
            a = 2.0 * math.pi * s / segments
            msg.vertices.append(Point(x=radius * math.cos(a), y=radius * math.sin(a), z=z))
    for r in range(rings - 1):
        for s in range(segments):
            a, b = r * segments + s, r * segments + (s + 1) % segments
            c, d = a + segments, b + segments
            msg.triangles.append(MeshTriangle(vertex_indices=[a, c, b]))
            msg.triangles.append(MeshTriangle(vertex_indices=[b, c, d]))
    msg.vertex_state = [ClothMesh.VERTEX_FIXED] * segments + \
        [ClothMesh.VERTEX_FREE] * ((rings - 1) * segments)
    norm = math.sqrt(sum(v * v for v in wind_direction)) or 1.0
    msg.wind.direction.x, msg.wind.direction.y, msg.wind.direction.z = (
        v / norm for v in wind_direction)
    msg.wind.force = float(wind_force)
    return msg


def tracking_status(stamp_ns=0, frame_index=7):
    """Return a TrackingStatus of a converged 4-camera frame."""
    from clothmocap_msgs.msg import TrackingStatus

    msg = TrackingStatus()
    msg.header.frame_id = 'world'
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    msg.frame_index = frame_index
    msg.iterations = 12
    msg.cameras = ['cam0', 'cam1', 'cam2', 'cam3']
    msg.contour_residual_px = [1.25, 0.75, 2.5, 1.0]
    msg.converged = True
    msg.processing_time_ms = 41.5
    msg.outcome = TrackingStatus.OUTCOME_OK
    msg.reason = ''
    msg.defects = 0
    return msg


def sample_messages(stamp_ns=1_700_000_000_123_456_789):
    """Return ``{type name: message}``, one rclpy message per clothmocap_msgs type."""
    mesh = skirt_mesh(stamp_ns=stamp_ns)
    return {
        'clothmocap_msgs/msg/ClothMesh': mesh,
        'clothmocap_msgs/msg/Wind': mesh.wind,
        'clothmocap_msgs/msg/TrackingStatus': tracking_status(stamp_ns=stamp_ns),
    }


def rosidl_type_hash(typename):
    """Return the RIHS01 hash rosidl generated for a clothmocap_msgs type (from its .json)."""
    name = typename.rsplit('/', 1)[1]
    path = os.path.join(msg_dir(), f'{name}.json')
    with open(path, encoding='utf-8') as f:
        hashes = json.load(f)['type_hashes']
    for entry in hashes:
        if entry['type_name'] == typename:
            return entry['hash_string']
    raise KeyError(f'{path}: type_hashes: no entry for {typename}')


def write_bag(path, messages, store=None, stamp_ns=1_000_000_000):
    """
    Write rclpy messages into a new mcap rosbag2 (version 9) at path.

    Parameters
    ----------
    path : str
        Bag directory; must not exist.
    messages : dict of str to message
        Type name -> rclpy message; each goes to its topic in :data:`TOPICS`.
    """
    from rclpy.serialization import serialize_message
    from rosbags.rosbag2 import StoragePlugin, Writer

    store = store or typestore()
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        for i, (typename, msg) in enumerate(messages.items()):
            conn = writer.add_connection(TOPICS[typename], typename, typestore=store)
            writer.write(conn, stamp_ns + i, serialize_message(msg))


def read_bag(path, store=None):
    """
    Read a bag written by :func:`write_bag`.

    Returns
    -------
    list of tuple
        ``(topic, type name, raw CDR bytes, rosbags message, connection msgdef)`` per record.
    """
    from rosbags.rosbag2 import Reader

    store = store or typestore()
    records = []
    with Reader(path) as reader:
        for conn, _, raw in reader.messages():
            records.append((conn.topic, conn.msgtype, bytes(raw),
                            store.deserialize_cdr(raw, conn.msgtype), conn.msgdef))
    return records


def message_class(typename):
    """Return the rclpy message class of ``pkg/msg/Name``."""
    import importlib

    pkg, _, name = typename.split('/')
    return getattr(importlib.import_module(f'{pkg}.msg'), name)


def run(out_dir=None):
    """Run the demo; print one line per type; return 0 if every check passed, else 1."""
    from rclpy.serialization import deserialize_message, serialize_message

    store = typestore()
    messages = sample_messages()
    failures = 0
    with tempfile.TemporaryDirectory() as tmp:
        bag = os.path.join(out_dir or tmp, 'msgs_demo_bag')
        t0 = time.perf_counter()
        write_bag(bag, messages, store)
        records = {r[1]: r for r in read_bag(bag, store)}
        bag_ms = (time.perf_counter() - t0) * 1e3
        print(f'msgs-demo: mcap bag {bag} written and read back in {bag_ms:.1f} ms')
        for typename, msg in messages.items():
            cls = message_class(typename)
            raw = serialize_message(msg)
            checks = {
                'rclpy': deserialize_message(raw, cls) == msg,
                'bag': typename in records
                and deserialize_message(records[typename][2], cls) == msg,
                'rosbags': typename in records and deserialize_message(
                    bytes(store.serialize_cdr(records[typename][3], typename)), cls) == msg,
                'hash': store.hash_rihs01(typename) == rosidl_type_hash(typename),
            }
            ok = all(checks.values())
            failures += not ok
            status = ' '.join(f'{k}={"ok" if v else "FAIL"}' for k, v in checks.items())
            print(f'msgs-demo: {typename:36s} {len(raw):6d} B CDR  {status}')
    print('msgs-demo: all round trips ok' if not failures else
          f'msgs-demo: {failures} type(s) failed')
    return 1 if failures else 0
