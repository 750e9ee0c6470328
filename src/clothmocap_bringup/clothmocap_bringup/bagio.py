"""
Bag reading and writing for the player, the recorder and the report (no rclpy import).

rosbag2 bags are read and written with ``rosbags``; messages stay raw CDR (the bytes rclpy
publishes and receives with ``raw=True``), so the player and the recorder never deserialize
images. The typestore knows every ROS 2 Jazzy standard type plus the clothmocap_msgs types,
registered from the package's own ``.msg`` files.

Frames: the contract's camera topics carry one message per camera and frame, all with the same
header stamp, which equals the log time. :func:`iter_frames` groups consecutive messages with the
same log time into a :class:`Frame`.
"""

from dataclasses import dataclass, field
import os
import struct

#: The outputs ``clothmocap run`` records besides the per-camera silhouettes.
OUTPUT_TOPICS = {
    '/joint_states': 'sensor_msgs/msg/JointState',
    '/root_pose': 'geometry_msgs/msg/PoseStamped',
    '/cloth_mesh': 'clothmocap_msgs/msg/ClothMesh',
    '/cloth_marker': 'visualization_msgs/msg/Marker',
    '/tracking_status': 'clothmocap_msgs/msg/TrackingStatus',
}
IMAGE_TYPE = 'sensor_msgs/msg/Image'
CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
CLOCK_TYPE = 'rosgraph_msgs/msg/Clock'
STATUS_TOPIC = '/tracking_status'
#: The recorder echoes every status here once the bag holds it (``run`` paces lockstep on it).
RECORDED_STATUS_TOPIC = '/recorder/tracking_status'

_TYPESTORE = None


def camera_topics(camera_names):
    """
    Return the contract's input topics for the given cameras.

    Parameters
    ----------
    camera_names : sequence of str
        Camera names from rig.yaml (``cam0`` ...).

    Returns
    -------
    dict of str to str
        Topic -> message type, ``/camK/image_raw`` and ``/camK/camera_info`` per camera.
    """
    topics = {}
    for name in camera_names:
        topics[f'/{name}/image_raw'] = IMAGE_TYPE
        topics[f'/{name}/camera_info'] = CAMERA_INFO_TYPE
    return topics


def output_topics(camera_names, shape_priors=False):
    """
    Return every topic ``clothmocap run`` records, topic -> message type.

    Parameters
    ----------
    camera_names : sequence of str
    shape_priors : bool
        Also record each camera's ``/camK/shape_prior`` (mono8, as large as a silhouette).
    """
    topics = dict(OUTPUT_TOPICS)
    for name in camera_names:
        topics[f'/{name}/silhouette'] = IMAGE_TYPE
        if shape_priors:
            topics[f'/{name}/shape_prior'] = IMAGE_TYPE
    return topics


def typestore():
    """
    Return the rosbags typestore of ROS 2 Jazzy plus the clothmocap_msgs types (cached).

    Returns
    -------
    rosbags.typesys.store.Typestore
    """
    global _TYPESTORE
    if _TYPESTORE is None:
        from .interfaces import typestore as make_typestore
        _TYPESTORE = make_typestore()
    return _TYPESTORE


def header_stamp_ns(raw):
    """
    Return the header stamp of a serialized message whose first field is a std_msgs/Header.

    Parameters
    ----------
    raw : bytes or memoryview
        CDR with its 4-byte encapsulation header (as rclpy and rosbag2 store it).

    Returns
    -------
    int or None
        ``sec * 1e9 + nanosec``; None if the buffer is too short.
    """
    if len(raw) < 12:
        return None
    little = raw[1] == 1  # CDR_LE / CDR_BE encapsulation kind
    sec, nanosec = struct.unpack_from('<iI' if little else '>iI', raw, 4)
    return sec * 1_000_000_000 + nanosec


def clock_cdr(stamp_ns):
    """
    Return a serialized rosgraph_msgs/Clock for ``stamp_ns`` (nanoseconds).

    Parameters
    ----------
    stamp_ns : int

    Returns
    -------
    bytes
        CDR little endian with encapsulation header.
    """
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return struct.pack('<4siI', b'\x00\x01\x00\x00', sec, nanosec)


@dataclass
class Frame:
    """
    One synchronized set of camera messages.

    Attributes
    ----------
    index : int
        0-based position in the bag.
    log_ns : int
        Bag log time, ns.
    stamp_ns : int
        Header stamp of the frame's images (of its first message with a header otherwise).
    messages : list of (str, bytes)
        Topic and raw CDR, in bag order.
    """

    index: int
    log_ns: int
    stamp_ns: int
    messages: list = field(default_factory=list)


def open_reader(bag_dir):
    """
    Open a rosbag2 bag (mcap or sqlite3) for reading.

    Returns an opened ``rosbags.highlevel.AnyReader``; the caller closes it. Raises
    FileNotFoundError naming the path if it is not a bag.
    """
    from rosbags.highlevel import AnyReader
    from pathlib import Path
    if not os.path.isdir(bag_dir) or not os.path.isfile(os.path.join(bag_dir, 'metadata.yaml')):
        raise FileNotFoundError(f'{bag_dir}: not a rosbag2 bag directory (no metadata.yaml)')
    reader = AnyReader([Path(bag_dir)], default_typestore=typestore())
    reader.open()
    return reader


