"""The numpy-written CDR of /cloth_mesh and /cloth_marker decodes to the rclpy messages."""

import types

import numpy as np
import pytest

pytest.importorskip('rclpy')
pytest.importorskip('clothmocap_msgs.msg')

from clothmocap_msgs.msg import ClothMesh, Wind  # noqa: E402
from geometry_msgs.msg import Point  # noqa: E402
from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from shape_msgs.msg import MeshTriangle  # noqa: E402
from std_msgs.msg import Header  # noqa: E402
from visualization_msgs.msg import Marker  # noqa: E402

from clothmocap_tracker import cdr  # noqa: E402
from clothmocap_tracker.node import cloth_cdr  # noqa: E402

STAMP = 12 * 10 ** 9 + 345


def _header(frame_id='world'):
    h = Header()
    h.stamp.sec, h.stamp.nanosec = divmod(STAMP, 10 ** 9)
    h.frame_id = frame_id
    return h


def _reference(V, F, fixed, code, direction, force):
    """Build the two messages field by field with rclpy's classes."""
    mesh = ClothMesh(header=_header(), garment_type=code)
    mesh.vertices = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in V]
    mesh.triangles = [MeshTriangle(vertex_indices=[int(a), int(b), int(c)]) for a, b, c in F]
    mesh.vertex_state = [ClothMesh.VERTEX_FIXED if f else ClothMesh.VERTEX_FREE for f in fixed]
    mesh.wind = Wind()
    mesh.wind.direction.x, mesh.wind.direction.y, mesh.wind.direction.z = map(float, direction)
    mesh.wind.force = float(force)
    marker = Marker(header=_header(), ns='cloth', id=0, type=Marker.TRIANGLE_LIST)
    if len(F):
        marker.action = Marker.ADD
        marker.scale.x = marker.scale.y = marker.scale.z = 1.0
        marker.color.r, marker.color.g, marker.color.b, marker.color.a = 0.8, 0.2, 0.3, 0.8
        marker.points = [mesh.vertices[i] for i in np.asarray(F).reshape(-1)]
    else:
        marker.action = Marker.DELETE
    # Round trip: float32 fields (the colour) as they travel.
    return (deserialize_message(serialize_message(mesh), ClothMesh),
            deserialize_message(serialize_message(marker), Marker))


@pytest.mark.parametrize('n', [0, 1, 7, 1200])
def test_cloth_cdr_decodes_to_the_same_messages(n):
    rng = np.random.default_rng(n)
    V = rng.normal(size=(n, 3))
    F = rng.integers(0, max(n, 1), size=(2 * n, 3))
    fixed = rng.random(n) > 0.5
    wind = types.SimpleNamespace(direction=np.array([0.6, 0.8, 0.0]), force=0.2) if n else None
    result = types.SimpleNamespace(
        cloth=types.SimpleNamespace(vertices=V, faces=F, fixed=fixed) if n else None, wind=wind)
    mesh_raw, marker_raw = cloth_cdr(result, 'skirt', STAMP, 'world')
    ref_mesh, ref_marker = _reference(V, F, fixed, ClothMesh.GARMENT_SKIRT,
                                      wind.direction if wind else (0, 0, 0),
                                      wind.force if wind else 0.0)
    assert deserialize_message(mesh_raw, ClothMesh) == ref_mesh
    assert deserialize_message(marker_raw, Marker) == ref_marker


def test_writer_aligns_to_the_payload_start():
    w = cdr.CdrWriter()
    w.u8(1)
    w.f64(2.0)
    raw = w.bytes()
    assert raw[:4] == b'\x00\x01\x00\x00'
    assert len(raw) == 4 + 16 and raw[5:12] == b'\x00' * 7
    assert np.frombuffer(raw[12:], '<f8')[0] == 2.0
