"""Serialized (CDR) forms of the tracker's large per-frame messages, built with numpy.

``/cloth_mesh`` (clothmocap_msgs/ClothMesh) and ``/cloth_marker`` (visualization_msgs/Marker
TRIANGLE_LIST) carry one ``geometry_msgs/Point`` per garment vertex and per triangle corner:
about 1,200 vertices and 7,000 corners for the default skirt grid.  Building them as rclpy
message objects and letting rclpy serialize them costs a Python object per point; here the
same bytes are written from the arrays directly, and the node publishes them with
``Publisher.publish(bytes)``.  The layout is plain CDR (little endian, XCDR1, the
encapsulation header ``00 01 00 00``), each primitive aligned to its size relative to the
start of the payload, as rmw_fastrtps writes it; ``test/test_cdr.py`` checks the bytes
against ``rclpy.serialization.serialize_message`` of the same messages.

No rclpy import.
"""

import numpy as np

#: visualization_msgs/Marker constants used here.
MARKER_TRIANGLE_LIST = 11
MARKER_ADD = 0
MARKER_DELETE = 2


class CdrWriter:
    """Append CDR primitives to a buffer (little endian, aligned to the payload start)."""

    def __init__(self):
        self.parts = [b'\x00\x01\x00\x00']
        self.size = 0          # payload bytes written so far (alignment origin)

    def _put(self, data):
        self.parts.append(data)
        self.size += len(data)

    def align(self, n):
        """Pad with zeros to a multiple of ``n`` bytes."""
        pad = -self.size % n
        if pad:
            self._put(b'\x00' * pad)

    def array(self, values, dtype):
        """Write the elements of ``values`` as ``dtype`` (no length prefix), aligned."""
        a = np.ascontiguousarray(values, dtype=np.dtype(dtype).newbyteorder('<'))
        self.align(a.dtype.itemsize)
        self._put(a.tobytes())

    def u8(self, v):
        self.array([v], 'u1')

    def i32(self, v):
        self.array([v], 'i4')

    def u32(self, v):
        self.array([v], 'u4')

    def f32(self, *v):
        self.array(v, 'f4')

    def f64(self, *v):
        self.array(v, 'f8')

    def string(self, s):
        b = s.encode('utf-8') + b'\x00'
        self.u32(len(b))
        self._put(b)

    def sequence(self, values, dtype, width=1):
        """Write a sequence: its length (elements of ``width`` values), then the values."""
        a = np.asarray(values, dtype=dtype).reshape(-1)
        self.u32(a.size // width)
        if a.size:
            self.array(a, dtype)

    def header(self, stamp_ns, frame_id):
        """Write a std_msgs/Header."""
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        self.i32(sec)
        self.u32(nanosec)
        self.string(frame_id)

    def bytes(self):
        """Return the serialized message (encapsulation header included)."""
        return b''.join(self.parts)


def cloth_mesh_cdr(stamp_ns, frame_id, garment_type, vertices, faces, fixed,
                   wind_direction=(0.0, 0.0, 0.0), wind_force=0.0):
    """
    Return a serialized clothmocap_msgs/ClothMesh.

    Parameters
    ----------
    stamp_ns : int
    frame_id : str
    garment_type : int
        One of ``ClothMesh.GARMENT_*``.
    vertices : (n, 3) float
        World frame, m.
    faces : (m, 3) int
        Indices into ``vertices``.
    fixed : (n,) bool
        Fixed points (``VERTEX_FIXED`` = 1), the others free (0).
    wind_direction : (3,) float
    wind_force : float

    Returns
    -------
    bytes
    """
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.u8(garment_type)
    w.sequence(vertices, 'f8', 3)
    w.sequence(faces, 'u4', 3)
    w.sequence(np.asarray(fixed, dtype=bool), 'u1')
    w.f64(*(float(v) for v in wind_direction))
    w.f64(float(wind_force))
    return w.bytes()


def triangle_marker_cdr(stamp_ns, frame_id, vertices, faces, ns='cloth', marker_id=0,
                        rgba=(0.8, 0.2, 0.3, 0.8)):
    """
    Return a serialized visualization_msgs/Marker TRIANGLE_LIST of a mesh (DELETE if empty).

    Parameters
    ----------
    stamp_ns : int
    frame_id : str
    vertices : (n, 3) float
    faces : (m, 3) int
        ``m == 0`` gives the DELETE marker.
    ns : str
    marker_id : int
    rgba : 4 floats

    Returns
    -------
    bytes
    """
    faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    add = len(faces) > 0
    w = CdrWriter()
    w.header(stamp_ns, frame_id)
    w.string(ns)
    w.i32(marker_id)
    w.i32(MARKER_TRIANGLE_LIST)
    w.i32(MARKER_ADD if add else MARKER_DELETE)
    w.f64(0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)                    # pose: position, orientation
    w.f64(*((1.0, 1.0, 1.0) if add else (0.0, 0.0, 0.0)))       # scale
    w.f32(*(rgba if add else (0.0, 0.0, 0.0, 0.0)))             # color
    w.i32(0)                                                    # lifetime
    w.u32(0)
    w.u8(0)                                                     # frame_locked
    corners = np.asarray(vertices, dtype=np.float64)[faces.reshape(-1)] if add else ()
    w.sequence(corners, 'f8', 3)                                # points
    w.u32(0)                                                    # colors
    w.string('')                                                # texture_resource
    w.header(0, '')                                             # texture (CompressedImage)
    w.string('')
    w.u32(0)
    w.u32(0)                                                    # uv_coordinates
    w.string('')                                                # text
    w.string('')                                                # mesh_resource
    w.string('')                                                # mesh_file
    w.u32(0)
    w.u8(0)                                                     # mesh_use_embedded_materials
    return w.bytes()
