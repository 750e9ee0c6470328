"""Motions for the studio: procedural joint trajectories after the contract's standing start.

A motion is ``theta (T, 10)`` joint angles in radians (contract order, ankles included) and
``M_root (T, 4, 4)`` root poses.  Every motion begins with a standing start (all joints zero,
upright) of ``standing_frames`` frames at a seeded position and heading, then blends into the
movement over ``ramp`` seconds.  The root height follows from floor contact: each frame the root
is lifted or lowered so that the lowest point of the soles touches the floor (z = 0).

Procedural motions (angles in degrees, the contract's signs):

- ``walking``: gait cycle along a circle around the volume centre; hip flexion -24 .. 25,
  knee 0 .. 68 (stance peak ~15, swing peak ~68), ankle -15 .. 10, small abduction/rotation,
  pelvis yaw/roll oscillation.
- ``leg_crossing``: alternately one leg swings across the other (adduction 20, internal rotation
  20, hip flexion 25) while the pelvis turns +-40 deg.
- ``knee_bending``: repeated squats with the feet flat on the floor: knee to ~107, ankle
  dorsiflexion 0.27 * knee, pelvis pitch forward 0.20 * knee, hip flexion = knee - ankle + pitch
  (~100 at the bottom).
- ``knee_pulling``: marching slowly along a circle with the knees pulled up: hip flexion to ~85,
  knee to ~100.
- ``mot``: an OpenSim ``.mot`` inverse-kinematics file (see :func:`read_mot`).
"""

import math
import os

import numpy as np

from clothmocap_core import kinematics as kin
from clothmocap_core.errors import ContractError

MOTION_TYPES = ('walking', 'leg_crossing', 'knee_bending', 'knee_pulling', 'mot', 'standing')
J = {n: i for i, n in enumerate(kin.JOINT_NAMES)}


def _rot_z(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])


def _rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1.0, 0], [-s, 0, c]])


def _rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])


def _bump(phase, centre, width):
    """Return a periodic Gaussian bump of the cycle phase (0..1)."""
    d = (phase - centre + 0.5) % 1.0 - 0.5
    return np.exp(-0.5 * (d / width) ** 2)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def gait_angles(phase):
    """Return (hip_flexion, hip_abduction, hip_rotation, knee, ankle) in degrees of a gait cycle.

    Parameters
    ----------
    phase : (n,) float
        Cycle phase, 0 = heel strike of this leg.

    Returns
    -------
    tuple of five (n,) float64
    """
    p = 2 * np.pi * phase
    hip = 0.5 + 23.5 * np.cos(p) + 2.0 * np.cos(2 * p - 0.6)
    knee = 4.0 + 14.0 * _bump(phase, 0.14, 0.06) + 64.0 * _bump(phase, 0.72, 0.10)
    ankle = 4.0 + 6.0 * _bump(phase, 0.40, 0.12) - 22.0 * _bump(phase, 0.62, 0.06) \
        - 4.0 * _bump(phase, 0.05, 0.04)
    abd = -3.0 * np.cos(p) + 2.0 * _bump(phase, 0.7, 0.1)
    rot = 4.0 * np.sin(p)
    return hip, abd, rot, knee, ankle


class MotionSpec:
    """A parsed manifest ``motion`` mapping."""

    def __init__(self, d, where='manifest'):
        if isinstance(d, str):
            d = {'type': d}
        if not isinstance(d, dict):
            raise ContractError(where, 'motion', 'expected a motion type or a mapping')
        self.type = d.get('type')
        if self.type not in MOTION_TYPES:
            raise ContractError(where, 'motion.type', f'unknown motion {self.type!r} '
                                f'(expected one of {", ".join(MOTION_TYPES)})')
        self.standing_frames = int(d.get('standing_frames', 15))
        if self.standing_frames < 10:
            raise ContractError(where, 'motion.standing_frames', 'the contract requires >= 10')
        self.ramp = float(d.get('ramp', 0.6))
        self.speed = float(d.get('speed', 1.0))        # cycle-rate factor
        self.amplitude = float(d.get('amplitude', 1.0))  # angle factor
        self.path_radius = float(d.get('path_radius', 1.0))
        self.file = d.get('file')
        self.where = where
        if self.type == 'mot' and not self.file:
            raise ContractError(where, 'motion.file', 'a mot motion needs a file')


