"""In-process synthetic test data: a tube-model lower body, a 4-camera rig and exact silhouettes.

Used by the tracker tests and for development before the studio's sequences exist.  The subject
follows the data contract (model frame x forward, y left, z up, metres, soles at z = 0, rest pose
standing with straight parallel legs) and is built from elliptic tubes, one closed tube per
segment, with explicit segment labels.
"""

import math

import numpy as np

from clothmocap_core import kinematics as kin
from clothmocap_core.raster import silhouette
from clothmocap_core.rig import Camera, look_at, Rig
from clothmocap_core.subject import Garment, Subject

#: Joint centres of the synthetic subject (model frame, metres).
JOINTS = {
    'pelvis': (0.0, 0.0, 0.95),
    'left_hip': (0.0, 0.09, 0.88),
    'left_knee': (0.0, 0.09, 0.49),
    'left_ankle': (0.0, 0.09, 0.08),
    'right_hip': (0.0, -0.09, 0.88),
    'right_knee': (0.0, -0.09, 0.49),
    'right_ankle': (0.0, -0.09, 0.08),
}


def tube(p0, p1, r0, r1, side, n_around=16, n_along=6):
    """Return a closed tapered elliptic tube from ``p0`` to ``p1``.

    Parameters
    ----------
    p0, p1 : (3,) float
        End centres.
    r0, r1 : (2,) float
        Semi-axes at the ends, along ``side`` and along ``axis x side``.
    side : (3,) float
        A direction perpendicular to the tube axis.

    Returns
    -------
    vertices : (n, 3) float64
    faces : (m, 3) int64
        Outward-facing triangles (caps included).
    """
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    axis = p1 - p0
    axis /= np.linalg.norm(axis)
    a = np.asarray(side, float) - axis * (np.asarray(side, float) @ axis)
    a /= np.linalg.norm(a)
    b = np.cross(axis, a)
    phi = np.linspace(0.0, 2.0 * np.pi, n_around, endpoint=False)
    rings = []
    for s in np.linspace(0.0, 1.0, n_along):
        c = p0 + s * (p1 - p0)
        ra = (1 - s) * r0[0] + s * r1[0]
        rb = (1 - s) * r0[1] + s * r1[1]
        rings.append(c + np.outer(np.cos(phi) * ra, a) + np.outer(np.sin(phi) * rb, b))
    V = np.concatenate(rings + [p0[None], p1[None]])
    F = []
    for i in range(n_along - 1):
        for k in range(n_around):
            a0 = i * n_around + k
            a1 = i * n_around + (k + 1) % n_around
            b0, b1 = a0 + n_around, a1 + n_around
            F += [(a0, a1, b1), (a0, b1, b0)]
    c0, c1 = len(V) - 2, len(V) - 1
    top = (n_along - 1) * n_around
    for k in range(n_around):
        F.append((c0, (k + 1) % n_around, k))
        F.append((c1, top + k, top + (k + 1) % n_around))
    F = np.array(F, dtype=np.int64)
    # Orient outward: flip every face whose normal points towards the axis.
    tri = V[F]
    nrm = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    ctr = tri.mean(axis=1)
    t = np.clip((ctr - p0) @ (p1 - p0) / ((p1 - p0) @ (p1 - p0)), 0.0, 1.0)
    out = ctr - (p0 + t[:, None] * (p1 - p0))
    cap = (F == c0).any(axis=1) | (F == c1).any(axis=1)
    out[cap] = np.where((F[cap] == c0).any(axis=1)[:, None], -(p1 - p0), p1 - p0)
    flip = np.einsum('ij,ij->i', nrm, out) < 0
    F[flip] = F[flip][:, ::-1]
    return V, F


def make_subject(garment='none', n_around=16):
    """Return the synthetic tube-model subject.

    Parameters
    ----------
    garment : str
        ``'none'``, ``'skirt'`` or ``'shorts'`` (measures of a knee-length skirt / short shorts).

    Returns
    -------
    clothmocap_core.subject.Subject
    """
    J = {k: np.array(v, float) for k, v in JOINTS.items()}
    parts = [  # (segment, p0, p1, r0, r1, side)
        (kin.PELVIS, (0.0, 0.0, 0.80), (0.0, 0.0, 1.05), (0.17, 0.11), (0.16, 0.10), (0, 1, 0)),
    ]
    for side, (thigh, shank, foot) in (('left', (1, 2, 3)), ('right', (4, 5, 6))):
        hip, knee, ankle = J[f'{side}_hip'], J[f'{side}_knee'], J[f'{side}_ankle']
        parts.append((thigh, hip + (0, 0, 0.03), knee, (0.075, 0.08), (0.05, 0.055), (0, 1, 0)))
        parts.append((shank, knee, ankle, (0.05, 0.055), (0.035, 0.035), (0, 1, 0)))
        parts.append((foot, ankle + (-0.06, 0, -0.035), ankle + (0.18, 0, -0.05),
                      (0.045, 0.04), (0.045, 0.025), (0, 1, 0)))
    Vs, Fs, Ss = [], [], []
    offset = 0
    for seg, p0, p1, r0, r1, sd in parts:
        V, F = tube(p0, p1, r0, r1, sd, n_around=n_around)
        Vs.append(V)
        Fs.append(F + offset)
        Ss.append(np.full(len(V), seg, dtype=np.int64))
        offset += len(V)
    V = np.concatenate(Vs)
    lift = V[:, 2].min()  # soles at z = 0
    V[:, 2] -= lift
    J = {k: v - (0.0, 0.0, lift) for k, v in J.items()}
    g = Garment(type=garment)
    if garment == 'skirt':
        g = Garment('skirt', waist_height=0.98, length=0.45, waist_circumference=0.80,
                    hem_circumference=1.40)
    elif garment == 'shorts':
        g = Garment('shorts', waist_height=0.98, length=0.30, waist_circumference=0.80,
                    hem_circumference=0.60)
    return Subject(vertices=V, faces=np.concatenate(Fs), segment=np.concatenate(Ss), joints=J,
                   garment=g)


