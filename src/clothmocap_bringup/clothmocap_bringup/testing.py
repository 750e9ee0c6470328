"""
Helpers for tests and benchmarks of the graph tools (no rclpy import).

:func:`write_camera_bag` writes a small contract-shaped bag (``/camK/image_raw`` and
``/camK/camera_info`` per camera, one stamp per frame, log time = stamp) with rosbags, so the
player, recorder and topic tools can be tested without the studio.
"""

import numpy as np

from . import bagio


def _header(store, stamp_ns, frame_id):
    Time = store.types['builtin_interfaces/msg/Time']
    Header = store.types['std_msgs/msg/Header']
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id)


def image_msg(stamp_ns, frame_id, pixels, encoding='rgb8'):
    """
    Return a rosbags sensor_msgs/Image.

    Parameters
    ----------
    stamp_ns : int
    frame_id : str
    pixels : (h, w, 3) or (h, w) uint8
    encoding : str
    """
    store = bagio.typestore()
    Image = store.types['sensor_msgs/msg/Image']
    pixels = np.ascontiguousarray(pixels, dtype=np.uint8)
    h, w = pixels.shape[:2]
    channels = 1 if pixels.ndim == 2 else pixels.shape[2]
    return Image(header=_header(store, stamp_ns, frame_id), height=h, width=w,
                 encoding=encoding, is_bigendian=0, step=w * channels,
                 data=pixels.reshape(-1))


def camera_info_msg(stamp_ns, frame_id, width, height, fx=500.0):
    """Return a rosbags sensor_msgs/CameraInfo with a plain pinhole K."""
    store = bagio.typestore()
    Info = store.types['sensor_msgs/msg/CameraInfo']
    Roi = store.types['sensor_msgs/msg/RegionOfInterest']
    K = np.array([fx, 0, width / 2, 0, fx, height / 2, 0, 0, 1], dtype=np.float64)
    P = np.array([fx, 0, width / 2, 0, 0, fx, height / 2, 0, 0, 0, 1, 0], dtype=np.float64)
    return Info(header=_header(store, stamp_ns, frame_id), height=height, width=width,
                distortion_model='plumb_bob', d=np.zeros(5), k=K, r=np.eye(3).reshape(-1),
                p=P, binning_x=0, binning_y=0,
                roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False))


def write_camera_bag(path, frames=5, cameras=('cam0', 'cam1'), width=64, height=48,
                     period_ns=100_000_000, t0_ns=1_700_000_000_000_000_000, storage='mcap',
                     extra=None):
    """
    Write a contract-shaped camera bag.

    Parameters
    ----------
    path : str
        Bag directory to create.
    frames : int
    cameras : sequence of str
    width, height : int
    period_ns : int
        Frame period.
    t0_ns : int
        Stamp of the first frame.
    storage : str
    extra : callable, optional
        ``extra(writer, frame_index, stamp_ns)`` may add messages per frame (through
        :class:`bagio.BagWriter`).

    Returns
    -------
    list of int
        The frame stamps, ns.
    """
    store = bagio.typestore()
    writer = bagio.BagWriter(path, storage=storage)
    for cam in cameras:
        writer.add_topic(f'/{cam}/image_raw', bagio.IMAGE_TYPE)
        writer.add_topic(f'/{cam}/camera_info', bagio.CAMERA_INFO_TYPE)
    rng = np.random.default_rng(0)
    stamps = []
    for k in range(frames):
        stamp = t0_ns + k * period_ns
        stamps.append(stamp)
        for j, cam in enumerate(cameras):
            pixels = rng.integers(0, 255, (height, width, 3), dtype=np.uint8)
            pixels[0, 0] = (k % 256, j, 7)
            img = image_msg(stamp, f'{cam}_optical_frame', pixels)
            info = camera_info_msg(stamp, f'{cam}_optical_frame', width, height)
            writer.write(f'/{cam}/image_raw', stamp,
                         store.serialize_cdr(img, bagio.IMAGE_TYPE))
            writer.write(f'/{cam}/camera_info', stamp,
                         store.serialize_cdr(info, bagio.CAMERA_INFO_TYPE))
        if extra is not None:
            extra(writer, k, stamp)
    writer.close()
    return stamps


def ground_truth_angles(k):
    """
    Return the ground-truth joint angles (N_JOINTS,) rad of frame ``k``.

    As :func:`write_sequence` writes them: hip and knee flexion swing, other joints 0.
    """
    from clothmocap_core.kinematics import JOINT_NAMES
    th = np.zeros(len(JOINT_NAMES))
    th[JOINT_NAMES.index('left_hip_flexion')] = 0.3 * np.sin(0.4 * k)
    th[JOINT_NAMES.index('right_hip_flexion')] = -0.3 * np.sin(0.4 * k)
    th[JOINT_NAMES.index('left_knee_flexion')] = 0.5 * (1 - np.cos(0.4 * k))
    th[JOINT_NAMES.index('right_knee_flexion')] = 0.5 * (1 + np.cos(0.4 * k))
    return th


def ground_truth_root(k):
    """Return the ground-truth root pose (4, 4) of frame ``k`` (walking along x)."""
    M = np.eye(4)
    M[0, 3] = 0.02 * k
    return M


