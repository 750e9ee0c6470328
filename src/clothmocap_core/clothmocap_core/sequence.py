"""Sequence directories and their bags: structural validation and frame grouping (data contract).

A sequence is ``<seq>/bag/`` (rosbag2, mcap or sqlite3), ``<seq>/rig.yaml`` and
``<seq>/subject.yaml``.  :func:`inspect_bag` finds every structural problem (missing camera topics,
wrong types, unsupported encodings, image sizes that do not match the rig) as a
:class:`~clothmocap_core.errors.ContractError`, and lists the single-frame defects (duplicated or
out-of-order stamps, a bad image mid-bag, a missing camera) that must not stop a run.
"""

from dataclasses import dataclass, field
import os

import numpy as np

from .errors import ContractError
from .rig import load_rig
from .subject import load_subject

IMAGE_TYPE = 'sensor_msgs/msg/Image'
CAMERA_INFO_TYPE = 'sensor_msgs/msg/CameraInfo'
JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
ENCODINGS = {'rgb8': 3, 'bgr8': 3, 'mono8': 1}

GT_JOINT_STATES = '/ground_truth/joint_states'
GT_ROOT_POSE = '/ground_truth/root_pose'


def image_topic(camera):
    """Return the image topic of a camera name (``/cam0/image_raw``)."""
    return f'/{camera}/image_raw'


def camera_info_topic(camera):
    """Return the camera_info topic of a camera name."""
    return f'/{camera}/camera_info'


def gt_mask_topic(camera):
    """Return the ground-truth mask topic of a camera name."""
    return f'/{camera}/ground_truth/mask'


@dataclass
class BagInfo:
    """What :func:`inspect_bag` found in a sequence bag.

    Attributes
    ----------
    stamps : (F,) int64
        Frame stamps (ns), sorted, unique: one frame per distinct image stamp.
    present : (F, C) bool
        Whether camera ``c`` has a valid image for frame ``f``.
    defects : dict
        Frame index -> list of one-line defect descriptions.
    """

    path: str
    storage: str
    cameras: list
    stamps: np.ndarray
    present: np.ndarray
    defects: dict = field(default_factory=dict)
    topics: dict = field(default_factory=dict)
    has_ground_truth: bool = False
    has_masks: bool = False
    frame_period_ns: int = 0

    @property
    def n_frames(self):
        """Return the number of frames."""
        return len(self.stamps)

    @property
    def n_defects(self):
        """Return the number of single-frame defects."""
        return sum(len(v) for v in self.defects.values())


def bag_storage(bag_dir):
    """Return ``'mcap'`` or ``'sqlite3'`` from a bag's metadata.yaml, raising ContractError."""
    import yaml
    meta = os.path.join(bag_dir, 'metadata.yaml')
    if not os.path.isdir(bag_dir):
        raise ContractError(bag_dir, '', 'bag directory not found')
    if not os.path.isfile(meta):
        raise ContractError(meta, '', 'file not found (not a rosbag2 bag)')
    try:
        with open(meta) as f:
            doc = yaml.safe_load(f)
        info = doc['rosbag2_bagfile_information']
        storage = info['storage_identifier']
        files = info.get('relative_file_paths') or []
    except Exception:
        raise ContractError(meta, 'rosbag2_bagfile_information', 'malformed bag metadata') from None
    if storage not in ('mcap', 'sqlite3'):
        raise ContractError(meta, 'storage_identifier', f'unsupported storage {storage!r}')
    for rel in files:
        if not os.path.isfile(os.path.join(bag_dir, rel)):
            raise ContractError(os.path.join(bag_dir, rel), '', 'bag storage file missing')
    return storage


def open_reader(bag_dir):
    """Open a rosbag2 bag with rosbags' AnyReader, turning failures into ContractError.

    Returns
    -------
    rosbags.highlevel.AnyReader
        Opened; the caller closes it.
    """
    from pathlib import Path
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore
    bag_storage(bag_dir)
    reader = AnyReader([Path(bag_dir)], default_typestore=get_typestore(Stores.ROS2_JAZZY))
    try:
        reader.open()
    except Exception as e:
        raise ContractError(bag_dir, '', f'bag cannot be read ({type(e).__name__}: '
                            f'{str(e).splitlines()[0] if str(e) else "corrupt"})') from None
    return reader


