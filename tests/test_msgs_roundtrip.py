"""
Every clothmocap_msgs type round-trips through rclpy serialization and through an mcap bag.

The bag side uses rosbags with the types registered from the package's own .msg files (not
from the generated Python code), so these tests also check that the .msg files, the rosidl
generated types and rosbags agree on the wire format and the type hash.
"""

import math

import pytest
import yaml
from rclpy.serialization import deserialize_message, serialize_message
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import get_types_from_msg, get_typestore, Stores

from clothmocap_bringup import interfaces, msgs_demo
from clothmocap_msgs.msg import ClothMesh, TrackingStatus, Wind

TYPES = ['clothmocap_msgs/msg/ClothMesh', 'clothmocap_msgs/msg/Wind',
         'clothmocap_msgs/msg/TrackingStatus']


def edge_messages():
    """Return messages at the edges of each type: empty, large, extreme values."""
    empty_mesh = ClothMesh()
    big = msgs_demo.skirt_mesh(rings=60, segments=100, wind_direction=(0.0, -1.0, 0.0),
                               wind_force=1.5, stamp_ns=2 ** 40)
    big.garment_type = ClothMesh.GARMENT_SHORTS
    failed = TrackingStatus()
    failed.header.stamp.sec, failed.header.stamp.nanosec = 2 ** 31 - 1, 999_999_999
    failed.frame_index = 2 ** 32 - 1
    failed.defects = 2 ** 32 - 1
    failed.outcome = TrackingStatus.OUTCOME_DEFECT
    failed.reason = 'cam2: image missing for stamp 12.345 s (äöü)'
    failed.cameras = ['cam0', 'cam1', 'cam3']
    failed.contour_residual_px = [0.0, 3.5, 1e6]
    wind = Wind()
    wind.direction.x, wind.direction.y, wind.direction.z = (math.sqrt(0.5), 0.0, -math.sqrt(0.5))
    wind.force = math.pi / 2
    return [('clothmocap_msgs/msg/ClothMesh', empty_mesh),
            ('clothmocap_msgs/msg/ClothMesh', big),
            ('clothmocap_msgs/msg/TrackingStatus', failed),
            ('clothmocap_msgs/msg/Wind', wind)]


def all_messages():
    return list(msgs_demo.sample_messages().items()) + edge_messages()


IDS = [f'{t.rsplit("/", 1)[1]}-{i}' for i, (t, _) in enumerate(all_messages())]


@pytest.fixture(scope='module')
def store():
    return interfaces.typestore()


@pytest.mark.parametrize('typename,msg', all_messages(), ids=IDS)
def test_rclpy_serialization_roundtrip(typename, msg):
    cls = msgs_demo.message_class(typename)
    raw = serialize_message(msg)
    back = deserialize_message(raw, cls)
    assert back == msg
    assert back is not msg


def test_sample_mesh_obeys_the_array_rules():
    mesh = msgs_demo.skirt_mesh(rings=5, segments=12)
    assert len(mesh.vertex_state) == len(mesh.vertices) == 60
    assert len(mesh.triangles) == 2 * 4 * 12
    assert max(max(t.vertex_indices) for t in mesh.triangles) < len(mesh.vertices)
    assert list(mesh.vertex_state[:12]) == [ClothMesh.VERTEX_FIXED] * 12
    assert set(mesh.vertex_state[12:]) == {ClothMesh.VERTEX_FREE}
    d = mesh.wind.direction
    assert math.isclose(d.x ** 2 + d.y ** 2 + d.z ** 2, 1.0)


@pytest.mark.parametrize('typename', TYPES)
def test_msg_files_agree_with_rosidl(store, typename):
    # same RIHS01 hash as rosidl computed from the same .msg at build time
    assert store.hash_rihs01(typename) == msgs_demo.rosidl_type_hash(typename)
    # constants of the .msg reach rosbags with the values of the generated classes
    cls = msgs_demo.message_class(typename)
    consts, _ = store.fielddefs[typename]
    if typename != 'clothmocap_msgs/msg/Wind':
        assert consts, f'{typename}: no constants reached rosbags'
    for name, _, value in consts:
        assert getattr(cls, name) == value


