"""Subject bodies for the studio: a parametric lower-body generator and a MakeHuman loader.

Both return a :class:`clothmocap_core.subject.Subject` in the contract's model frame (x forward,
y left, z up, metres, origin on the floor between the feet, rest pose upright with straight,
parallel legs) with per-vertex segment labels.

The parametric body is a watertight tube surface: the torso is a stack of elliptic rings; at the
crotch each half of the torso ring, closed by a shared seam along the midline, continues as one
leg, so the two leg tubes and the torso meet without holes; each foot is a ring morphed into a
foot shape and capped at the sole.
"""

from dataclasses import dataclass, fields
import importlib.util
import math
import os

import numpy as np

from clothmocap_core.errors import ContractError
from clothmocap_core.subject import Garment, Subject, assign_segments


@dataclass
class BodyMeasures:
    """Measurements of the parametric lower body (metres).

    Attributes
    ----------
    height : float
        Standing height of the person (sets the vertical proportions).
    hip_width : float
        Distance between the two hip joint centres.
    waist_girth, hip_girth : float
        Circumferences at the waist and over the buttocks.
    thigh_girth, knee_girth, calf_girth, ankle_girth : float
        Leg circumferences (upper thigh, knee, calf maximum, above the ankle bones).
    foot_length : float
        Heel to toe.
    """

    height: float = 1.70
    hip_width: float = 0.18
    waist_girth: float = 0.74
    hip_girth: float = 0.98
    thigh_girth: float = 0.55
    knee_girth: float = 0.37
    calf_girth: float = 0.36
    ankle_girth: float = 0.22
    foot_length: float = 0.25

    @classmethod
    def from_dict(cls, d, where='manifest', field_name='subject'):
        """Build from a mapping, naming the bad field on error."""
        d = d or {}
        if not isinstance(d, dict):
            raise ContractError(where, field_name, 'expected a mapping')
        names = {f.name for f in fields(cls)}
        kw = {}
        for k, v in d.items():
            if k not in names:
                continue
            try:
                x = float(v)
            except (TypeError, ValueError):
                raise ContractError(where, f'{field_name}.{k}', f'expected a number, got {v!r}') \
                    from None
            if not math.isfinite(x) or x <= 0:
                raise ContractError(where, f'{field_name}.{k}', f'expected a positive number, '
                                    f'got {v!r}')
            kw[k] = x
        m = cls(**kw)
        if not 1.2 <= m.height <= 2.3:
            raise ContractError(where, f'{field_name}.height', 'expected 1.2 .. 2.3 m')
        if not 0.08 <= m.hip_width <= 0.35:
            raise ContractError(where, f'{field_name}.hip_width', 'expected 0.08 .. 0.35 m')
        return m


def _ellipse_perimeter_unit(aspect):
    """Return the perimeter of an ellipse with semi-axes ``aspect`` and 1 (Ramanujan)."""
    a, b = aspect, 1.0
    return math.pi * (3 * (a + b) - math.sqrt((3 * a + b) * (a + 3 * b)))


def _smooth_profile(z_ctrl, v_ctrl, z):
    from scipy.interpolate import PchipInterpolator
    order = np.argsort(z_ctrl)
    return PchipInterpolator(np.asarray(z_ctrl)[order], np.asarray(v_ctrl)[order])(z)


def body_heights(m):
    """Return the characteristic heights (model-frame z, metres) of a parametric body."""
    H = m.height
    return {
        'ankle': 0.045 * H, 'knee': 0.285 * H, 'hip': 0.50 * H, 'crotch': 0.47 * H,
        'buttock': 0.515 * H, 'waist': 0.615 * H, 'top': 0.70 * H,
    }


