"""The tracker node: every camera's ``silhouette`` -> pose, cloth and shape priors.

Subscribes ``camK/silhouette`` (sensor_msgs/Image mono8, nonzero = person) and ``camK/camera_info``
for every camera of rig.yaml, groups the silhouettes by exact stamp, waits for a missing camera
at most ``camera_timeout`` seconds and tracks each frame with the cameras present
(:class:`clothmocap_tracker.tracker.Tracker`).  Per frame it publishes, all with the frame's
stamp: ``joint_states`` (contract names, rad), ``root_pose`` (M_root, world), ``cloth_mesh``
(clothmocap_msgs/ClothMesh), ``cloth_marker`` (visualization_msgs/Marker TRIANGLE_LIST), each
camera's ``camK/shape_prior`` predicted for the next frame, and last ``tracking_status`` (it
means "frame done").  Every frame gets a finite pose; doubt or failure is flagged in the status.

With ``init_from_images`` (default) it also listens to ``camK/image_raw`` until the track has
started: the standing-start pose is found from the images (region-based), since the first
silhouettes, extracted before any shape prior exists, are too poor to initialize from.
With ``refine_rounds`` > 0 (default 2) it keeps listening: each frame is refined by the paper's
Fig. 5 loop (:mod:`.inframe`): the images are segmented again with the model at the current
estimate as shape prior and registered again.  The recorded ``camK/silhouette`` stays the
segmentation nodes' first-round output.

A tracker restarted mid-sequence (``clothmocap run`` restarts a crashed one) gets the last
recorded pose as ``initial_root_pose`` / ``initial_joint_angles`` and its frame as
``resume_frame``: it continues from that pose, not from a standing start, and its first status
says so (outcome REINITIALIZED).
"""

import time

from clothmocap_msgs.msg import ClothMesh, TrackingStatus
from geometry_msgs.msg import PoseStamped
import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rcl_interfaces.msg import SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, qos_profile_sensor_data, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import CameraInfo, Image, JointState
from visualization_msgs.msg import Marker

from clothmocap_core import kinematics as kin
from clothmocap_core.errors import ContractError
from clothmocap_core.process import exit_without_teardown
from clothmocap_core.rig import load_rig
from clothmocap_core.sequence import image_to_array
from clothmocap_core.subject import load_subject

from . import cdr
from .inframe import InFrameLoop
from .tracker import Tracker, TrackerParams

GARMENT_CODES = {'none': ClothMesh.GARMENT_NONE, 'skirt': ClothMesh.GARMENT_SKIRT,
                 'shorts': ClothMesh.GARMENT_SHORTS}


def stamp_to_ns(stamp):
    """Return a builtin_interfaces/Time as integer nanoseconds."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def image_to_mask(msg, width, height):
    """Convert a silhouette sensor_msgs/Image to a (height, width) uint8 mask.

    Raises
    ------
    ValueError
        One line naming what is wrong (encoding, size, data length).
    """
    if msg.encoding not in ('mono8', '8UC1'):
        raise ValueError(f'encoding {msg.encoding!r}, expected mono8')
    if msg.width != width or msg.height != height:
        raise ValueError(f'size {msg.width}x{msg.height}, expected {width}x{height} (rig.yaml)')
    step = msg.step or msg.width
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8) if not isinstance(
        msg.data, (bytes, bytearray)) else np.frombuffer(msg.data, dtype=np.uint8)
    if step < msg.width or len(data) < step * msg.height:
        raise ValueError(f'data length {len(data)} < step {step} x height {msg.height}')
    return data[:step * msg.height].reshape(msg.height, step)[:, :msg.width]


def mask_to_image(mask, header, frame_id):
    """Return a mono8 sensor_msgs/Image of a (h, w) uint8 mask."""
    msg = Image()
    msg.header.stamp = header.stamp
    msg.header.frame_id = frame_id
    msg.height, msg.width = int(mask.shape[0]), int(mask.shape[1])
    msg.encoding = 'mono8'
    msg.is_bigendian = 0
    msg.step = msg.width
    msg.data = np.ascontiguousarray(mask, dtype=np.uint8).tobytes()
    return msg


def joint_state_msg(theta, header):
    """Return sensor_msgs/JointState with the contract's joint names (rad)."""
    msg = JointState()
    msg.header = header
    msg.name = list(kin.JOINT_NAMES)
    msg.position = [float(v) for v in theta]
    return msg


