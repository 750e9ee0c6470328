"""The wind model of the kinematic cloth draping (paper section 3).

For each free point of the draped cloth a joint is placed at its nearest fixed point with the
joint axis perpendicular to the wind direction (horizontal); the free point rotates about it by
the *wind force*, an angle, or until the cloth touches the body.  Direction and force are not
simulated: they are estimated per frame by sampling candidates against the silhouettes with
segmentation and pose held constant (section 4, figure 5); :func:`wind_samples` gives the
candidate set and :func:`apply_wind` the cheap deformation to evaluate.
"""

from dataclasses import dataclass, replace
import functools

import numba
import numpy as np

from .body import sdf_point
from .draping import _hang_segments


@dataclass
class Wind:
    """Wind acting on the cloth.

    Attributes
    ----------
    direction : (3,) float64
        Unit horizontal world direction the wind blows towards (the cloth moves that way).
    force : float
        Wind force: the rotation angle of the free points about their fixed points (radians).
    """

    direction: np.ndarray
    force: float

    def __post_init__(self):
        d = np.asarray(self.direction, dtype=np.float64).reshape(-1)
        if d.shape != (3,) or not np.all(np.isfinite(d)):
            raise ValueError(f'Wind: direction: expected 3 finite numbers, got {self.direction!r}')
        d = np.array([d[0], d[1], 0.0])
        n = np.linalg.norm(d)
        if n < 1e-9:
            raise ValueError('Wind: direction: has no horizontal component')
        self.direction = d / n
        self.force = float(self.force)
        if not np.isfinite(self.force) or abs(self.force) > np.pi / 2:
            raise ValueError(f'Wind: force: expected an angle within +-pi/2 rad, '
                             f'got {self.force!r}')


def wind_samples(n_directions=8, forces=(0.1, 0.2, 0.35), calm=True):
    """Return the candidate winds for the per-frame sampling.

    Parameters
    ----------
    n_directions : int
        Horizontal directions, evenly spaced from world +x counter-clockwise.
    forces : sequence of float
        Wind forces (radians).
    calm : bool
        Put a zero-force wind (the calm, draped cloth) first.

    Returns
    -------
    list of Wind
        ``calm + n_directions * len(forces)`` candidates.
    """
    out = [Wind(np.array([1.0, 0.0, 0.0]), 0.0)] if calm else []
    for k in range(int(n_directions)):
        a = 2 * np.pi * k / n_directions
        for f in forces:
            out.append(Wind(np.array([np.cos(a), np.sin(a), 0.0]), float(f)))
    return out


def apply_wind(state, wind, body, step_deg=2.0, contact_threshold=None, thickness=None):
    """Blow the draped cloth with the wind (the paper's wind joints).

    Every free particle rotates about the horizontal axis ``direction x z`` through its
    nearest fixed point (the lowest fixed point above it on its string), in sub-steps of at
    most ``step_deg``, until it has turned by the wind force or touches the body; a particle
    that touches becomes a fixed point and the string below it swings about it from then on.

    Parameters
    ----------
    state : ClothState
        Draped cloth; ``body`` must be posed to ``state.transforms``.
    wind : Wind or None
        None or zero force returns ``state`` unchanged.
    body : BodySurface
    step_deg : float
        Largest sub-step of the rotation (degrees).
    contact_threshold, thickness : float, optional
        Default to those of :class:`DrapingParams`.

    Returns
    -------
    ClothState
        A new state with ``wind`` set and ``calm`` the input state.
    """
    if wind is None or wind.force == 0.0 or len(state.vertices) == 0:
        return state
    dp = _draping_defaults()
    threshold = dp.contact_threshold if contact_threshold is None else contact_threshold
    thick = dp.thickness if thickness is None else thickness
    g = state.rest_grid
    V = np.ascontiguousarray(state.vertices, dtype=np.float64).copy()
    fixed = state.fixed.copy()
    seg = state.segment.astype(np.int64).copy()
    sd = body.signed_distance(V) if state.distance is None else state.distance.copy()
    n_sub = max(1, int(np.ceil(abs(wind.force) / np.radians(step_deg))))
    _wind_kernel(V, fixed, seg, sd, g.strings, g.string_length, wind.direction[0],
                 wind.direction[1], wind.force / n_sub, n_sub, threshold, thick,
                 *body.kernel_args())
    _hang_segments(fixed, seg, g.strings, g.string_length)
    return replace(state, vertices=V, fixed=fixed, segment=seg, distance=sd,
                   transforms=state.transforms.copy(), wind=wind,
                   calm=state.calm if state.calm is not None else state)


@functools.lru_cache(maxsize=1)
def _draping_defaults():
    """Return the default DrapingParams (built once: its validation is not free)."""
    from .draping import DrapingParams
    return DrapingParams()


@numba.njit(cache=True, nogil=True)
def _wind_kernel(V, fixed, seg, sd, strings, string_length, wx, wy, angle, n_sub, threshold,
                 thickness, R, t, origins, dims, offsets, data, h, present, depth):
    """Rotate the tails of the strings about ``(w x z)`` through their pivots (in place)."""
    ca, sa = np.cos(angle), np.sin(angle)
    for c in range(strings.shape[0]):
        n = string_length[c]
        for _ in range(n_sub):
            L = n - 1
            while L > 0 and not fixed[strings[c, L]]:
                L -= 1
            if L == n - 1:
                break
            ip = strings[c, L]
            xx, xy, xz = V[ip, 0], V[ip, 1], V[ip, 2]
            for r in range(L + 1, n):
                i = strings[c, r]
                dx, dy, dz = V[i, 0] - xx, V[i, 1] - xy, V[i, 2] - xz
                a = dx * wx + dy * wy
                a2 = a * ca - dz * sa
                b2 = a * sa + dz * ca
                qx = V[i, 0] + (a2 - a) * wx
                qy = V[i, 1] + (a2 - a) * wy
                qz = xz + b2
                mx, my, mz = qx - V[i, 0], qy - V[i, 1], qz - V[i, 2]
                sd[i] -= np.sqrt(mx * mx + my * my + mz * mz)
                V[i, 0] = qx
                V[i, 1] = qy
                V[i, 2] = qz
                if sd[i] >= threshold:
                    continue
                d, nx, ny, nz, s = sdf_point(qx, qy, qz, R, t, origins, dims, offsets, data,
                                             h, present, depth)
                if d < threshold:
                    fixed[i] = True
                    seg[i] = s
                    if d < thickness:
                        k = thickness - d
                        V[i, 0] += k * nx
                        V[i, 1] += k * ny
                        V[i, 2] += k * nz
                        d = thickness
                sd[i] = d