def test_mcap_bag_roundtrip(tmp_path, store):
    messages = all_messages()
    bag = tmp_path / 'bag'
    with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for i, (typename, msg) in enumerate(messages):
            if typename not in conns:
                conns[typename] = writer.add_connection(
                    msgs_demo.TOPICS[typename], typename, typestore=store)
            writer.write(conns[typename], 1_000 + i, serialize_message(msg))
    assert list(bag.glob('*.mcap')), 'no .mcap file written'
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['storage_identifier'] == 'mcap' and info['version'] == 9
    assert info['message_count'] == len(messages)

    with Reader(bag) as reader:
        records = list(reader.messages())
        by_type = {c.msgtype: c for c in reader.connections}
    assert [c.msgtype for c, _, _ in records] == [t for t, _ in messages]
    assert [ts for _, ts, _ in records] == [1_000 + i for i in range(len(messages))]

    for (typename, msg), (conn, _, raw) in zip(messages, records):
        cls = msgs_demo.message_class(typename)
        # raw CDR from the bag is what rclpy wrote
        assert deserialize_message(bytes(raw), cls) == msg
        # rosbags decodes it with the .msg types and re-encodes it readably for rclpy
        decoded = store.deserialize_cdr(raw, typename)
        assert deserialize_message(bytes(store.serialize_cdr(decoded, typename)), cls) == msg
        assert conn.msgdef.data and conn.msgdef.format.name == 'MSG'

    # a reader without the .msg files rebuilds the types from the definitions in the bag
    fresh = get_typestore(Stores.ROS2_JAZZY)
    for typename, conn in by_type.items():
        fresh.register(get_types_from_msg(conn.msgdef.data, typename))
    for (typename, msg), (_, _, raw) in zip(messages, records):
        decoded = fresh.deserialize_cdr(raw, typename)
        cls = msgs_demo.message_class(typename)
        assert deserialize_message(bytes(fresh.serialize_cdr(decoded, typename)), cls) == msg


def test_bag_fields_read_back_by_name(tmp_path, store):
    messages = msgs_demo.sample_messages()
    msgs_demo.write_bag(str(tmp_path / 'demo'), messages, store)
    records = {r[1]: r[3] for r in msgs_demo.read_bag(str(tmp_path / 'demo'), store)}
    mesh = records['clothmocap_msgs/msg/ClothMesh']
    src = messages['clothmocap_msgs/msg/ClothMesh']
    assert mesh.garment_type == ClothMesh.GARMENT_SKIRT
    assert len(mesh.vertices) == len(src.vertices) == len(mesh.vertex_state)
    assert mesh.vertices[7].z == pytest.approx(src.vertices[7].z)
    assert mesh.triangles[3].vertex_indices.tolist() == list(src.triangles[3].vertex_indices)
    assert mesh.wind.force == pytest.approx(0.2)
    status = records['clothmocap_msgs/msg/TrackingStatus']
    assert status.cameras == ['cam0', 'cam1', 'cam2', 'cam3']
    assert status.contour_residual_px.tolist() == pytest.approx([1.25, 0.75, 2.5, 1.0])
    assert status.converged and status.outcome == TrackingStatus.OUTCOME_OK


def test_msgs_demo_command(capsys):
    from clothmocap_bringup.cli import main

    assert main(['msgs-demo']) == 0
    out = capsys.readouterr().out
    assert 'all round trips ok' in out
    assert out.count('hash=ok') == 3


def test_msg_parse_error_names_the_file(tmp_path):
    (tmp_path / 'Broken.msg').write_text('float64[ broken\n')
    with pytest.raises(ValueError, match='clothmocap_msgs/msg/Broken.msg'):
        interfaces.register_types(get_typestore(Stores.ROS2_JAZZY), str(tmp_path))