def pose_msg(M, header):
    """Return geometry_msgs/PoseStamped of the root pose M_root (model -> world)."""
    msg = PoseStamped()
    msg.header = header
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = (float(v) for v in M[:3, 3])
    q = kin.quaternion_from_matrix(M[:3, :3])
    o = msg.pose.orientation
    o.x, o.y, o.z, o.w = (float(v) for v in q)
    return msg


def cloth_cdr(result, garment_type, stamp_ns, frame_id):
    """Return serialized (ClothMesh, Marker) of a tracking result's garment (empty if none).

    Written from the arrays by :mod:`.cdr` (a Python object per point would cost about 18 ms
    per frame for the skirt); the Marker is a TRIANGLE_LIST, or DELETE without a garment.
    """
    code = GARMENT_CODES.get(garment_type, ClothMesh.GARMENT_NONE)
    wind = result.wind
    direction, force = (0.0, 0.0, 0.0), 0.0
    if wind is not None and float(wind.force) > 0:
        direction, force = np.asarray(wind.direction, dtype=np.float64), float(wind.force)
    cloth = result.cloth
    if cloth is None or len(cloth.vertices) == 0:
        V, F, fixed = np.zeros((0, 3)), np.zeros((0, 3), np.int64), np.zeros(0, bool)
    else:
        V = np.asarray(cloth.vertices, dtype=np.float64)
        F = np.asarray(cloth.faces, dtype=np.int64)
        fixed = np.asarray(cloth.fixed, dtype=bool)
    mesh = cdr.cloth_mesh_cdr(stamp_ns, frame_id, code, V, F, fixed, direction, force)
    marker = cdr.triangle_marker_cdr(stamp_ns, frame_id, V, F)
    return mesh, marker