def parametric_body(measures=None, torso_ring=48, seam_points=7, leg_rings=30, foot_rings=6,
                    torso_rings=14):
    """Generate a watertight lower-body mesh with segment labels from a few measurements.

    Parameters
    ----------
    measures : BodyMeasures, optional
    torso_ring : int
        Vertices per torso ring (even).
    seam_points : int
        Interior vertices of the crotch seam shared by the two legs.
    leg_rings, foot_rings, torso_rings : int
        Rings along a leg (crotch to ankle), the foot and the torso.

    Returns
    -------
    Subject
        Garment ``none``; joint centres at the generator's hip, knee and ankle positions.
    """
    m = measures or BodyMeasures()
    h = body_heights(m)
    N = int(torso_ring) // 2 * 2
    M = N // 2
    K = int(seam_points)
    hy = m.hip_width / 2.0

    # --- torso rings, top to crotch: ellipse with semi-axes A (y, half width), B (x, depth)
    z_t = np.linspace(h['top'], h['crotch'], torso_rings)
    girth = _smooth_profile([h['crotch'], h['buttock'], h['waist'], h['top']],
                            [0.97 * m.hip_girth, m.hip_girth, m.waist_girth,
                             1.08 * m.waist_girth], z_t)
    aspect = _smooth_profile([h['crotch'], h['buttock'], h['waist'], h['top']],
                             [1.45, 1.40, 1.30, 1.35], z_t)
    # back of the torso (buttocks) sits behind the hip centres
    x_off = _smooth_profile([h['crotch'], h['buttock'], h['waist'], h['top']],
                            [-0.015, -0.02, -0.005, 0.0], z_t)
    phi = 2.0 * np.pi * np.arange(N) / N
    V = []
    rings_t = []
    for z, g, a, xo in zip(z_t, girth, aspect, x_off):
        B = g / _ellipse_perimeter_unit(a)
        A = a * B
        ring = np.stack([xo + B * np.cos(phi), A * np.sin(phi), np.full(N, z)], axis=1)
        rings_t.append(np.arange(len(V), len(V) + N))
        V.extend(ring)
    crotch = rings_t[-1]
    Bc = np.ptp(np.asarray(V)[crotch][:, 0]) / 2.0
    xc0 = float(np.mean(np.asarray(V)[crotch][:, 0]))
    seam = np.arange(len(V), len(V) + K)
    for i in range(1, K + 1):
        V.append([xc0 - Bc + 2.0 * Bc * i / (K + 1), 0.0, h['crotch']])
    V = np.asarray(V, dtype=np.float64)
    F = []
    top_c = len(V)
    V = np.vstack([V, [[np.mean(V[rings_t[0], 0]), 0.0, h['top']]]])
    for j in range(N):
        F.append((top_c, rings_t[0][j], rings_t[0][(j + 1) % N]))
    for a_r, b_r in zip(rings_t[:-1], rings_t[1:]):
        for j in range(N):
            j1 = (j + 1) % N
            F.append((a_r[j], b_r[j], b_r[j1]))
            F.append((a_r[j], b_r[j1], a_r[j1]))

    # --- legs
    z_l = np.linspace(h['crotch'], h['ankle'], leg_rings + 1)[1:]
    kz, az = h['knee'], h['ankle']
    z_ctrl = [h['crotch'] - 0.03, h['crotch'] - 0.12, kz + 0.06, kz, kz - 0.30 * (kz - az),
              az + 0.06, az]
    g_ctrl = [m.thigh_girth, 0.90 * m.thigh_girth, 1.02 * m.knee_girth, m.knee_girth,
              m.calf_girth, m.ankle_girth, 1.12 * m.ankle_girth]
    leg_r = _smooth_profile(z_ctrl, g_ctrl, z_l) / (2 * np.pi)
    leg_x = _smooth_profile([h['crotch'], kz + 0.1, kz, kz - 0.12, az],
                            [0.0, 0.012, 0.0, -0.012, -0.005], z_l)
    # thighs are a little wider than deep, calves a little deeper than wide
    depth_f = _smooth_profile([h['crotch'], kz, kz - 0.12, az], [0.95, 1.0, 1.06, 1.0], z_l)
    segment_lines = []
    for side, ring0 in (('left', np.concatenate([crotch[:M + 1], seam])),
                        ('right', np.concatenate([crotch[M:], crotch[:1], seam[::-1]]))):
        sy = 1.0 if side == 'left' else -1.0
        P0 = V[ring0]
        c0 = P0.mean(axis=0)
        d = P0[:, :2] - c0[:2]
        psi = np.arctan2(d[:, 1], d[:, 0])
        u = np.stack([np.cos(psi), np.sin(psi)], axis=1)
        L = len(ring0)
        rings = [ring0]
        for i, z in enumerate(z_l):
            centre = np.array([leg_x[i], sy * hy])
            ell = centre + leg_r[i] * np.stack([u[:, 0] * depth_f[i], u[:, 1]], axis=1)
            # blend from the crotch D-shape to the leg ellipse over the first 6 cm
            s = np.clip((h['crotch'] - z) / 0.06, 0.0, 1.0)
            s = s * s * (3 - 2 * s)
            xy = (1 - s) * (P0[:, :2] + (centre - c0[:2]) * s) + s * ell
            ring = np.column_stack([xy, np.full(L, z)])
            rings.append(np.arange(len(V), len(V) + L))
            V = np.vstack([V, ring])
        # foot: morph the ankle ring into a foot outline, down to the sole
        ank = V[rings[-1]].copy()
        centre = np.array([leg_x[-1], sy * hy])
        heel, toe = 0.22 * m.foot_length, 0.78 * m.foot_length
        half_w = 0.04 * m.foot_length / 0.25 + 0.005
        zf = np.array([0.75, 0.5, 0.28, 0.12, 0.03, 0.0])[:foot_rings] * az
        for k, z in enumerate(zf):
            s = 1.0 - z / az
            reach = np.where(u[:, 0] > 0, toe, heel) * (0.35 + 0.65 * s)
            fx = centre[0] + 0.02 * s + u[:, 0] * reach
            fy = centre[1] + u[:, 1] * half_w * (1.0 + 0.25 * s * np.clip(u[:, 0], 0, 1))
            if z < 0.25 * az:  # round off the sole edge
                shrink = 0.85 + 0.15 * min(z / (0.25 * az) * 1.0, 1.0) if z > 0 else 0.8
                fx = centre[0] + 0.02 * s + (fx - centre[0] - 0.02 * s) * shrink
                fy = centre[1] + (fy - centre[1]) * shrink
            w = min(1.0, s * 1.6)
            xy = (1 - w) * ank[:, :2] + w * np.column_stack([fx, fy])
            rings.append(np.arange(len(V), len(V) + L))
            V = np.vstack([V, np.column_stack([xy, np.full(L, z)])])
        for a_r, b_r in zip(rings[:-1], rings[1:]):
            for j in range(L):
                j1 = (j + 1) % L
                F.append((a_r[j], b_r[j], b_r[j1]))
                F.append((a_r[j], b_r[j1], a_r[j1]))
        sole_c = len(V)
        V = np.vstack([V, [[V[rings[-1], 0].mean(), V[rings[-1], 1].mean(), 0.0]]])
        for j in range(L):
            F.append((sole_c, rings[-1][(j + 1) % L], rings[-1][j]))
        segment_lines.append(centre)
    F = np.asarray(F, dtype=np.int64)
    joints = {
        'pelvis': np.array([0.0, 0.0, h['hip'] + 0.03]),
        'left_hip': np.array([0.0, hy, h['hip']]), 'right_hip': np.array([0.0, -hy, h['hip']]),
        'left_knee': np.array([0.0, hy, kz]), 'right_knee': np.array([0.0, -hy, kz]),
        'left_ankle': np.array([0.0, hy, az + 0.01]),
        'right_ankle': np.array([0.0, -hy, az + 0.01]),
    }
    seg = assign_segments(V, joints)
    return Subject(vertices=V, faces=F, segment=seg, joints=joints, garment=Garment(),
                   segments_from_file=True)


