"""Generate a sequence directory of the data contract from a manifest.

``<seq>/bag/`` (rosbag2, mcap by default), ``rig.yaml``, ``subject.yaml`` + ``subject.ply``,
and the studio's extras ``faults.yaml`` (faulted camera/frame pairs) and ``studio.yaml`` (the
resolved manifest).  Topics: ``/camK/image_raw``, ``/camK/camera_info``,
``/camK/ground_truth/mask``, ``/ground_truth/joint_states``, ``/ground_truth/root_pose``; every
message of one frame carries the same stamp and is logged at that stamp.
"""

import math
import os
import shutil
import time

import numpy as np
import yaml

from clothmocap_core import kinematics as kin
from clothmocap_core.errors import ContractError
from clothmocap_core.rig import read_yaml, save_rig
from clothmocap_core.subject import save_subject

from . import body as body_mod
from . import faults as faults_mod
from . import render
from .motions import MotionSpec, generate_motion
from .rigs import make_rig

ENCODINGS = ('rgb8', 'bgr8', 'mono8')
STAMP0 = 1_700_000_000 * 10 ** 9
MANIFEST_KEYS = ('name', 'description', 'motion', 'garment', 'frames', 'fps', 'seed', 'subject',
                 'rig', 'faults', 'cloth', 'render', 'storage', 'masks')


class Manifest:
    """A validated sequence manifest (``bags/*.yaml``)."""

    def __init__(self, doc, where='manifest'):
        self.where = where
        if not isinstance(doc, dict):
            raise ContractError(where, '', 'expected a YAML mapping')
        for k in doc:
            if k not in MANIFEST_KEYS:
                raise ContractError(where, k, f'unknown field (known: {", ".join(MANIFEST_KEYS)})')
        self.doc = doc
        self.name = str(doc.get('name', os.path.splitext(os.path.basename(where))[0]))
        self.motion = MotionSpec(doc.get('motion', 'walking'), where)
        if self.motion.file and not os.path.isabs(self.motion.file) and os.path.isfile(where):
            # A relative motion file is relative to the manifest (bags/real/*.yaml).
            self.motion.file = os.path.join(os.path.dirname(os.path.abspath(where)),
                                            self.motion.file)
        g = doc.get('garment', 'skirt')
        g = {'type': g} if isinstance(g, str) or g is None else g
        if not isinstance(g, dict) or g.get('type', 'none') not in ('skirt', 'shorts', 'none'):
            raise ContractError(where, 'garment.type', 'expected skirt, shorts or none')
        self.garment = g
        self.frames = self._int('frames', 200, 11, 100000)
        if self.frames <= self.motion.standing_frames:
            raise ContractError(where, 'frames', 'must exceed motion.standing_frames')
        fps = doc.get('fps', 25)
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 1 <= fps <= 240:
            raise ContractError(where, 'fps', f'expected 1 .. 240, got {fps!r}')
        self.fps = float(fps)
        self.seed = self._int('seed', 0, 0, 2 ** 31)
        self.subject = doc.get('subject') or {}
        self.rig = doc.get('rig') or {}
        self.cloth = doc.get('cloth') or {}
        if not isinstance(self.cloth, dict):
            raise ContractError(where, 'cloth', 'expected a mapping')
        self.render = doc.get('render') or {}
        if not isinstance(self.render, dict):
            raise ContractError(where, 'render', 'expected a mapping')
        self.storage = doc.get('storage', 'mcap')
        if self.storage not in ('mcap', 'sqlite3'):
            raise ContractError(where, 'storage', 'expected mcap or sqlite3')
        self.masks = bool(doc.get('masks', True))
        self.faults = doc.get('faults') or {}
        # structural checks that need the rig, before anything expensive runs
        cams = make_rig(self.rig, seed=self.seed, where=where).names
        faults_mod.plan(self.faults, cams, self.frames, self.motion.standing_frames, self.seed,
                        where=where)
        enc = self.render.get('encoding', 'rgb8')
        enc = [enc] * len(cams) if isinstance(enc, str) else enc
        if not isinstance(enc, list) or len(enc) != len(cams) or \
                any(e not in ENCODINGS for e in enc):
            raise ContractError(where, 'render.encoding', f'expected one of {ENCODINGS} or a '
                                f'list of {len(cams)}')
        if self.motion.type == 'mot':
            from .motions import read_mot
            read_mot(self.motion.file)

    def _int(self, key, default, lo, hi):
        v = self.doc.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise ContractError(self.where, key, f'expected an integer {lo} .. {hi}, got {v!r}')
        return v

    @classmethod
    def load(cls, path):
        """Read and validate a manifest file."""
        return cls(read_yaml(path), where=str(path))