class TrackerNode(Node):
    """ROS wrapper of :class:`Tracker` (see the module docstring)."""

    #: The priors' and robust weights' TrackerParams fields, declared as parameters of the
    #: same name (defaults from TrackerParams, range 0..upper): name -> (upper, description).
    TRACKER_WEIGHTS = {
        'tilt_weight': (1.0, 'Prior on the change of pelvis tilt between frames (0: off); for '
                        'rigs where the torso is poorly visible, e.g. 3e-3'),
        'predicted_tilt_weight': (1.0, 'Prior pulling the pelvis axis toward the predicted '
                                  'one (0: off); holds the pelvis-tilt / hip-flexion trade-off '
                                  'the silhouettes leave open'),
        'hip_rotation_neutral': (1.0, 'Prior pulling hip rotation toward 0 (0: off); it '
                                 'resolves the trade-off of both hip rotations against the '
                                 'pelvis heading'),
        'knee_extension_weight': (1.0, 'One-sided prior pulling a hyperextended knee (flexion '
                                  '< 0) toward 0 (0: off); a straight standing knee barely '
                                  'shows in the silhouettes'),
        'ankle_neutral': (1.0, 'Prior pulling an ankle toward 0, gated by how much of the foot '
                          'the silhouettes lack (0: off); holds shoes the colour of the floor'),
        'still_weight': (100.0, 'Prior holding the last frame\'s pose while the images near '
                         'the person do not change, relative to the silhouettes\' own '
                         'evidence (0: off); holds a standing start the silhouettes alone let '
                         'drift'),
        'foot_sigma_px': (100.0, 'Robust weight scale of the feet correspondences, px (0: '
                          'off); lowers the pull of contact shadows and floor-coloured shoes'),
    }

    def __init__(self, **kwargs):
        super().__init__('tracker', **kwargs)
        d = ParameterDescriptor
        self.declare_parameter('rig_file', '', d(description='Path of rig.yaml (intrinsics '
                                                 'and extrinsics of every camera)'))
        self.declare_parameter('subject_file', '', d(description='Path of subject.yaml'))
        self.declare_parameter('camera_timeout', 0.5, d(
            description='Seconds to wait for a missing camera of a frame before tracking it '
            'with the cameras present',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=60.0)]))
        defaults = TrackerParams()
        self.declare_parameter('scale', defaults.scale, d(
            description='Working resolution of registration relative to the images',
            floating_point_range=[FloatingPointRange(from_value=0.1, to_value=1.0)]))
        self.declare_parameter('iterations', defaults.iterations, d(
            description='Registration iterations per pass',
            integer_range=[IntegerRange(from_value=1, to_value=200, step=1)]))
        self.declare_parameter('use_cloth', True, d(
            description='Model the garment (false: fit the body alone)'))
        self.declare_parameter('wind_samples', defaults.wind_samples, d(
            description='Wind directions sampled per pass (0: no wind search)',
            integer_range=[IntegerRange(from_value=0, to_value=64, step=1)]))
        for name, (hi, text) in self.TRACKER_WEIGHTS.items():
            self.declare_parameter(name, getattr(defaults, name), d(
                description=text,
                floating_point_range=[FloatingPointRange(from_value=0.0, to_value=hi)]))
        self.declare_parameter('publish_priors', True, d(
            description='Publish camK/shape_prior for the next frame'))
        self.declare_parameter('initial_root_pose', [0.0], d(
            description='Override the automatic initialization: x y z qx qy qz qw of M_root '
            '(a single value: automatic)'))
        self.declare_parameter('initial_joint_angles', [0.0], d(
            description='With initial_root_pose: the 10 joint angles, rad (a single value: '
            'zeros)'))
        self.declare_parameter('resume_frame', -1, d(
            description='With initial_root_pose: the input frame index that pose was recorded '
            'at (a restart mid-sequence); the first frame tracked from it is reported '
            'REINITIALIZED from the last recorded pose (-1: a fresh start)',
            integer_range=[IntegerRange(from_value=-1, to_value=2**31 - 1, step=1)]))
        self.declare_parameter('refine_rounds', 2, d(
            description='Fig. 5 rounds per frame: re-segment camK/image_raw with the model at the '
            'current estimate and register again (0: one pass on the received silhouettes)',
            integer_range=[IntegerRange(from_value=0, to_value=10, step=1)]))
        self.declare_parameter('refine_prior_lambda', 0.2, d(
            description='Shape prior weight of the refinement segmentations',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=10.0)]))
        self.declare_parameter('refine_trial_passes', InFrameLoop.TRIAL_PASSES, d(
            description='Registration -> draping passes of the trial registration of each '
            'refinement round (it only places the next segmentation prior; 0: as many as the '
            'frame\'s own registration)',
            integer_range=[IntegerRange(from_value=0, to_value=10, step=1)]))
        self.declare_parameter('refine_steady_deg', 0.0, d(
            description='Stop the refinement rounds of a frame once a round moves no joint '
            'and no root axis by more than this (deg) and the root by at most '
            'refine_steady_mm (Fig. 5 "until steady"; 0: always every round)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=45.0)]))
        self.declare_parameter('refine_steady_mm', 10.0, d(
            description='Root translation threshold of refine_steady_deg (mm)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1000.0)]))
        self.declare_parameter('refine_trial_wind', InFrameLoop.TRIAL_WIND, d(
            description='Whether the trial registrations of the refinement rounds search the '
            'wind too (false: they keep the previous frame\'s wind; the frame\'s own '
            'registration always searches it)'))
        self.declare_parameter('refine_leg_search', InFrameLoop.LEG_SEARCH, d(
            description='Within the first refinement round, when much of the images\' '
            'foreground lies outside the model, register again from each leg lifted and '
            'lowered (hip and knee flexion) and keep the pose the images\' colour evidence '
            'prefers (a leg faster than the shape prior)'))
        self.declare_parameter('refine_skip_fraction', InFrameLoop.SKIP_FRACTION, d(
            description='A later refinement round does not segment a camera again whose '
            'shape prior differs from the one it was last segmented with in this frame by '
            'fewer pixels than this fraction of the prior\'s area (its silhouette is kept; '
            '0, the default: every round segments every camera)',
            floating_point_range=[FloatingPointRange(from_value=0.0, to_value=1.0)]))
        self.declare_parameter('refine_workers', 2, d(
            description='Threads segmenting the cameras of a refinement round side by side '
            '(1: one after the other); the estimates do not depend on it',
            integer_range=[IntegerRange(from_value=1, to_value=16, step=1)]))
        self.declare_parameter('refine_processes', InFrameLoop.PROCESSES, d(
            description='Worker processes holding the refinement rounds\' segmenters, so that '
            'a round\'s cameras are segmented side by side without sharing this process\'s '
            'GIL (0: on the refine_workers threads here); the estimates do not depend on it',
            integer_range=[IntegerRange(from_value=0, to_value=16, step=1)]))
        self.declare_parameter('init_from_images', defaults.init_from_images, d(
            description='Start the track from the camera images (camK/image_raw, region-based) '
            'instead of the first silhouettes'))
        for kind, (lo, hi) in kin.DEFAULT_LIMITS_DEG.items():
            self.declare_parameter(f'limits.{kind}', [lo, hi], d(
                description=f'Joint limits of {kind}, degrees [lower, upper]'))
        self.add_on_set_parameters_callback(self._on_set_parameters)

        rig_file = self.get_parameter('rig_file').value
        subject_file = self.get_parameter('subject_file').value
        if not rig_file:
            raise ContractError('tracker', 'rig_file', 'parameter not set')
        if not subject_file:
            raise ContractError('tracker', 'subject_file', 'parameter not set')
        self.rig = load_rig(rig_file)
        self.subject = load_subject(subject_file)
        limits = {kind: tuple(self.get_parameter(f'limits.{kind}').value)
                  for kind in kin.DEFAULT_LIMITS_DEG}
        params = TrackerParams(scale=self.get_parameter('scale').value,
                               iterations=self.get_parameter('iterations').value,
                               use_cloth=self.get_parameter('use_cloth').value,
                               wind_samples=self.get_parameter('wind_samples').value,
                               **{name: self.get_parameter(name).value
                                  for name in self.TRACKER_WEIGHTS},
                               init_from_images=self.get_parameter('init_from_images').value,
                               limits_deg=limits)
        self.tracker = Tracker(self.rig, self.subject, params)
        self.loop = InFrameLoop(self.tracker, self.get_parameter('refine_rounds').value,
                                self.get_parameter('refine_prior_lambda').value,
                                workers=self.get_parameter('refine_workers').value,
                                trial_passes=self.get_parameter('refine_trial_passes').value,
                                steady_deg=self.get_parameter('refine_steady_deg').value,
                                steady_mm=self.get_parameter('refine_steady_mm').value,
                                trial_wind=self.get_parameter('refine_trial_wind').value,
                                leg_search=self.get_parameter('refine_leg_search').value,
                                skip_fraction=self.get_parameter('refine_skip_fraction').value,
                                processes=self.get_parameter('refine_processes').value)
        self._process_error = None
        self._log_process_error()
        initial = self._initial_pose()
        #: Input frame of the pose resumed from (a restart), until the first frame is tracked.
        self.resume_frame = None
        if initial is not None:
            self.tracker.reset(initial)
            resume = int(self.get_parameter('resume_frame').value)
            if resume >= 0:
                self.resume_frame = resume
                self.tracker.frame_index = resume + 1    # frame indices continue
        self.timeout = float(self.get_parameter('camera_timeout').value)
        self.publish_priors = bool(self.get_parameter('publish_priors').value)

        qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        # Outputs are transient local (as the silhouettes): a recorder whose subscription a
        # publisher matched only after the first frames still receives them.
        out_qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        qo = QoSOverridingOptions.with_default_policies
        self.pub_joints = self.create_publisher(JointState, 'joint_states', out_qos,
                                                qos_overriding_options=qo())
        self.pub_root = self.create_publisher(PoseStamped, 'root_pose', out_qos,
                                              qos_overriding_options=qo())
        self.pub_mesh = self.create_publisher(ClothMesh, 'cloth_mesh', out_qos,
                                              qos_overriding_options=qo())
        self.pub_marker = self.create_publisher(Marker, 'cloth_marker', out_qos,
                                                qos_overriding_options=qo())
        self.pub_status = self.create_publisher(TrackingStatus, 'tracking_status', out_qos,
                                                qos_overriding_options=qo())
        self.pub_prior = {}
        self.pending = {}          # stamp_ns -> {'t': first arrival, 'masks': {}, 'errors': []}
        self.last_done = None
        self.info_checked = set()
        self.init_images = {}      # stamp_ns -> {camera: Image}, while images are needed
        for cam in self.rig.cameras:
            if self._wants_images(initialized=False):
                # Raw: nothing is deserialized once the track has started.
                self.create_subscription(
                    Image, f'{cam.name}/image_raw',
                    lambda raw, name=cam.name: self._on_image(name, raw),
                    qos_profile_sensor_data, raw=True)
            self.pub_prior[cam.name] = self.create_publisher(
                Image, f'{cam.name}/shape_prior', qos, qos_overriding_options=qo())
            self.create_subscription(
                Image, f'{cam.name}/silhouette',
                lambda msg, name=cam.name: self._on_silhouette(name, msg), qos,
                qos_overriding_options=qo())
            self.create_subscription(
                CameraInfo, f'{cam.name}/camera_info',
                lambda msg, name=cam.name: self._on_info(name, msg), qos,
                qos_overriding_options=qo())
        self.timer = self.create_timer(max(min(self.timeout / 4.0, 0.05), 0.005), self._on_timer)
        #: Frames published (for tests and diagnostics).
        self.frames = 0
        self.get_logger().info(
            f'tracking {self.subject.garment.type} subject with {len(self.rig.cameras)} cameras '
            f'({", ".join(self.rig.names)})')

    # ------------------------------------------------------------- parameters
    def _initial_pose(self):
        pose = list(self.get_parameter('initial_root_pose').value)
        if len(pose) <= 1:
            return None
        if len(pose) != 7:
            raise ContractError('tracker', 'initial_root_pose', f'expected 7 values (x y z qx '
                                f'qy qz qw), got {len(pose)}')
        angles = list(self.get_parameter('initial_joint_angles').value)
        if len(angles) <= 1:
            angles = [0.0] * kin.N_JOINTS
        if len(angles) != kin.N_JOINTS:
            raise ContractError('tracker', 'initial_joint_angles',
                                f'expected {kin.N_JOINTS} values, got {len(angles)}')
        M = kin.pose_from_rt(kin.matrix_from_quaternion(pose[3:]), pose[:3])
        return M, np.array(angles, dtype=np.float64)

    def _on_set_parameters(self, params):
        for p in params:
            if p.name == 'camera_timeout':
                if not 0.0 <= float(p.value) <= 60.0:
                    return SetParametersResult(successful=False, reason='camera_timeout '
                                               'outside 0..60 s')
                self.timeout = float(p.value)
            elif p.name.startswith('limits.'):
                v = list(p.value)
                if len(v) != 2 or not v[0] < v[1]:
                    return SetParametersResult(successful=False,
                                               reason=f'{p.name}: expected [lower, upper]')
        return SetParametersResult(successful=True)

    def _log_process_error(self):
        """Log once why the refinement segmenters are not (or no longer) in processes."""
        err = self.loop.process_error
        if err is not None and err != self._process_error:
            self.get_logger().warning(f'refine_processes: {err}')
        self._process_error = err

    def destroy_node(self):
        loop = getattr(self, 'loop', None)
        if loop is not None:
            loop.close()        # the refinement segmenter processes
        return super().destroy_node()

    # --------------------------------------------------------------- inputs
    def _on_info(self, name, msg):
        if name in self.info_checked:
            return
        self.info_checked.add(name)
        cam = self.rig.camera(name)
        K = np.asarray(msg.k, dtype=np.float64).reshape(3, 3)
        if (msg.width, msg.height) != (cam.width, cam.height) or not np.allclose(
                K, cam.K, rtol=1e-6, atol=1e-6):
            self.get_logger().warning(
                f'{name}/camera_info: differs from rig.yaml ({msg.width}x{msg.height}); using '
                'rig.yaml')

    def _wants_images(self, initialized=None):
        """Return whether camera images are needed (to start the track, or to refine)."""
        if initialized is None:
            initialized = self.tracker.initialized
        if self.loop.rounds > 0:
            return True
        return self.tracker.params.init_from_images and not initialized

    def _on_image(self, name, raw):
        if not self._wants_images():
            self.init_images.clear()
            return
        try:
            msg = deserialize_message(raw, Image)
        except Exception as e:  # a corrupt message: skip it
            self.get_logger().warning(f'{name}/image_raw: cannot deserialize ({e})')
            return
        stamp = stamp_to_ns(msg.header.stamp)
        self.init_images.setdefault(stamp, {})[name] = msg
        for old in sorted(self.init_images)[:-4]:     # keep the newest few frames
            del self.init_images[old]

    def _frame_images(self, stamp):
        """Return this frame's camera images (to start the track or refine it), or None."""
        if not self._wants_images():
            return None
        images = {}
        for name, msg in self.init_images.pop(stamp, {}).items():
            cam = self.rig.camera(name)
            try:
                img = image_to_array(msg, where=f'{name}/image_raw')
            except ContractError as e:
                self.get_logger().warning(str(e))
                continue
            if img.shape[:2] == (cam.height, cam.width):
                images[name] = img
        return images or None

    def _on_silhouette(self, name, msg):
        stamp = stamp_to_ns(msg.header.stamp)
        if self.last_done is not None and stamp <= self.last_done:
            self.get_logger().warning(f'{name}/silhouette: stamp {stamp} ns is not newer than '
                                      'the last tracked frame; ignored')
            return
        cam = self.rig.camera(name)
        entry = self.pending.setdefault(stamp, {'t': time.monotonic(), 'masks': {},
                                                'errors': [], 'header': msg.header})
        try:
            entry['masks'][name] = image_to_mask(msg, cam.width, cam.height)
        except ValueError as e:
            entry['masks'][name] = None
            entry['errors'].append(f'{name}/silhouette: {e}')
            self.get_logger().warning(f'{name}/silhouette: {e}')
        if len(entry['masks']) == len(self.rig.cameras):
            # Complete: track it, and every older pending frame first (with what they have).
            for s in sorted(k for k in self.pending if k <= stamp):
                self._process(s)

    def _on_timer(self):
        now = time.monotonic()
        for s in sorted(self.pending):
            if now - self.pending[s]['t'] >= self.timeout:
                self._process(s)
            else:
                break

    # -------------------------------------------------------------- outputs
    def _process(self, stamp):
        entry = self.pending.pop(stamp)
        t0 = time.perf_counter()
        masks = {c.name: entry['masks'].get(c.name) for c in self.rig.cameras}
        was_tracking = self.tracker.initialized
        result = self.loop.track(masks, stamp, images=self._frame_images(stamp))
        self._log_process_error()
        if self.resume_frame is not None and not was_tracking and self.tracker.initialized:
            result.outcome = TrackingStatus.OUTCOME_REINITIALIZED
            result.reason = '; '.join(
                [f're-initialized from the last recorded pose (frame {self.resume_frame})']
                + [r for r in result.reason.split('; ')
                   if r and r != 'initialized from the given pose'])
            self.resume_frame = None
        header = entry['header']
        header.frame_id = self.rig.frame_id
        self.pub_joints.publish(joint_state_msg(result.theta, header))
        self.pub_root.publish(pose_msg(result.M_root, header))
        mesh, marker = cloth_cdr(result, self.subject.garment.type, stamp, header.frame_id)
        self.pub_mesh.publish(mesh)
        self.pub_marker.publish(marker)
        if self.publish_priors:
            for name, prior in self.tracker.predict_priors().items():
                self.pub_prior[name].publish(mask_to_image(
                    prior, header, self.rig.camera(name).frame_id))
        status = TrackingStatus()
        status.header = header
        status.frame_index = int(result.frame_index)
        status.iterations = int(result.iterations)
        status.cameras = list(result.cameras)
        status.contour_residual_px = [float(r) for r in result.residual_px]
        status.converged = bool(result.converged)
        status.processing_time_ms = float((time.perf_counter() - t0) * 1000.0)
        status.outcome = int(result.outcome)
        missing = [c.name for c in self.rig.cameras if entry['masks'].get(c.name) is None
                   and not any(e.startswith(c.name + '/') for e in entry['errors'])]
        reason = result.reason
        extra = entry['errors'] + ([f'missing cameras: {", ".join(missing)}'] if missing else [])
        if extra:
            reason = '; '.join([r for r in [reason] if r] + extra)
            if status.outcome == TrackingStatus.OUTCOME_OK:
                status.outcome = TrackingStatus.OUTCOME_DOUBTFUL
        status.reason = reason if status.outcome != TrackingStatus.OUTCOME_OK else ''
        status.defects = int(self.tracker.defects)
        self.pub_status.publish(status)
        self.last_done = stamp
        self.frames += 1


def main(args=None):
    """Run the tracker node."""
    rclpy.init(args=args)
    node = None
    try:
        node = TrackerNode()
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ContractError as e:
        print(f'tracker: {e}')
        raise SystemExit(2)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


if __name__ == '__main__':
    main()
    exit_without_teardown()   # (``clothmocap run`` starts it so)