def generate_motion(spec, frames, fps, subject, seed=0, start=None):
    """Generate the joint angles and root poses of a sequence.

    Parameters
    ----------
    spec : MotionSpec or dict or str
    frames : int
    fps : float
    subject : clothmocap_core.subject.Subject
        Used for floor contact and the foot lock of the squat.
    seed : int
    start : tuple (x, y, heading_rad[, turn]), optional
        Standing-start position and heading; default seeded inside a 0.5 m disk around the
        origin.  ``turn`` (+1 left, -1 right) is the turning sense of the circular paths.

    Returns
    -------
    theta : (frames, 10) float64
        Radians.
    M_root : (frames, 4, 4) float64
    """
    if not isinstance(spec, MotionSpec):
        spec = MotionSpec(spec)
    rng = np.random.default_rng(seed + 104729)
    if start is None:
        r = 0.5 * math.sqrt(rng.uniform())
        a = rng.uniform(0, 2 * math.pi)
        start = (r * math.cos(a), r * math.sin(a), rng.uniform(-math.pi, math.pi))
    if spec.type == 'mot':
        return mot_motion(spec, frames, fps, subject, start)
    n0 = spec.standing_frames
    t = np.maximum(np.arange(frames) - n0 + 1, 0) / fps  # seconds since the motion began
    ramp = _smoothstep(t / max(spec.ramp, 1e-6))
    A = spec.amplitude
    th = np.zeros((frames, kin.N_JOINTS))
    yaw = np.zeros(frames)
    pitch = np.zeros(frames)
    roll = np.zeros(frames)
    xy = np.tile(np.array(start[:2], dtype=float), (frames, 1))
    heading0 = float(start[2])
    foot_lock = False
    if spec.type == 'walking':
        period = 1.1 / spec.speed
        # the cycle phase only advances once the motion began (ramped cadence)
        phase = np.cumsum(ramp) / fps / period
        for side, off in (('left', 0.0), ('right', 0.5)):
            hip, abd, rot, knee, ankle = gait_angles((phase + off) % 1.0)
            th[:, J[f'{side}_hip_flexion']] = hip * ramp * A
            th[:, J[f'{side}_hip_abduction']] = abd * ramp
            th[:, J[f'{side}_hip_rotation']] = rot * ramp
            th[:, J[f'{side}_knee_flexion']] = knee * ramp * A
            th[:, J[f'{side}_ankle_flexion']] = ankle * ramp
        step_len = 0.62 * spec.speed
        v = ramp * step_len * 2 / period * 0.55  # m/s (slow studio walk on a circle)
        xy, yaw = _circle_path(start, v, fps, spec.path_radius, rng)
        yaw = yaw + np.radians(5.0) * np.sin(2 * np.pi * phase) * ramp
        roll = np.radians(3.0) * np.sin(4 * np.pi * phase) * ramp
        pitch = np.radians(3.0) * ramp
    elif spec.type == 'leg_crossing':
        period = 2.6 / spec.speed
        phase = np.cumsum(ramp) / fps / period
        for side, off in (('left', 0.0), ('right', 0.5)):
            ph = (phase + off) % 1.0
            # the crossing leg lifts (0..0.2), crosses over (0.2..0.35), stays, returns (..0.5)
            cross = _smoothstep((ph - 0.05) / 0.2) * (1 - _smoothstep((ph - 0.32) / 0.18))
            lift = np.sin(np.pi * np.clip(ph / 0.25, 0, 1)) + np.sin(
                np.pi * np.clip((ph - 0.3) / 0.2, 0, 1))
            th[:, J[f'{side}_hip_flexion']] = (25 * cross + 12 * lift) * ramp * A
            th[:, J[f'{side}_hip_abduction']] = -20 * cross * ramp * A
            th[:, J[f'{side}_hip_rotation']] = 20 * cross * ramp * A
            th[:, J[f'{side}_knee_flexion']] = (6 * cross + 35 * lift + 2) * ramp * A
            th[:, J[f'{side}_ankle_flexion']] = (-8 * lift) * ramp
        turn_period = 4.2 / spec.speed
        yaw = np.radians(40.0) * np.sin(2 * np.pi * np.cumsum(ramp) / fps / turn_period)
        roll = np.radians(2.0) * np.sin(2 * np.pi * phase) * ramp
        foot_lock = True
    elif spec.type == 'knee_bending':
        period = 3.0 / spec.speed
        phase = np.cumsum(ramp) / fps / period
        depth = 0.5 - 0.5 * np.cos(2 * np.pi * phase)
        kmax = 107.0 * A + rng.uniform(-2, 2)
        k = kmax * depth ** 1.2 * ramp
        a = 0.27 * k
        p = 0.20 * k
        for side in ('left', 'right'):
            th[:, J[f'{side}_knee_flexion']] = k
            th[:, J[f'{side}_ankle_flexion']] = a
            th[:, J[f'{side}_hip_flexion']] = k - a + p
            th[:, J[f'{side}_hip_abduction']] = 6.0 * depth * ramp
            th[:, J[f'{side}_hip_rotation']] = -4.0 * depth * ramp
        pitch = np.radians(p)
        foot_lock = True
    elif spec.type == 'knee_pulling':
        period = 1.8 / spec.speed
        phase = np.cumsum(ramp) / fps / period
        for side, off in (('left', 0.0), ('right', 0.5)):
            ph = (phase + off) % 1.0
            up = np.sin(np.pi * np.clip(ph / 0.5, 0, 1)) ** 1.5
            th[:, J[f'{side}_hip_flexion']] = 85.0 * up * ramp * A
            th[:, J[f'{side}_knee_flexion']] = (100.0 * up + 3) * ramp * A
            th[:, J[f'{side}_ankle_flexion']] = -20.0 * up * ramp
            th[:, J[f'{side}_hip_abduction']] = 4.0 * up * ramp
        v = ramp * 0.25 * spec.speed
        xy, yaw = _circle_path(start, v, fps, spec.path_radius, rng)
        pitch = np.radians(-5.0) * ramp
        roll = np.radians(3.0) * np.sin(2 * np.pi * phase) * ramp
    if spec.type in ('leg_crossing', 'knee_bending', 'standing'):
        yaw = heading0 + yaw
    th = np.radians(th) if spec.type != 'standing' else th
    M = np.tile(np.eye(4), (frames, 1, 1))
    for i in range(frames):
        M[i, :3, :3] = _rot_z(yaw[i]) @ _rot_y(pitch[i]) @ _rot_x(roll[i])
    M[:, :2, 3] = xy
    _floor_contact(subject, th, M, foot_lock=foot_lock)
    return th, M