def make_rig(n_cameras=4, width=640, height=480, radius=3.6, eye_height=1.3, focal=620.0,
             target=(0.0, 0.0, 0.55), distortion=(0.0, 0.0, 0.0, 0.0, 0.0), start_deg=45.0):
    """Return a ring of ``n_cameras`` cameras looking at ``target`` (world z up)."""
    cams = []
    K = np.array([[focal, 0.0, (width - 1) / 2.0], [0.0, focal, (height - 1) / 2.0],
                  [0.0, 0.0, 1.0]])
    for i in range(n_cameras):
        a = math.radians(start_deg + 360.0 * i / n_cameras)
        eye = np.array([radius * math.cos(a), radius * math.sin(a), eye_height])
        R, t = look_at(eye, target)
        cams.append(Camera(f'cam{i}', width, height, K.copy(), np.array(distortion, float), R, t))
    return Rig(cameras=cams)


def root_pose(x=0.0, y=0.0, heading=0.0, z=0.0, tilt=(0.0, 0.0)):
    """Return ``M_root`` placing the model at floor position ``(x, y)`` facing ``heading`` (rad).

    ``tilt`` are small rotations about the world x and y axes (roll, pitch), rad.
    """
    R = (kin.rodrigues((0, 0, 1), heading) @ kin.rodrigues((0, 1, 0), tilt[1])
         @ kin.rodrigues((1, 0, 0), tilt[0]))
    return kin.pose_from_rt(R, (x, y, z))


def render(rig, subject, M_root, theta, extra=None, scale=1.0):
    """Return ground-truth silhouettes, dict camera name -> (h, w) uint8 (0/255).

    ``extra`` is an optional ``(vertices (k, 3) world, faces (f, 3))`` mesh (a garment) rendered
    together with the body.
    """
    V = subject.pose(M_root, theta)
    F = subject.faces
    if extra is not None:
        F = np.concatenate([F, np.asarray(extra[1]) + len(V)])
        V = np.concatenate([V, extra[0]])
    return {c.name: silhouette(c, V, F, scale=scale) for c in rig.cameras}


def walk(n_frames, fps=30.0, speed=0.8, heading=0.3, start=(-0.6, -0.2), amplitude=1.0):
    """Return a synthetic walking motion that starts in the standing rest pose.

    Returns
    -------
    M_root : (n_frames, 4, 4) float64
    theta : (n_frames, N_JOINTS) float64
    """
    t = np.arange(n_frames) / fps
    ramp = np.clip(t / 0.5, 0.0, 1.0) * amplitude  # stand still, then start walking
    ph = 2.0 * np.pi * 0.9 * t
    theta = np.zeros((n_frames, kin.N_JOINTS))
    for side, off in ((0, 0.0), (5, np.pi)):
        p = ph + off
        theta[:, side + 0] = ramp * (0.35 * np.sin(p) + 0.1)
        theta[:, side + 1] = ramp * 0.06 * np.sin(p + 0.5)
        theta[:, side + 2] = ramp * 0.08 * np.sin(p)
        theta[:, side + 3] = ramp * (0.55 * np.clip(np.sin(p - 1.2), 0, None) + 0.1)
        theta[:, side + 4] = ramp * 0.15 * np.sin(p - 0.5)
    d = np.cumsum(np.concatenate([[0.0], speed * np.clip((t[1:]) / 0.5, 0, 1) * amplitude
                                  / fps]))[:n_frames]
    M = np.stack([root_pose(start[0] + d[i] * math.cos(heading),
                            start[1] + d[i] * math.sin(heading),
                            heading + 0.15 * ramp[i] * math.sin(ph[i] / 2.0),
                            z=0.01 * ramp[i] * math.sin(2 * ph[i]))
                  for i in range(n_frames)])
    return M, theta