def iter_frames(reader, topics, start_ns=None, skipped=None, by='stamp'):
    """
    Group a bag's messages on ``topics`` into frames by header stamp (or log time).

    Consecutive messages with the same header stamp form a frame (the contract: the cameras of
    one frame share one stamp, which is also the log time). A message whose stamp belongs to a
    frame already closed (a duplicated stamp) is skipped, as
    :func:`clothmocap_core.sequence.inspect_bag` counts frames: one per distinct stamp.

    Parameters
    ----------
    reader : rosbags.highlevel.AnyReader
        Opened reader.
    topics : collection of str
        Topics to include (others are skipped without being read).
    start_ns : int, optional
        Skip messages logged before this time.
    skipped : list, optional
        Receives ``(topic, stamp_ns)`` of every skipped duplicate.
    by : str
        ``'stamp'``: group by header stamp (log time for types without a header) and skip
        duplicates; ``'log'``: group by log time only, skip nothing (plain replay).

    Yields
    ------
    Frame
        In bag order; ``stamp_ns`` is the messages' header stamp.
    """
    conns = [c for c in reader.connections if c.topic in topics]
    if not conns:
        return
    stamped = {c.id: by == 'stamp' and has_header(c.msgtype) for c in conns}
    frame = None
    closed = set()
    index = 0
    for conn, log_ns, raw in reader.messages(connections=conns, start=start_ns):
        stamp = header_stamp_ns(raw) if stamped[conn.id] else None
        if stamp is None:
            stamp = log_ns
        if frame is not None and stamp != frame.stamp_ns:
            if by == 'stamp':
                closed.add(frame.stamp_ns)
            yield frame
            index += 1
            frame = None
        if stamp in closed:
            if skipped is not None:
                skipped.append((conn.topic, stamp))
            continue
        if frame is None:
            frame = Frame(index=index, log_ns=log_ns, stamp_ns=stamp)
        frame.messages.append((conn.topic, bytes(raw)))
    if frame is not None:
        yield frame


def has_header(msgtype):
    """Return True if ``msgtype``'s first field is a std_msgs/Header (typestore lookup)."""
    fields = typestore().fielddefs.get(msgtype)
    if not fields:
        return False
    fields = fields[1] if isinstance(fields, tuple) else fields
    if not fields:
        return False
    name, desc = fields[0]
    return name == 'header' and 'std_msgs/msg/Header' in str(desc)


def connection_types(reader):
    """Return the bag's topics, topic -> message type (the first connection's)."""
    types = {}
    for conn in reader.connections:
        types.setdefault(conn.topic, conn.msgtype)
    return types


class BagWriter:
    """
    A rosbag2 writer of raw CDR messages (rosbags Writer, rosbag2 version 9).

    Parameters
    ----------
    path : str
        Bag directory to create; must not exist.
    storage : str
        ``'mcap'`` (default) or ``'sqlite3'``.
    """

    def __init__(self, path, storage='mcap'):
        from rosbags.rosbag2 import StoragePlugin, Writer
        plugin = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}[storage]
        self.path = path
        self._writer = Writer(path, version=9, storage_plugin=plugin)
        self._writer.open()
        self._connections = {}
        self.counts = {}
        self.closed = False

    def add_topic(self, topic, msgtype):
        """
        Declare a topic; the message definition comes from the typestore.

        Raises KeyError naming the type if the typestore does not know it.
        """
        if topic in self._connections:
            return
        store = typestore()
        if msgtype not in store.fielddefs:
            raise KeyError(f'{topic}: message type {msgtype} unknown to the bag typestore')
        self._connections[topic] = self._writer.add_connection(topic, msgtype, typestore=store)
        self.counts[topic] = 0

    def has_topic(self, topic):
        """Return True if ``topic`` has been declared."""
        return topic in self._connections

    def write(self, topic, log_ns, raw):
        """Write one raw CDR message with log time ``log_ns`` (ns)."""
        self._writer.write(self._connections[topic], int(log_ns), raw)
        self.counts[topic] += 1

    def close(self):
        """Write the bag's index and metadata.yaml (idempotent)."""
        if not self.closed:
            self.closed = True
            self._writer.close()


def read_messages(bag_dir, topics=None):
    """
    Read and deserialize every message on ``topics`` (all if None).

    Returns
    -------
    dict of str to list of (int, object)
        Topic -> [(log time ns, message)] in log-time order; messages as rosbags dataclasses.
    """
    reader = open_reader(bag_dir)
    try:
        store = typestore()
        conns = [c for c in reader.connections if topics is None or c.topic in topics]
        out = {c.topic: [] for c in conns}
        if not conns:
            return out
        for conn, log_ns, raw in reader.messages(connections=conns):
            out[conn.topic].append((log_ns, store.deserialize_cdr(raw, conn.msgtype)))
        return out
    finally:
        reader.close()


def stamp_of(msg):
    """Return a rosbags message's ``header.stamp`` in ns."""
    s = msg.header.stamp
    return int(s.sec) * 1_000_000_000 + int(s.nanosec)