def _circle_path(start, v, fps, radius, rng):
    """Walk from the start along a circle (turning left or right), speed ``v (T,)`` m/s."""
    x0, y0, h0 = start[:3]
    turn = float(start[3]) if len(start) > 3 else (1.0 if rng.uniform() < 0.5 else -1.0)
    s = np.concatenate([[0.0], np.cumsum(v[1:]) / fps])
    heading = h0 + turn * s / radius
    x = x0 + np.concatenate([[0.0], np.cumsum(np.cos(heading[:-1]) * np.diff(s))])
    y = y0 + np.concatenate([[0.0], np.cumsum(np.sin(heading[:-1]) * np.diff(s))])
    return np.stack([x, y], axis=1), heading


def _sole_points(subject):
    seg = subject.segment
    feet = np.isin(seg, (kin.LEFT_FOOT, kin.RIGHT_FOOT, kin.LEFT_SHANK, kin.RIGHT_SHANK))
    idx = np.flatnonzero(feet)
    V = subject.vertices[idx]
    low = V[:, 2] < subject.floor_z + 0.12
    return idx[low]


def _floor_contact(subject, theta, M, foot_lock=False):
    """Shift each root pose vertically so the lowest sole point is on the floor (in place).

    With ``foot_lock`` the horizontal root position is also shifted so the midpoint of the two
    ankle centres stays where it was in the first frame (feet planted: squats, turning).
    """
    idx = _sole_points(subject)
    V = subject.vertices[idx]
    seg = subject.segment[idx]
    anchor = None
    for i in range(len(theta)):
        T = subject.transforms(M[i], theta[i])
        P = kin.transform_points(T, V, seg)
        M[i, 2, 3] -= P[:, 2].min()
        if foot_lock:
            ja = subject.joint_positions(M[i], theta[i])
            mid = 0.5 * (ja['left_ankle'][:2] + ja['right_ankle'][:2])
            if anchor is None:
                anchor = mid
            M[i, :2, 3] += anchor - mid


# ---------------------------------------------------------------------------------------------
# OpenSim .mot files