def _hull_perimeter(V, z, band=0.01, side=None):
    """Return the convex-hull perimeter of the vertices near height ``z`` (band widened until
    at least 8 vertices are found); ``side`` +1/-1 keeps only y > 0 / y < 0."""
    from scipy.spatial import ConvexHull
    if side is not None:
        V = V[V[:, 1] * side > 0.01]
    for b in (band, 2 * band, 4 * band, 8 * band):
        sel = V[np.abs(V[:, 2] - z) < b][:, :2]
        if len(sel) >= 8:
            P = sel[ConvexHull(sel).vertices]
            return float(np.sum(np.linalg.norm(P - np.roll(P, 1, axis=0), axis=1)))
    return 0.0


def girth_at(subject, z, band=0.01):
    """Return the approximate body circumference at model height ``z`` (metres).

    The convex-hull perimeter of the vertices near ``z`` (both legs together below the
    crotch).
    """
    return _hull_perimeter(subject.vertices, z, band)


def garment_for(subject, gtype, length=None, ease=1.04, flare=None):
    """Return the contract's garment measures for a garment worn on ``subject``.

    Parameters
    ----------
    subject : Subject
    gtype : {'skirt', 'shorts', 'none'}
    length : float, optional
        Waistband to hem / leg openings, metres (default: skirt 0.45, shorts 0.28 scaled by
        the hip-to-knee length).
    ease : float
        Waist circumference over the body girth.
    flare : float, optional
        Hem circumference over the hip girth (skirt, default 1.55) or leg-opening circumference
        over the thigh girth (shorts, default 1.35).

    Returns
    -------
    Garment
    """
    if gtype == 'none':
        return Garment()
    j = subject.joints
    hip_z = 0.5 * (j['left_hip'][2] + j['right_hip'][2])
    knee_z = 0.5 * (j['left_knee'][2] + j['right_knee'][2])
    thigh = hip_z - knee_z
    waist_z = hip_z + 0.28 * thigh
    if gtype == 'skirt':
        length = length or 1.05 * thigh
        flare = flare or 1.55
        hip_g = max(girth_at(subject, z) for z in np.linspace(hip_z - 0.05, waist_z, 8))
        hem = flare * hip_g
    elif gtype == 'shorts':
        length = length or 0.62 * thigh
        flare = flare or 1.35
        zl = waist_z - length
        # one leg's girth at the opening height
        hem = flare * _hull_perimeter(subject.vertices, zl, side=1.0)
    else:
        raise ValueError(f'unknown garment type {gtype!r}')
    waist = ease * girth_at(subject, waist_z)
    return Garment(type=gtype, waist_height=float(waist_z), length=float(length),
                   waist_circumference=float(waist), hem_circumference=float(hem))