def stamp_ns(header):
    """Return a header stamp in nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def image_to_array(msg, where='image'):
    """Convert a sensor_msgs/Image (rclpy or rosbags) to a numpy array.

    Parameters
    ----------
    msg : sensor_msgs/msg/Image
        Encoding rgb8, bgr8 or mono8.

    Returns
    -------
    (h, w, 3) uint8 RGB, or (h, w) uint8 for mono8.

    Raises
    ------
    ContractError
        Unsupported encoding or inconsistent size/step/data length.
    """
    enc = msg.encoding
    if enc not in ENCODINGS:
        raise ContractError(where, 'encoding', f'unsupported image encoding {enc!r} '
                            '(expected rgb8, bgr8 or mono8)')
    ch = ENCODINGS[enc]
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    data = np.frombuffer(bytes(msg.data) if not isinstance(msg.data, np.ndarray) else msg.data,
                         dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * ch or len(data) < step * h:
        raise ContractError(where, 'data', f'image {w}x{h} step {step} does not match '
                            f'{len(data)} bytes of data')
    img = data[:step * h].reshape(h, step)[:, :w * ch]
    if ch == 3:
        img = img.reshape(h, w, 3)
        if enc == 'bgr8':
            img = img[:, :, ::-1]
    return np.ascontiguousarray(img)


def inspect_bag(bag_dir, rig, check_images=True):
    """Validate a sequence bag against the rig and group its frames.

    Parameters
    ----------
    bag_dir : str
        The ``bag/`` directory.
    rig : clothmocap_core.rig.Rig
    check_images : bool
        Decode every image to check its encoding and size (a defect for single bad frames);
        otherwise only the first image of each camera is decoded.

    Returns
    -------
    BagInfo

    Raises
    ------
    ContractError
        A structural problem: bag unreadable, a camera topic missing or of the wrong type, the
        first image of a camera with an unsupported encoding or a size other than rig.yaml's.
    """
    reader = open_reader(bag_dir)
    try:
        return _inspect(reader, bag_dir, rig, check_images)
    finally:
        reader.close()


def _inspect(reader, bag_dir, rig, check_images):
    topics = {c.topic: c.msgtype for c in reader.connections}
    for cam in rig.cameras:
        for topic, typ in ((image_topic(cam.name), IMAGE_TYPE),
                           (camera_info_topic(cam.name), CAMERA_INFO_TYPE)):
            if topic not in topics:
                raise ContractError(topic, '', f'camera topic missing from bag {bag_dir}')
            if topics[topic] != typ:
                raise ContractError(topic, '', f'has type {topics[topic]}, expected {typ}')
    has_gt = topics.get(GT_JOINT_STATES) == JOINT_STATE_TYPE and topics.get(GT_ROOT_POSE) == POSE_TYPE
    has_masks = all(topics.get(gt_mask_topic(c.name)) == IMAGE_TYPE for c in rig.cameras)
    names = rig.names
    by_topic = {image_topic(n): i for i, n in enumerate(names)}
    conns = [c for c in reader.connections if c.topic in by_topic]
    seen = [dict() for _ in names]          # stamp -> valid?
    last = [None] * len(names)
    defects = {}                            # stamp -> [text]
    first_checked = [False] * len(names)
    for conn, _, raw in reader.messages(connections=conns):
        ci = by_topic[conn.topic]
        cam = rig.cameras[ci]
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except Exception:
            if not first_checked[ci]:
                raise ContractError(conn.topic, '', 'first message cannot be deserialized') from None
            defects.setdefault(None, []).append(f'{conn.topic}: undecodable message skipped')
            continue
        t = stamp_ns(msg.header)
        valid = True
        if check_images or not first_checked[ci]:
            try:
                img = image_to_array(msg, where=conn.topic)
                if img.shape[0] != cam.height or img.shape[1] != cam.width:
                    raise ContractError(conn.topic, '', f'image size {img.shape[1]}x{img.shape[0]}'
                                        f' does not match rig.yaml {cam.width}x{cam.height}')
            except ContractError as e:
                if not first_checked[ci]:
                    raise
                defects.setdefault(t, []).append(str(e))
                valid = False
            first_checked[ci] = True
        if t in seen[ci]:
            defects.setdefault(t, []).append(f'{conn.topic}: duplicated stamp {t} (later copy '
                                             'ignored)')
            continue
        if last[ci] is not None and t < last[ci]:
            defects.setdefault(t, []).append(f'{conn.topic}: stamp {t} out of order')
        last[ci] = t if last[ci] is None else max(last[ci], t)
        seen[ci][t] = valid
    stamps = np.array(sorted(set().union(*[s.keys() for s in seen])), dtype=np.int64)
    if len(stamps) == 0:
        raise ContractError(bag_dir, '', 'bag holds no camera images')
    index = {int(t): i for i, t in enumerate(stamps)}
    present = np.zeros((len(stamps), len(names)), dtype=bool)
    for ci, s in enumerate(seen):
        for t, valid in s.items():
            present[index[t], ci] = valid
    frame_defects = {}
    for t, texts in defects.items():
        frame_defects.setdefault(index.get(t, -1) if t is not None else -1, []).extend(texts)
    for f in np.flatnonzero(~present.all(axis=1)):
        missing = [names[c] for c in np.flatnonzero(~present[f])]
        frame_defects.setdefault(int(f), []).append(f'no valid image from {", ".join(missing)}')
    period = int(np.median(np.diff(stamps))) if len(stamps) > 1 else 0
    return BagInfo(path=str(bag_dir), storage=bag_storage(bag_dir), cameras=names, stamps=stamps,
                   present=present, defects=frame_defects, topics=topics,
                   has_ground_truth=has_gt, has_masks=has_masks, frame_period_ns=period)


@dataclass
class Sequence:
    """A validated sequence directory."""

    path: str
    rig: object
    subject: object
    bag: BagInfo

    @property
    def bag_dir(self):
        """Return the bag directory."""
        return os.path.join(self.path, 'bag')


def load_sequence(seq_dir, check_images=True):
    """Validate a whole sequence directory before anything runs.

    Raises
    ------
    ContractError
        The first structural problem found, naming the file or topic and field.
    """
    seq_dir = str(seq_dir)
    if not os.path.isdir(seq_dir):
        raise ContractError(seq_dir, '', 'sequence directory not found')
    rig = load_rig(os.path.join(seq_dir, 'rig.yaml'))
    subject = load_subject(os.path.join(seq_dir, 'subject.yaml'))
    info = inspect_bag(os.path.join(seq_dir, 'bag'), rig, check_images=check_images)
    return Sequence(path=seq_dir, rig=rig, subject=subject, bag=info)


def read_ground_truth(bag_dir):
    """Read the ground-truth joint states and root poses of a synthetic sequence.

    Returns
    -------
    dict
        ``stamps`` (F,) int64, ``theta`` (F, N_JOINTS) float64 in contract order (NaN for a
        joint absent from the message), ``M_root`` (F, 4, 4) float64.
    """
    from .kinematics import JOINT_NAMES, matrix_from_quaternion
    reader = open_reader(bag_dir)
    try:
        js, poses = {}, {}
        conns = [c for c in reader.connections if c.topic in (GT_JOINT_STATES, GT_ROOT_POSE)]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            t = stamp_ns(msg.header)
            if conn.topic == GT_JOINT_STATES:
                th = np.full(len(JOINT_NAMES), np.nan)
                for name, pos in zip(msg.name, msg.position):
                    if name in JOINT_NAMES:
                        th[JOINT_NAMES.index(name)] = pos
                js[t] = th
            else:
                p, q = msg.pose.position, msg.pose.orientation
                M = np.eye(4)
                M[:3, :3] = matrix_from_quaternion([q.x, q.y, q.z, q.w])
                M[:3, 3] = [p.x, p.y, p.z]
                poses[t] = M
    finally:
        reader.close()
    stamps = np.array(sorted(set(js) & set(poses)), dtype=np.int64)
    return {'stamps': stamps,
            'theta': np.array([js[t] for t in stamps]).reshape(-1, len(JOINT_NAMES)),
            'M_root': np.array([poses[t] for t in stamps]).reshape(-1, 4, 4)}


def iter_frames(bag_dir, rig, topics=('image_raw',)):
    """Yield the frames of a bag grouped by exact stamp, in stamp order.

    Parameters
    ----------
    topics : tuple of str
        Per-camera topic suffixes to collect (``image_raw``, ``ground_truth/mask``,
        ``silhouette``).

    Yields
    ------
    stamp : int
        Nanoseconds.
    frame : dict
        ``(camera, suffix) -> array`` for the images present (RGB or mono).
    """
    reader = open_reader(bag_dir)
    try:
        wanted = {f'/{c}/{s}': (c, s) for c in rig.names for s in topics}
        conns = [c for c in reader.connections if c.topic in wanted]
        pending = {}
        # Log time equals the header stamp (contract), so the reader yields frames in order:
        # a frame is complete once a later stamp appears.  Memory stays at about one frame.
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            t = stamp_ns(msg.header)
            for old in sorted(k for k in pending if k < t):
                yield old, pending.pop(old)
            try:
                img = image_to_array(msg, where=conn.topic)
            except ContractError:
                img = None
            frame = pending.setdefault(t, {})
            if img is not None:
                frame.setdefault(wanted[conn.topic], img)
        for t in sorted(pending):
            yield t, pending[t]
    finally:
        reader.close()
