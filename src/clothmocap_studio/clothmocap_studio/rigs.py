"""The studio's camera rig: cameras on a ring around the capture volume, seeded variations."""

import math

import numpy as np

from clothmocap_core.errors import ContractError
from clothmocap_core.rig import Camera, Rig, look_at

#: Defaults of a rig specification (manifest ``rig`` mapping).
RIG_DEFAULTS = {
    'cameras': 4,
    'radius': 3.5,          # m, ring radius around the volume centre
    'height': [1.0, 1.6],   # m, camera heights are drawn in this range
    'target_height': 0.65,  # m, cameras look at the volume centre at this height
    'focal': [520.0, 580.0],  # px, fx drawn in this range
    'width': 640,
    'height_px': 480,
    'azimuth0': 30.0,       # deg, azimuth of cam0 (0 = +x axis of the world)
    'azimuth_jitter': 12.0,  # deg
    'distortion': [-0.12, 0.08],  # k1 range; k2, p1, p2, k3 follow with small values
    'centre': [0.0, 0.0],   # m, capture volume centre on the floor
}


def _range(spec, key, where):
    v = spec[key]
    if isinstance(v, (int, float)):
        return float(v), float(v)
    if isinstance(v, (list, tuple)) and len(v) == 2:
        return float(v[0]), float(v[1])
    raise ContractError(where, f'rig.{key}', 'expected a number or a [low, high] pair')


def make_rig(spec=None, seed=0, where='manifest'):
    """Build a ring rig from a manifest's ``rig`` mapping.

    Cameras are spread evenly in azimuth (plus seeded jitter) at ``radius`` from the volume
    centre, at heights in ``height``, looking at the centre at ``target_height``, with a slight
    random roll, fx in ``focal``, fy = fx * (1 +- 0.3 %), the principal point a few pixels off
    the image centre and slight plumb_bob distortion.

    Parameters
    ----------
    spec : dict, optional
        Overrides of :data:`RIG_DEFAULTS`.
    seed : int

    Returns
    -------
    clothmocap_core.rig.Rig
    """
    s = dict(RIG_DEFAULTS)
    if spec is not None and not isinstance(spec, dict):
        raise ContractError(where, 'rig', 'expected a mapping')
    for k, v in (spec or {}).items():
        if k not in s:
            raise ContractError(where, f'rig.{k}', f'unknown field (known: {", ".join(s)})')
        s[k] = v
    n = s['cameras']
    if isinstance(n, bool) or not isinstance(n, int) or not 1 <= n <= 8:
        raise ContractError(where, 'rig.cameras', 'expected an integer 1 .. 8')
    radius = float(s['radius'])
    if not 1.0 <= radius <= 20.0:
        raise ContractError(where, 'rig.radius', 'expected 1 .. 20 m')
    h_lo, h_hi = _range(s, 'height', where)
    f_lo, f_hi = _range(s, 'focal', where)
    k_lo, k_hi = _range(s, 'distortion', where)
    W, H = int(s['width']), int(s['height_px'])
    cx0, cy0 = [float(v) for v in s['centre']]
    rng = np.random.default_rng(seed + 7919)
    cams = []
    for i in range(n):
        az = math.radians(float(s['azimuth0']) + 360.0 * i / n
                          + rng.uniform(-1, 1) * float(s['azimuth_jitter']))
        r = radius * rng.uniform(0.95, 1.05)
        eye = np.array([cx0 + r * math.cos(az), cy0 + r * math.sin(az),
                        rng.uniform(h_lo, h_hi)])
        target = np.array([cx0 + rng.normal(0, 0.05), cy0 + rng.normal(0, 0.05),
                           float(s['target_height']) + rng.normal(0, 0.04)])
        R, _ = look_at(eye, target)
        roll = math.radians(rng.normal(0, 1.0))
        Rz = np.array([[math.cos(roll), -math.sin(roll), 0], [math.sin(roll), math.cos(roll), 0],
                       [0, 0, 1]])
        R = Rz @ R
        t = -R @ eye
        fx = rng.uniform(f_lo, f_hi)
        fy = fx * (1 + rng.normal(0, 0.003))
        K = np.array([[fx, 0, W / 2 - 0.5 + rng.normal(0, 4)],
                      [0, fy, H / 2 - 0.5 + rng.normal(0, 4)], [0, 0, 1]])
        k1 = rng.uniform(k_lo, k_hi)
        D = np.array([k1, -0.5 * k1 * rng.uniform(0.2, 0.8), rng.normal(0, 4e-4),
                      rng.normal(0, 4e-4), 0.0])
        cams.append(Camera(f'cam{i}', W, H, K, D, R, t))
    return Rig(cameras=cams, frame_id='world')