def read_mot(path):
    """Read an OpenSim ``.mot``/``.sto`` table.

    Returns
    -------
    columns : dict
        Column name -> (n,) float64 (``time`` included).
    in_degrees : bool
    """
    if not os.path.isfile(path):
        raise ContractError(path, '', 'file not found')
    with open(path) as f:
        lines = f.read().splitlines()
    in_degrees = True
    for i, line in enumerate(lines):
        if line.strip().lower().startswith('indegrees'):
            in_degrees = line.split('=')[1].strip().lower().startswith('y')
        if line.strip().lower() == 'endheader':
            header = lines[i + 1].split()
            data = np.array([[float(x) for x in ln.split()] for ln in lines[i + 2:] if ln.strip()])
            break
    else:
        raise ContractError(path, 'endheader', 'not an OpenSim motion file')
    return {h: data[:, k] for k, h in enumerate(header) if k < data.shape[1]}, in_degrees


def mot_motion(spec, frames, fps, subject, start):
    """Joint angles and root poses from an OpenSim .mot file (mapping of data/motions/SOURCES.md).

    The file is resampled to ``fps``; the standing start precedes it and blends into its first
    pose; the trajectory is moved so that it starts at ``start``.
    """
    cols, deg = read_mot(spec.file)
    need = ['time', 'pelvis_tx', 'pelvis_tz', 'pelvis_tilt', 'pelvis_list', 'pelvis_rotation']
    for side in 'lr':
        need += [f'hip_flexion_{side}', f'hip_adduction_{side}', f'hip_rotation_{side}',
                 f'knee_angle_{side}', f'ankle_angle_{side}']
    for c in need:
        if c not in cols:
            raise ContractError(spec.file, c, 'column missing')
    n0 = spec.standing_frames
    t_file = cols['time'] - cols['time'][0]
    n_mot = frames - n0
    t = np.arange(n_mot) / fps * spec.speed
    if t[-1] > t_file[-1] + 1e-9:
        raise ContractError(spec.file, 'time', f'covers {t_file[-1]:.2f} s, the sequence needs '
                            f'{t[-1]:.2f} s after the standing start')
    sc = math.pi / 180.0 if deg else 1.0
    g = {c: np.interp(t, t_file, cols[c]) for c in need}
    th = np.zeros((frames, kin.N_JOINTS))
    for side, s in (('left', 'l'), ('right', 'r')):
        knee = g[f'knee_angle_{s}']
        knee = -knee if np.median(knee) < 0 else knee
        th[n0:, J[f'{side}_hip_flexion']] = g[f'hip_flexion_{s}'] * sc
        th[n0:, J[f'{side}_hip_abduction']] = -g[f'hip_adduction_{s}'] * sc
        th[n0:, J[f'{side}_hip_rotation']] = g[f'hip_rotation_{s}'] * sc
        th[n0:, J[f'{side}_knee_flexion']] = knee * sc
        th[n0:, J[f'{side}_ankle_flexion']] = g[f'ankle_angle_{s}'] * sc
    # blend the standing start into the first pose
    nb = min(int(spec.ramp * fps), n_mot)
    w = _smoothstep(np.arange(nb) / max(nb, 1))
    th[n0:n0 + nb] *= w[:, None]
    # pelvis: OpenSim x forward, y up, z right -> ours x, y = -z, z = y
    tilt, lst, rot = (g['pelvis_tilt'] * sc, g['pelvis_list'] * sc, g['pelvis_rotation'] * sc)
    px, py = g['pelvis_tx'], -g['pelvis_tz']
    heading0 = start[2]
    R0 = _rot_z(heading0)
    M = np.tile(np.eye(4), (frames, 1, 1))
    for i in range(frames):
        k = max(i - n0, 0)
        R = _rot_y(-tilt[k]) @ _rot_x(lst[k]) @ _rot_z(rot[k])
        b = 1.0 if i - n0 >= nb else (w[i - n0] if i >= n0 else 0.0)
        if b < 1.0:  # blend the start orientation to upright
            R = _rot_z(rot[k] * b) @ _rot_y(-tilt[k] * b) @ _rot_x(lst[k] * b)
        d = np.array([px[k] - px[0], py[k] - py[0]])
        M[i, :3, :3] = R0 @ R
        M[i, :2, 3] = np.array(start[:2]) + R0[:2, :2] @ d
    _floor_contact(subject, th, M)
    return th, M