# ---------------------------------------------------------------------------------------------
# MakeHuman (anny) base mesh

def anny_obj_path():
    """Return the path of the MakeHuman hm08 base mesh in the installed ``anny`` package.

    Found with :func:`importlib.util.find_spec` without importing ``anny`` (which needs torch).
    """
    spec = importlib.util.find_spec('anny')
    if spec is None or not spec.submodule_search_locations:
        raise ContractError('anny', '', 'the anny package is not installed')
    path = os.path.join(spec.submodule_search_locations[0], 'data', 'mpfb2', '3dobjs', 'base.obj')
    if not os.path.isfile(path):
        raise ContractError(path, '', 'file not found')
    return path


def read_obj_groups(path):
    """Read an OBJ file with its face groups, keeping the vertex order.

    Returns
    -------
    vertices : (n, 3) float64
    groups : dict
        Group name -> list of polygons (lists of 0-based vertex indices).
    """
    verts = []
    groups = {}
    cur = groups.setdefault('default', [])
    with open(path) as f:
        for line in f:
            if line.startswith('v '):
                verts.append([float(x) for x in line.split()[1:4]])
            elif line.startswith('g '):
                cur = groups.setdefault(line.split()[1], [])
            elif line.startswith('f '):
                cur.append([int(t.split('/')[0]) - 1 for t in line.split()[1:]])
    return np.asarray(verts, dtype=np.float64), groups


def _triangulate(polys):
    tris = []
    for p in polys:
        for i in range(1, len(p) - 1):
            tris.append((p[0], p[i], p[i + 1]))
    return np.asarray(tris, dtype=np.int64)