def body_materials(subject):
    """Return the per-vertex material of the body.

    Top (shirt) above the waistband, shoes on the feet, legwear (skin or tights) elsewhere;
    under shorts the body surface takes the garment material, so that a body point poking
    through the simulated cloth looks like cloth, as it would on a real person.
    """
    seg, V = subject.segment, subject.vertices
    J = subject.joints
    g = subject.garment
    hip_z = 0.5 * (J['left_hip'][2] + J['right_hip'][2])
    waist = g.waist_height if g.type != 'none' else hip_z + 0.1
    m = np.full(len(V), render.LEGWEAR)
    m[(seg == kin.PELVIS) & (V[:, 2] > waist - 0.005)] = render.TOP
    if g.type == 'none':
        m[(seg == kin.PELVIS) & (V[:, 2] <= waist - 0.005)] = render.GARMENT
    elif g.type == 'shorts':
        under = (V[:, 2] <= waist - 0.005) & (V[:, 2] > waist - g.length + 0.03) & \
            np.isin(seg, (kin.PELVIS, kin.LEFT_THIGH, kin.RIGHT_THIGH))
        m[under] = render.GARMENT
    m[np.isin(seg, (kin.LEFT_FOOT, kin.RIGHT_FOOT))] = render.SHOE
    return m


