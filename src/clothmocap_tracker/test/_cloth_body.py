"""A synthetic lower body for the cloth tests: lofted elliptical solids, one per segment."""

import numpy as np

from clothmocap_core import kinematics as kin
from clothmocap_core.subject import Garment, Subject

JOINTS = {
    'pelvis': [0.0, 0.0, 0.95],
    'left_hip': [0.0, 0.09, 0.90], 'left_knee': [0.0, 0.09, 0.50],
    'left_ankle': [0.0, 0.09, 0.08],
    'right_hip': [0.0, -0.09, 0.90], 'right_knee': [0.0, -0.09, 0.50],
    'right_ankle': [0.0, -0.09, 0.08],
}


def loft(cx, cy, z, rx, ry, n=32, dz=0.02):
    """Return a closed lofted solid of elliptical cross-sections (outward faces).

    Parameters
    ----------
    cx, cy : float
        Axis position.
    z, rx, ry : (m,) float
        Profile: heights (increasing) and semi-axes.

    Returns
    -------
    vertices : (v, 3) float64
    faces : (f, 3) int64
    """
    zz = np.linspace(z[0], z[-1], max(2, int(np.ceil((z[-1] - z[0]) / dz)) + 1))
    ax, ay = np.interp(zz, z, rx), np.interp(zz, z, ry)
    phi = 2 * np.pi * np.arange(n) / n
    V = np.stack([cx + ax[:, None] * np.cos(phi), cy + ay[:, None] * np.sin(phi),
                  np.repeat(zz[:, None], n, axis=1)], axis=-1).reshape(-1, 3)
    K = len(zz)
    bot, top = K * n, K * n + 1
    V = np.vstack([V, [cx, cy, zz[0]], [cx, cy, zz[-1]]])
    F = []
    for k in range(K - 1):
        for j in range(n):
            a, b = k * n + j, k * n + (j + 1) % n
            c, d = b + n, a + n
            F += [(a, b, c), (a, c, d)]
    for j in range(n):
        F += [(bot, (j + 1) % n, j), (top, (K - 1) * n + j, (K - 1) * n + (j + 1) % n)]
    return V, np.array(F, dtype=np.int64)


def make_subject(garment='skirt', **measures):
    """Return a Subject made of lofted solids (pelvis, thighs, shanks, feet) wearing a garment.

    Model frame x forward, y left, z up; hips at z 0.9, knees 0.5, waistband at z 1.05.
    """
    parts = [
        (kin.PELVIS, 0.0, 0.0, [0.80, 0.83, 0.87, 0.92, 0.98, 1.04, 1.10, 1.15],
         [0.04, 0.09, 0.12, 0.13, 0.125, 0.11, 0.11, 0.10],
         [0.05, 0.13, 0.17, 0.18, 0.17, 0.15, 0.145, 0.14]),
    ]
    for y, thigh, shank, foot in ((0.09, kin.LEFT_THIGH, kin.LEFT_SHANK, kin.LEFT_FOOT),
                                  (-0.09, kin.RIGHT_THIGH, kin.RIGHT_SHANK, kin.RIGHT_FOOT)):
        r = [0.05, 0.055, 0.068, 0.078, 0.08]
        parts.append((thigh, 0.0, y, [0.46, 0.55, 0.70, 0.85, 0.95], r, r))
        r = [0.035, 0.045, 0.055, 0.05]
        parts.append((shank, 0.0, y, [0.06, 0.20, 0.40, 0.52], r, r))
        parts.append((foot, 0.06, y, [0.0, 0.08], [0.11, 0.11], [0.04, 0.04]))
    Vs, Fs, Ss = [], [], []
    off = 0
    for s, cx, cy, z, rx, ry in parts:
        V, F = loft(cx, cy, np.array(z), np.array(rx), np.array(ry))
        Vs.append(V)
        Fs.append(F + off)
        Ss.append(np.full(len(V), s, dtype=np.int64))
        off += len(V)
    if garment == 'skirt':
        g = dict(waist_height=1.05, length=0.55, waist_circumference=0.82,
                 hem_circumference=1.3)
    elif garment == 'shorts':
        g = dict(waist_height=1.05, length=0.40, waist_circumference=0.82,
                 hem_circumference=0.55)
    else:
        g = {}
    g.update(measures)
    return Subject(vertices=np.vstack(Vs), faces=np.vstack(Fs), segment=np.concatenate(Ss),
                   joints={k: np.array(v) for k, v in JOINTS.items()},
                   garment=Garment(type=garment, **g))


def pose_transforms(subject, **angles_deg):
    """Return (7, 4, 4) transforms for the identity root and named joint angles (degrees)."""
    theta = np.zeros(kin.N_JOINTS)
    for name, deg in angles_deg.items():
        theta[kin.JOINT_NAMES.index(name)] = np.radians(deg)
    return subject.transforms(np.eye(4), theta)