def joint_state_msg(stamp_ns, theta):
    """Return a rosbags sensor_msgs/JointState with the contract's joint names."""
    from clothmocap_core.kinematics import JOINT_NAMES
    store = bagio.typestore()
    JS = store.types['sensor_msgs/msg/JointState']
    return JS(header=_header(store, stamp_ns, 'world'), name=list(JOINT_NAMES),
              position=np.asarray(theta, dtype=np.float64), velocity=np.zeros(0),
              effort=np.zeros(0))


def pose_msg(stamp_ns, M):
    """Return a rosbags geometry_msgs/PoseStamped of the 4x4 ``M`` in frame world."""
    from clothmocap_core.kinematics import quaternion_from_matrix
    store = bagio.typestore()
    T = store.types
    q = quaternion_from_matrix(M[:3, :3])
    pose = T['geometry_msgs/msg/Pose'](
        position=T['geometry_msgs/msg/Point'](x=M[0, 3], y=M[1, 3], z=M[2, 3]),
        orientation=T['geometry_msgs/msg/Quaternion'](x=q[0], y=q[1], z=q[2], w=q[3]))
    return T['geometry_msgs/msg/PoseStamped'](header=_header(store, stamp_ns, 'world'),
                                              pose=pose)


def write_sequence(seq_dir, frames=5, cameras=('cam0', 'cam1'), width=64, height=48,
                   period_ns=100_000_000, ground_truth=False, **bag_kwargs):
    """
    Write a minimal contract-shaped sequence: rig.yaml, subject.yaml (a box body) and bag/.

    The images are noise: good for testing the graph's plumbing with stand-in nodes, not for
    tracking. With ``ground_truth`` the bag also holds /ground_truth/joint_states and
    root_pose (:func:`ground_truth_angles`, :func:`ground_truth_root`) and each camera's
    ground-truth mask (the posed box rasterized). Returns the frame stamps.
    """
    import os
    import trimesh
    from clothmocap_core.rig import Camera, look_at, Rig, save_rig
    from clothmocap_core.subject import write_ply
    os.makedirs(seq_dir, exist_ok=True)
    cams = []
    for j, name in enumerate(cameras):
        angle = 2 * np.pi * j / len(cameras)
        eye = (3 * np.cos(angle), 3 * np.sin(angle), 1.2)
        R, t = look_at(eye, (0.0, 0.0, 0.8))
        fx = 0.9 * width
        K = np.array([[fx, 0, width / 2], [0, fx, height / 2], [0, 0, 1.0]])
        cams.append(Camera(name, width, height, K, np.zeros(5), R, t))
    save_rig(Rig(cams), os.path.join(seq_dir, 'rig.yaml'))
    box = trimesh.creation.box(extents=(0.3, 0.4, 1.0))
    V = np.asarray(box.vertices) + (0.0, 0.0, 0.5)
    write_ply(os.path.join(seq_dir, 'subject.ply'), V, np.asarray(box.faces))
    joints = {'pelvis': [0, 0, 0.95], 'left_hip': [0, 0.1, 0.9], 'left_knee': [0, 0.1, 0.5],
              'left_ankle': [0, 0.1, 0.08], 'right_hip': [0, -0.1, 0.9],
              'right_knee': [0, -0.1, 0.5], 'right_ankle': [0, -0.1, 0.08]}
    import yaml
    with open(os.path.join(seq_dir, 'subject.yaml'), 'w') as f:
        yaml.safe_dump({'mesh': 'subject.ply', 'joints': joints,
                        'garment': {'type': 'none'}}, f, default_flow_style=None)
    if ground_truth:
        from clothmocap_core.raster import silhouette
        from clothmocap_core.rig import load_rig
        from clothmocap_core.subject import load_subject
        rig = load_rig(os.path.join(seq_dir, 'rig.yaml'))
        subject = load_subject(os.path.join(seq_dir, 'subject.yaml'))
        store = bagio.typestore()

        def extra(writer, k, stamp):
            for topic, msgtype in (('/ground_truth/joint_states', 'sensor_msgs/msg/JointState'),
                                   ('/ground_truth/root_pose', 'geometry_msgs/msg/PoseStamped')):
                writer.add_topic(topic, msgtype)
            writer.write('/ground_truth/joint_states', stamp, store.serialize_cdr(
                joint_state_msg(stamp, ground_truth_angles(k)), 'sensor_msgs/msg/JointState'))
            M = ground_truth_root(k)
            writer.write('/ground_truth/root_pose', stamp, store.serialize_cdr(
                pose_msg(stamp, M), 'geometry_msgs/msg/PoseStamped'))
            V = subject.pose(M, ground_truth_angles(k))
            for cam in rig.cameras:
                topic = f'/{cam.name}/ground_truth/mask'
                writer.add_topic(topic, bagio.IMAGE_TYPE)
                mask = silhouette(cam, V, subject.faces)
                writer.write(topic, stamp, store.serialize_cdr(
                    image_msg(stamp, cam.frame_id, mask, 'mono8'), bagio.IMAGE_TYPE))
        bag_kwargs['extra'] = extra
    return write_camera_bag(os.path.join(seq_dir, 'bag'), frames=frames, cameras=cameras,
                            width=width, height=height, period_ns=period_ns, **bag_kwargs)