class _BagOut:
    """The rosbag2 writer of a sequence (rosbags, Jazzy typestore)."""

    def __init__(self, path, storage, cameras, masks):
        from rosbags.rosbag2 import StoragePlugin, Writer
        from rosbags.typesys import Stores, get_typestore
        self.ts = get_typestore(Stores.ROS2_JAZZY)
        self.T = self.ts.types
        plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
        self.w = Writer(path, version=9, storage_plugin=plugin)
        self.w.open()
        self.conn = {}
        for c in cameras:
            self._add(f'/{c}/image_raw', 'sensor_msgs/msg/Image')
            self._add(f'/{c}/camera_info', 'sensor_msgs/msg/CameraInfo')
            if masks:
                self._add(f'/{c}/ground_truth/mask', 'sensor_msgs/msg/Image')
        self._add('/ground_truth/joint_states', 'sensor_msgs/msg/JointState')
        self._add('/ground_truth/root_pose', 'geometry_msgs/msg/PoseStamped')

    def _add(self, topic, msgtype):
        self.conn[topic] = (self.w.add_connection(topic, msgtype, typestore=self.ts), msgtype)

    def header(self, stamp, frame_id):
        T = self.T
        return T['std_msgs/msg/Header'](
            stamp=T['builtin_interfaces/msg/Time'](sec=stamp // 10 ** 9, nanosec=stamp % 10 ** 9),
            frame_id=frame_id)

    def write(self, topic, stamp, msg):
        conn, msgtype = self.conn[topic]
        self.w.write(conn, stamp, self.ts.serialize_cdr(msg, msgtype))

    def image(self, topic, stamp, frame_id, img, encoding):
        h, w = img.shape[:2]
        ch = 1 if img.ndim == 2 else img.shape[2]
        msg = self.T['sensor_msgs/msg/Image'](
            header=self.header(stamp, frame_id), height=h, width=w, encoding=encoding,
            is_bigendian=0, step=w * ch, data=np.ascontiguousarray(img).reshape(-1))
        self.write(topic, stamp, msg)

    def camera_info(self, topic, stamp, cam):
        K, D, R, P = cam.camera_info_arrays()
        T = self.T
        msg = T['sensor_msgs/msg/CameraInfo'](
            header=self.header(stamp, cam.frame_id), height=cam.height, width=cam.width,
            distortion_model='plumb_bob', d=np.array(D), k=np.array(K), r=np.array(R),
            p=np.array(P), binning_x=0, binning_y=0,
            roi=T['sensor_msgs/msg/RegionOfInterest'](x_offset=0, y_offset=0, height=0, width=0,
                                                      do_rectify=False))
        self.write(topic, stamp, msg)

    def joint_states(self, stamp, theta):
        msg = self.T['sensor_msgs/msg/JointState'](
            header=self.header(stamp, ''), name=list(kin.JOINT_NAMES),
            position=np.asarray(theta, dtype=np.float64), velocity=np.zeros(0),
            effort=np.zeros(0))
        self.write('/ground_truth/joint_states', stamp, msg)

    def root_pose(self, stamp, M):
        T = self.T
        q = kin.quaternion_from_matrix(M[:3, :3])
        msg = T['geometry_msgs/msg/PoseStamped'](
            header=self.header(stamp, 'world'),
            pose=T['geometry_msgs/msg/Pose'](
                position=T['geometry_msgs/msg/Point'](x=float(M[0, 3]), y=float(M[1, 3]),
                                                      z=float(M[2, 3])),
                orientation=T['geometry_msgs/msg/Quaternion'](x=float(q[0]), y=float(q[1]),
                                                              z=float(q[2]), w=float(q[3]))))
        self.write('/ground_truth/root_pose', stamp, msg)

    def close(self):
        self.w.close()


def encode(img, encoding):
    """Convert an RGB uint8 image to the wire encoding (rgb8, bgr8 or mono8)."""
    if encoding == 'rgb8':
        return img
    if encoding == 'bgr8':
        return np.ascontiguousarray(img[..., ::-1])
    gray = (0.299 * img[..., 0] + 0.587 * img[..., 1] + 0.114 * img[..., 2] + 0.5)
    return gray.astype(np.uint8)


def prepare_out_dir(out, overwrite=False):
    """Create ``out``; refuse an existing non-empty directory unless ``overwrite``."""
    if os.path.exists(out):
        if not os.path.isdir(out):
            raise ContractError(out, '', 'exists and is not a directory')
        if os.listdir(out):
            if not overwrite:
                raise ContractError(out, '', 'directory exists and is not empty '
                                    '(use --overwrite)')
            shutil.rmtree(out)
    os.makedirs(out, exist_ok=True)


class Studio:
    """Everything static of one sequence: subject, garment sim, rig, cameras, appearance."""

    def __init__(self, man):
        self.man = man
        where = man.where
        self.subject = body_mod.make_body(man.subject, where)
        gspec = man.garment
        self.subject.garment = body_mod.garment_for(
            self.subject, gspec.get('type', 'none'), length=gspec.get('length'),
            flare=gspec.get('flare'))
        self.rig = make_rig(man.rig, seed=man.seed, where=where)
        enc = man.render.get('encoding', 'rgb8')
        n = len(self.rig.cameras)
        enc = [enc] * n if isinstance(enc, str) else list(enc)
        if len(enc) != n or any(e not in ENCODINGS for e in enc):
            raise ContractError(where, 'render.encoding', f'expected one of {ENCODINGS} or a '
                                f'list of {n}')
        self.encodings = enc
        rng = np.random.default_rng(man.seed + 99)
        e_lo, e_hi = man.render.get('exposure', [0.75, 1.25])
        self.exposure = [float(rng.uniform(e_lo, e_hi)) for _ in range(n)]
        noise = float(man.render.get('noise', 2.5))
        self.scene = render.Scene(self.rig, seed=man.seed,
                                  centre=tuple(self.rig_centre()))
        self.views = [render.CameraView(c, self.scene, seed=man.seed * 17 + i,
                                        exposure=self.exposure[i], noise_sigma=noise)
                      for i, c in enumerate(self.rig.cameras)]
        self.sim = None
        cloth_tex = None
        if self.subject.garment.type != 'none':
            from .cloth import ClothParams, GarmentSim
            try:
                params = ClothParams.for_garment(self.subject.garment.type, man.cloth)
            except (KeyError, ValueError) as e:
                raise ContractError(where, 'cloth', f'bad parameter {e}') from None
            self.sim = GarmentSim(self.subject, params, seed=man.seed)
            cloth_tex = self.sim.uv
        nb = len(self.subject.vertices)
        vm = body_materials(self.subject)
        faces = self.subject.faces
        uv = np.zeros((nb, 2))
        if self.sim is not None:
            vm = np.concatenate([vm, np.full(self.sim.n, render.GARMENT)])
            faces = np.vstack([faces, self.sim.faces + nb])
            uv = np.vstack([uv, cloth_tex])
        self.look = render.PersonLook(faces, vm, uv, man.seed, self.subject.garment.type)

    def rig_centre(self):
        c = self.man.rig.get('centre', [0.0, 0.0]) if isinstance(self.man.rig, dict) else [0, 0]
        return np.array(c, dtype=float)


def generate(man, out, overwrite=False, progress=False):
    """Generate the sequence of manifest ``man`` into directory ``out``.

    Parameters
    ----------
    man : Manifest
    out : str
    overwrite : bool
        Replace an existing non-empty ``out`` (otherwise refused).
    progress : bool
        Print a line every 25 frames.

    Returns
    -------
    dict
        Summary: frames, cameras, seconds, faults.
    """
    t_start = time.time()
    studio = Studio(man)
    subj, rig = studio.subject, studio.rig
    fps = man.fps
    theta, M = generate_motion(man.motion, man.frames, fps, subj, seed=man.seed,
                               start=_start(man, studio))
    cams = rig.names
    period = int(round(1e9 / fps))
    stamp0 = STAMP0 + (man.seed % 1000) * 10 ** 9
    stamps = stamp0 + period * np.arange(man.frames, dtype=np.int64)
    plan = faults_mod.plan(man.faults, cams, man.frames, man.motion.standing_frames,
                           man.seed, where=man.where)
    prepare_out_dir(out, overwrite)
    save_rig(rig, os.path.join(out, 'rig.yaml'))
    save_subject(subj, out)
    bag = _BagOut(os.path.join(out, 'bag'), man.storage, cams, man.masks)
    X_cloth = None
    if studio.sim is not None:
        X_cloth = studio.sim.reset(M[0], theta[0])
    history = {c: [] for c in cams}
    timing = {'cloth': 0.0, 'render': 0.0, 'write': 0.0}
    max_stretch = 0.0
    try:
        for f in range(man.frames):
            stamp = int(stamps[f])
            t0 = time.time()
            if studio.sim is not None and f > 0:
                X_cloth = studio.sim.step(M[f], theta[f], 1.0 / fps, f / fps)
            if studio.sim is not None:
                max_stretch = max(max_stretch, studio.sim.stretch())
            Xb = subj.pose(M[f], theta[f])
            Nb = render.vertex_normals(Xb, subj.faces)
            if X_cloth is not None:
                Nc = render.vertex_normals(X_cloth, studio.sim.faces)
                X = np.vstack([Xb, X_cloth])
                N = np.vstack([Nb, Nc])
            else:
                X, N = Xb, Nb
            jp = subj.joint_positions(M[f], theta[f])
            feet = [_foot_xy(Xb, subj, s) for s in (kin.LEFT_FOOT, kin.RIGHT_FOOT)]
            t1 = time.time()
            timing['cloth'] += t1 - t0
            frames_out = []
            for k, view in enumerate(studio.views):
                img, mask = render.render_view(view, studio.look, X, N, feet, jp['pelvis'][:2])
                frames_out.append((img, mask))
            t2 = time.time()
            timing['render'] += t2 - t1
            for k, cam in enumerate(rig.cameras):
                img, mask = frames_out[k]
                img = faults_mod.apply(plan, cam.name, f, img, history[cam.name])
                history[cam.name] = (history[cam.name] + [frames_out[k][0]])[-3:]
                reps = 2 if faults_mod.duplicated(plan, cam.name, f) else 1
                if faults_mod.dropped(plan, cam.name, f):
                    reps = 0  # the camera delivered nothing (the ground-truth mask stays)
                for _ in range(reps):
                    bag.image(f'/{cam.name}/image_raw', stamp, cam.frame_id,
                              encode(img, studio.encodings[k]), studio.encodings[k])
                    bag.camera_info(f'/{cam.name}/camera_info', stamp, cam)
                if man.masks:
                    bag.image(f'/{cam.name}/ground_truth/mask', stamp, cam.frame_id, mask,
                              'mono8')
            bag.joint_states(stamp, theta[f])
            bag.root_pose(stamp, M[f])
            timing['write'] += time.time() - t2
            if progress and (f % 25 == 0 or f == man.frames - 1):
                print(f'  frame {f + 1}/{man.frames}', flush=True)
    finally:
        bag.close()
    fault_list = faults_mod.listing(plan, stamps)
    with open(os.path.join(out, 'faults.yaml'), 'w') as fh:
        fh.write('# camera/frame pairs whose images the studio faulted on purpose\n')
        yaml.safe_dump({'faults': fault_list}, fh, default_flow_style=None, sort_keys=False)
    summary = {
        'name': man.name, 'frames': man.frames, 'fps': fps, 'cameras': len(cams),
        'seconds': round(time.time() - t_start, 2),
        'timing_s': {k: round(v, 2) for k, v in timing.items()},
        'faults': len(fault_list),
        'garment_max_stretch': round(max_stretch, 4),
        'joint_range_deg': {n: [round(float(np.degrees(theta[:, j].min())), 1),
                                round(float(np.degrees(theta[:, j].max())), 1)]
                            for j, n in enumerate(kin.JOINT_NAMES)},
    }
    with open(os.path.join(out, 'studio.yaml'), 'w') as fh:
        fh.write('# how the studio generated this sequence (not part of the data contract)\n')
        yaml.safe_dump({'manifest': man.doc, 'summary': summary,
                        'garment': vars(subj.garment),
                        'exposure': studio.exposure, 'encodings': studio.encodings}, fh,
                       sort_keys=False)
    return summary


def _start(man, studio):
    m = man.motion
    rng = np.random.default_rng(man.seed + 5)
    c = studio.rig_centre()
    r = 0.4 * math.sqrt(rng.uniform())
    a = rng.uniform(0, 2 * math.pi)
    heading = rng.uniform(-math.pi, math.pi)
    if m.type in ('walking', 'knee_pulling'):
        # start on the walking circle around the volume centre, heading along it
        turn = 1.0 if rng.uniform() < 0.5 else -1.0
        r = m.path_radius
        return (c[0] + r * math.cos(a), c[1] + r * math.sin(a), a + turn * math.pi / 2, turn)
    return (c[0] + r * math.cos(a), c[1] + r * math.sin(a), heading)


def _foot_xy(X, subject, seg):
    P = X[subject.segment == seg]
    return P[:, :2].mean(axis=0) if len(P) else np.zeros(2)