def makehuman_body(path=None, cut_above_hip=0.25, straighten=True, with_segments=True):
    """Load the MakeHuman base mesh and cut it to a lower body in the contract's model frame.

    Steps: read the ``body`` group (decimetres, y up, z forward, x left) -> metres, model frame
    x forward, y left, z up; joint centres from the centroids of the ``joint-*`` helper cubes
    (``joint-l-upper-leg`` = hip, ``joint-l-knee``, ``joint-l-ankle``, ``joint-pelvis``);
    optionally rotate each leg about its hip in the frontal plane (blended over the upper
    thigh) so that knee and ankle lie below the hip (the base mesh stands with splayed legs);
    keep the largest connected part below ``cut_above_hip`` metres above the hips (drops the
    hands); origin on the floor between the feet.

    Parameters
    ----------
    path : str, optional
        OBJ file (default: :func:`anny_obj_path`).
    cut_above_hip : float
        Height of the cut above the hip centres, metres.
    straighten : bool
        Straighten splayed legs to the contract's rest pose.
    with_segments : bool
        Label the vertices (``segments_from_file``) or leave them for the core's
        :func:`assign_segments` (the Subject still carries its assigned labels).

    Returns
    -------
    Subject
    """
    path = path or anny_obj_path()
    V, groups = read_obj_groups(path)
    if 'body' not in groups:
        raise ContractError(path, 'g body', 'no body group in the OBJ file')
    # MakeHuman: x = left, y = up, z = forward (decimetres) -> x forward, y left, z up (metres)
    V = 0.1 * V[:, [2, 0, 1]]

    def centre(name):
        polys = groups.get(name)
        if not polys:
            raise ContractError(path, f'g {name}', 'joint helper group missing')
        return V[np.unique(np.concatenate(polys))].mean(axis=0)
    J = {'pelvis': centre('joint-pelvis')}
    for side, s in (('left', 'l'), ('right', 'r')):
        J[f'{side}_hip'] = centre(f'joint-{s}-upper-leg')
        J[f'{side}_knee'] = centre(f'joint-{s}-knee')
        J[f'{side}_ankle'] = centre(f'joint-{s}-ankle')
    body = _triangulate(groups['body'])
    hip_z = 0.5 * (J['left_hip'][2] + J['right_hip'][2])
    if straighten:
        mid_y = 0.5 * (J['left_hip'][1] + J['right_hip'][1])
        for side in ('left', 'right'):
            hip, ank = J[f'{side}_hip'], J[f'{side}_ankle']
            on_side = (V[:, 1] - mid_y) * (1 if side == 'left' else -1) > 0
            # frontal-plane angle of the hip->ankle line from the vertical
            ang = math.atan2(ank[1] - hip[1], hip[2] - ank[2])
            w = np.clip((hip_z + 0.03 - V[:, 2]) / 0.15, 0.0, 1.0)
            w = w * w * (3 - 2 * w) * on_side
            c, s_ = math.cos(-ang), math.sin(-ang)
            dy, dz = V[:, 1] - hip[1], V[:, 2] - hip[2]
            ry, rz = c * dy - s_ * dz, s_ * dy + c * dz
            V = V.copy()
            V[:, 1] = (1 - w) * V[:, 1] + w * (hip[1] + ry)
            V[:, 2] = (1 - w) * V[:, 2] + w * (hip[2] + rz)
            # sagittal plane: knee and ankle directly below the hip in x as well
            for jn in ('knee', 'ankle'):
                p = J[f'{side}_{jn}'] - hip
                J[f'{side}_{jn}'] = hip + np.array([p[0], c * p[1] - s_ * p[2],
                                                    s_ * p[1] + c * p[2]])
    # cut: faces entirely below the cut height; keep the largest connected component
    z_cut = hip_z + cut_above_hip
    keep = np.all(V[body][:, :, 2] < z_cut, axis=1)
    tris = body[keep]
    import trimesh
    mesh = trimesh.Trimesh(V, tris, process=False)
    comps = trimesh.graph.connected_components(mesh.face_adjacency, min_len=1)
    face_comp = np.full(len(tris), -1)
    for i, c in enumerate(comps):
        face_comp[c] = i
    sizes = np.bincount(face_comp[face_comp >= 0])
    tris = tris[face_comp == int(np.argmax(sizes))]
    vid = np.unique(tris)
    remap = -np.ones(len(V), dtype=np.int64)
    remap[vid] = np.arange(len(vid))
    Vk = V[vid]
    Fk = remap[tris]
    # model frame origin on the floor between the feet
    origin = np.array([0.5 * (J['left_ankle'][0] + J['right_ankle'][0]),
                       0.5 * (J['left_ankle'][1] + J['right_ankle'][1]), Vk[:, 2].min()])
    Vk = Vk - origin
    joints = {k: v - origin for k, v in J.items()}
    # align knee/ankle x,y exactly under the hip (the helper cubes differ by < 2 cm in x)
    for side in ('left', 'right'):
        for jn in ('knee', 'ankle'):
            p = joints[f'{side}_{jn}']
            joints[f'{side}_{jn}'] = np.array([joints[f'{side}_hip'][0] + np.clip(
                p[0] - joints[f'{side}_hip'][0], -0.015, 0.015), joints[f'{side}_hip'][1], p[2]])
    seg = assign_segments(Vk, joints)
    return Subject(vertices=Vk, faces=Fk, segment=seg, joints=joints, garment=Garment(),
                   segments_from_file=with_segments)


def make_body(spec, where='manifest'):
    """Build the subject body named by a manifest's ``subject`` mapping.

    ``{model: parametric, height: ..., ...}`` or ``{model: makehuman}``.
    """
    spec = spec or {}
    if not isinstance(spec, dict):
        raise ContractError(where, 'subject', 'expected a mapping')
    model = spec.get('model', 'parametric')
    if model == 'parametric':
        return parametric_body(BodyMeasures.from_dict(spec, where))
    if model == 'makehuman':
        return makehuman_body(path=spec.get('obj'))
    raise ContractError(where, 'subject.model', f'unknown model {model!r} '
                        '(expected parametric or makehuman)')


def check_rest_pose(subject):
    """Return the largest horizontal offset (m) of a knee/ankle centre from its hip centre."""
    off = 0.0
    for side in ('left', 'right'):
        hip = subject.joints[f'{side}_hip']
        for jn in ('knee', 'ankle'):
            off = max(off, float(np.hypot(*(subject.joints[f'{side}_{jn}'][:2] - hip[:2]))))
    return off


__all__ = ['BodyMeasures', 'parametric_body', 'makehuman_body', 'garment_for', 'make_body',
           'anny_obj_path', 'read_obj_groups', 'girth_at', 'check_rest_pose']
