"""Kinematic cloth draping (paper section 3).

The garment is a particle grid with known topology, a *string system*: ``rings`` around the
body (the second sampling dimension) times ``columns`` hanging from the waistband (strings).
While the cloth is lowered, every particle closer to the body surface than a threshold becomes
a *fixed point*.  Every remaining free particle swings about a joint through its nearest fixed
point: the direction from the fixed point ``x`` to the particle ``p`` is projected onto the
horizontal plane of ``x`` and turned by 90 degrees about the vertical, which gives the joint
axis ``n``; the twist ``(n, x x n)`` (equation 3) rotates ``p`` by the *draping step* (2 degrees
per iteration) so that it swings down below ``x`` (gravity is world -z).  After 50 iterations
every particle is either a fixed point or hangs at rest.  Rotations keep the distances along
the strings; the distances around the rings are not kept, so afterwards the stretched free
particles are *re-constrained* to the grid spacing.

Skirt: one tube from the waist ring to the hem, lowered from the waistband: its strings start
horizontal and swing down onto the hips and legs.  Shorts: a pelvis part (waist ring to
crotch, draped like a short skirt) and one cylinder per leg, transformed with the thigh and
then draped.

The nearest fixed point of a free particle is the lowest fixed point of its string above it
(the string's topology makes this an O(1) look-up).  Only the tail of a string below its
lowest fixed point swings; particles between two fixed points of their string are held by
both (swinging about one would stretch the string towards the other) and bridge the gap
taut, as cloth spans a concavity.  A fixed point whose swing would lift it off the surface
(the body moved away beneath it) is released again, which lets a warm start - the previous
frame's draped cloth carried with the motion of each particle's segment - settle in a few
iterations.
"""

from dataclasses import dataclass, field, replace

import numba
import numpy as np

from clothmocap_core import kinematics as kin

from .body import N_SEGMENTS, sdf_point


@dataclass
class DrapingParams:
    """Parameters of the kinematic draping (section 3).

    Attributes
    ----------
    step_deg : float
        Draping step: the rotation velocity of a free particle per iteration (degrees).
    iterations : int
        Iterations of a cold drape (the paper always uses 50).
    warm_iterations : int
        Iterations of a drape continued from the previous frame.
    contact_threshold : float
        A particle closer than this to the body becomes a fixed point (metres).
    thickness : float
        Cloth thickness: particles are kept at least this far outside the body (metres).
    stretch_tolerance : float
        Re-constraining pulls ring edges (with a free end) longer than
        ``(1 + stretch_tolerance)`` times the rest grid spacing back to that length; string
        edges are kept at their rest length (within 1 %), as the draping rotations keep them.
    rings : int
        Particles along a skirt string, waistband included; shorts use the same spacing.
    columns : int
        Strings around a skirt (and the pelvis part of shorts).
    leg_columns : int
        Strings around each leg of shorts.
    reconstrain_sweeps : int
        Most Gauss-Seidel sweeps of the re-constraining (it stops when the stretch is gone).
    reconstrain_max_move : float
        Largest move of a particle per edge and sweep while re-constraining (metres).
    release : bool
        Release fixed points whose swing would lift them off the body.
    hem_flare : float
        A skirt of the measured hem circumference cannot hang narrower than its folds allow:
        after draping, the hanging tails of the skirt strings are swung outward about their
        lowest fixed points until the hem's perimeter is ``hem_flare`` times the measured
        ``hem_circumference`` (0 disables it).
    max_flare_deg : float
        Largest outward swing of a tail by the hem flare, degrees.
    """

    step_deg: float = 2.0
    iterations: int = 50
    warm_iterations: int = 12
    contact_threshold: float = 0.01
    thickness: float = 0.004
    stretch_tolerance: float = 0.1
    rings: int = 25
    columns: int = 48
    leg_columns: int = 24
    reconstrain_sweeps: int = 40
    reconstrain_max_move: float = 0.01
    release: bool = True
    hem_flare: float = 0.0
    max_flare_deg: float = 45.0

    def __post_init__(self):
        for name in ('step_deg', 'contact_threshold', 'thickness', 'stretch_tolerance',
                     'hem_flare', 'max_flare_deg'):
            v = getattr(self, name)
            if not np.isfinite(v) or v < 0:
                raise ValueError(f'DrapingParams: {name}: expected a non-negative number, '
                                 f'got {v!r}')
        if self.thickness >= self.contact_threshold:
            raise ValueError('DrapingParams: thickness: must be smaller than contact_threshold')
        for name in ('rings', 'columns', 'leg_columns'):
            if int(getattr(self, name)) < (2 if name == 'rings' else 3):
                raise ValueError(f'DrapingParams: {name}: too small ({getattr(self, name)})')


@dataclass
class GridBlock:
    """One tube of the garment grid: ``rings x columns`` particles, ring-major from ``start``."""

    name: str
    segment: int
    start: int
    rings: int
    columns: int

    @property
    def size(self):
        """Return the number of particles of the block."""
        return self.rings * self.columns

    def index(self, ring, column):
        """Return the particle index of (ring, column) (column wraps around)."""
        return self.start + ring * self.columns + column % self.columns


@dataclass
class GarmentGrid:
    """Topology and rest geometry of the particle grid (``ClothState.rest_grid``).

    Attributes
    ----------
    blocks : tuple of GridBlock
        ``skirt``; or ``pelvis``, ``left_leg``, ``right_leg`` for shorts.
    strings : (c, r) int64
        Particle indices of each string (column) from its top (fixed) particle down,
        padded with -1.
    string_length : (c,) int64
    edges : (e, 2) int64
        Ring edges (around, first ``n_ring_edges``) then string edges (along).
    rest_length : (e,) float64
        Rest grid spacing of every edge (metres).
    n_ring_edges : int
    rest_vertices : (k, 3) float64
        The undraped garment as measured (tubes), model frame.
    home_segment : (k,) int64
        Segment a block is attached to (pelvis; thigh for the legs of shorts).
    top : (k,) bool
        Attached particles (waistband; top rings of the legs): always fixed points.
    """

    blocks: tuple
    strings: np.ndarray
    string_length: np.ndarray
    edges: np.ndarray
    rest_length: np.ndarray
    n_ring_edges: int
    rest_vertices: np.ndarray
    home_segment: np.ndarray
    top: np.ndarray

    @property
    def n_particles(self):
        """Return the number of particles."""
        return len(self.rest_vertices)


@dataclass
class ClothState:
    """The garment after a draping (or before, see :meth:`KinematicGarment.initial_state`).

    Attributes
    ----------
    vertices : (k, 3) float64
        Particle positions, world frame.
    faces : (f, 3) int64
        Triangles, consistently oriented (outward normals).
    fixed : (k,) bool
        Fixed points: particles touching the body, plus the waistband.
    segment : (k,) int64
        Body segment each particle moves with: the segment of the body point it touches
        (fixed points) or of the fixed point it hangs from (free particles).
    rest_grid : GarmentGrid
    transforms : (7, 4, 4) float64
        Segment transforms the state was draped for.
    distance : (k,) float64
        A lower bound of every particle's signed distance to the body (metres; exact for
        fixed points), kept so that later steps can skip distance queries.
    wind : Wind or None
        Wind applied to this state (``calm`` holds the state before it).
    calm : ClothState or None
    """

    vertices: np.ndarray
    faces: np.ndarray
    fixed: np.ndarray
    segment: np.ndarray
    rest_grid: GarmentGrid
    transforms: np.ndarray
    distance: np.ndarray = None
    wind: object = None
    calm: object = field(default=None, repr=False)

    def copy(self):
        """Return a deep copy of the arrays (topology shared)."""
        return replace(self, vertices=self.vertices.copy(), fixed=self.fixed.copy(),
                       segment=self.segment.copy(), transforms=self.transforms.copy(),
                       distance=None if self.distance is None else self.distance.copy())

    @property
    def pivot(self):
        """Return the fixed point each particle hangs from, (k,) int64 (itself if fixed)."""
        return string_pivots(self.rest_grid, self.fixed)


def string_pivots(grid, fixed):
    """Return the nearest fixed point above every particle on its string.

    Parameters
    ----------
    grid : GarmentGrid
    fixed : (k,) bool

    Returns
    -------
    (k,) int64
        Index of the fixed point (the particle itself when it is fixed).
    """
    S = grid.strings
    valid = S >= 0
    f = np.zeros(S.shape, dtype=bool)
    f[valid] = fixed[S[valid]]
    pos = np.where(f, np.arange(S.shape[1])[None, :], 0)
    last = np.maximum.accumulate(pos, axis=1)
    piv = np.take_along_axis(S, last, axis=1)
    out = np.arange(len(fixed), dtype=np.int64)
    out[S[valid]] = piv[valid]
    return out


def _tails(grid, fixed):
    """Return the particles below the lowest fixed point of their string, (k,) bool."""
    S = grid.strings
    valid = S >= 0
    f = np.zeros(S.shape, dtype=bool)
    f[valid] = fixed[S[valid]]
    lowest = S.shape[1] - 1 - np.argmax(f[:, ::-1], axis=1)
    below = (np.arange(S.shape[1])[None, :] > lowest[:, None]) & valid
    out = np.zeros(len(fixed), dtype=bool)
    out[S[below]] = True
    return out


def _crotch_height(V, F, J):
    """Return the model-frame z of the crotch: the lowest torso point on the midline.

    The mid-sagittal plane cuts the mesh; the lowest contour point within 6 cm of the hip
    centres (front-back) is the crotch, clipped to 2-12 cm below the hip centres (thighs that
    touch would otherwise continue the contour down between the legs).
    """
    lh, rh = np.asarray(J['left_hip'], float), np.asarray(J['right_hip'], float)
    mid = 0.5 * (lh + rh)
    hF = V[F, 1] - mid[1]
    zs = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        ha, hb = hF[:, a], hF[:, b]
        m = (ha >= 0) != (hb >= 0)
        if np.any(m):
            t = (ha[m] / (ha[m] - hb[m]))[:, None]
            P = V[F[m, a]] + t * (V[F[m, b]] - V[F[m, a]])
            keep = (np.abs(P[:, 0] - mid[0]) < 0.06) & (P[:, 2] < mid[2] + 0.1)
            zs.append(P[keep, 2])
    z = np.concatenate(zs) if zs else np.zeros(0)
    est = float(z.min()) if len(z) else mid[2] - 0.06
    return float(np.clip(est, mid[2] - 0.12, mid[2] - 0.02))


def _section_radii(V, F, origin, axis, e1, n_angles, max_radius, inner=True):
    """Return the radius of a mesh cross-section at ``n_angles`` angles about ``axis``.

    The plane through ``origin`` perpendicular to ``axis`` cuts the triangles; at the angle
    ``2 pi j / n`` from ``e1`` (counter-clockwise about ``axis``) the innermost (``inner``,
    the first surface a ray from the axis meets: the torso, not an arm beside it) or the
    outermost contour point within ``max_radius`` gives the radius.  Angles without a
    contour point are interpolated.

    Returns
    -------
    (n_angles,) float64 or None
        None when the plane misses the mesh.
    """
    axis = axis / np.linalg.norm(axis)
    e1 = e1 - axis * (e1 @ axis)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    L = (V - origin) @ np.stack([e1, e2, axis]).T
    hF = L[F, 2]
    pts = []
    for a, b in ((0, 1), (1, 2), (2, 0)):
        ha, hb = hF[:, a], hF[:, b]
        m = (ha >= 0) != (hb >= 0)
        if np.any(m):
            s = (ha[m] / (ha[m] - hb[m]))[:, None]
            pts.append(L[F[m, a], :2] + s * (L[F[m, b], :2] - L[F[m, a], :2]))
    if not pts:
        return None
    P = np.concatenate(pts)
    r = np.hypot(P[:, 0], P[:, 1])
    P, r = P[r < max_radius], r[r < max_radius]
    if len(r) == 0:
        return None
    ang = np.arctan2(P[:, 1], P[:, 0])
    j = np.round(ang / (2 * np.pi / n_angles)).astype(np.int64) % n_angles
    if inner:
        rad = np.full(n_angles, np.inf)
        np.minimum.at(rad, j, r)
        ok = np.isfinite(rad)
    else:
        rad = np.full(n_angles, -1.0)
        np.maximum.at(rad, j, r)
        ok = rad > 0
    if ok.sum() < 3:
        return None
    idx = np.arange(n_angles)
    good = idx[ok]
    rad = np.interp(idx, np.concatenate([good - n_angles, good, good + n_angles]),
                    np.tile(rad[ok], 3))
    return rad


def _ring_points(centre, e1, e2, axis_offset, radii):
    n = len(radii)
    phi = 2 * np.pi * np.arange(n) / n
    u = np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2
    return centre + axis_offset + radii[:, None] * u


def _perimeter(radii):
    n = len(radii)
    phi = 2 * np.pi * np.arange(n) / n
    P = np.stack([radii * np.cos(phi), radii * np.sin(phi)], axis=1)
    return float(np.linalg.norm(P - np.roll(P, -1, axis=0), axis=1).sum())


class KinematicGarment:
    """The skirt or shorts of a subject as a particle grid, draped on the posed body.

    Parameters
    ----------
    subject : clothmocap_core.subject.Subject
        Its ``garment`` measures size the grid; its rest mesh shapes the waistband.
    params : DrapingParams

    Attributes
    ----------
    garment_type : str
        ``'skirt'``, ``'shorts'`` or ``'none'`` (no particles).
    grid : GarmentGrid
    faces : (f, 3) int64
    """

    def __init__(self, subject, params=None):
        self.params = params if params is not None else DrapingParams()
        self.subject = subject
        g = subject.garment
        self.garment_type = g.type
        if g.type not in ('skirt', 'shorts', 'none'):
            raise ValueError(f'KinematicGarment: garment.type: unknown type {g.type!r}')
        if g.type != 'none':
            for name in ('waist_height', 'length', 'waist_circumference', 'hem_circumference'):
                v = getattr(g, name)
                if not np.isfinite(v) or v <= 0:
                    raise ValueError(f'KinematicGarment: garment.{name}: expected a positive '
                                     f'number, got {v!r}')
        blocks, rest, home, top = self._build_blocks(subject)
        self.grid = self._topology(blocks, rest, home, top)
        self.faces = self._faces(blocks)
        self._step = np.radians(self.params.step_deg)
        g = self.grid
        ring = np.arange(len(g.edges)) < g.n_ring_edges
        lmin = np.where(ring, 0.0, g.rest_length * 0.99)
        lmax = g.rest_length * np.where(ring, 1.0 + self.params.stretch_tolerance, 1.01)
        self._limits = (lmin, lmax)

    # ----------------------------------------------------------------- grid construction
    def _build_blocks(self, subject):
        p = self.params
        g = subject.garment
        if g.type == 'none':
            return (), np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros(0, bool)
        V = np.asarray(subject.vertices, dtype=np.float64)
        F = np.asarray(subject.faces, dtype=np.int64)
        seg = np.asarray(subject.segment, dtype=np.int64)
        J = subject.joints
        zaxis = np.array([0.0, 0.0, 1.0])
        ex = np.array([1.0, 0.0, 0.0])
        ey = np.array([0.0, 1.0, 0.0])
        centre = np.array([J['pelvis'][0], J['pelvis'][1], g.waist_height])
        dl = g.length / (p.rings - 1)
        C = int(p.columns)
        th = p.thickness
        r_body = _section_radii(V, F, centre, zaxis, ex, C, 0.6)
        r_circle = np.full(C, g.waist_circumference / (2 * np.pi))
        if r_body is None:
            r_waist = r_circle
        else:
            r_waist = r_body + th
            per = _perimeter(r_waist)
            if per < g.waist_circumference:
                r_waist = r_waist * (g.waist_circumference / per)
        blocks, rest, home, top = [], [], [], []
        start = 0

        def add(name, segment, rings_xyz):
            nonlocal start
            R_, C_ = rings_xyz.shape[:2]
            blocks.append(GridBlock(name, segment, start, R_, C_))
            rest.append(rings_xyz.reshape(-1, 3))
            home.append(np.full(R_ * C_, segment, dtype=np.int64))
            t = np.zeros((R_, C_), dtype=bool)
            t[0] = True
            top.append(t.reshape(-1))
            start += R_ * C_

        crotch_z = _crotch_height(V, F, J)

        def fitted(t, z, r_lin):
            # A garment goes over the hips: no ring is smaller than the body section there
            # (above the crotch the section is the one loop of the pelvis).
            if z < crotch_z + 0.02:
                return r_lin
            sec = _section_radii(V, F, np.array([centre[0], centre[1], z]), zaxis, ex, C, 0.6)
            return r_lin if sec is None else np.maximum(r_lin, sec + th)

        if g.type == 'skirt':
            R = int(p.rings)
            r_hem = g.hem_circumference / (2 * np.pi)
            rings = []
            for i in range(R):
                t = i / (R - 1)
                z = g.waist_height - t * g.length
                r = (1 - t) * r_waist + t * r_hem if i == 0 else \
                    fitted(t, z, (1 - t) * r_waist + t * r_hem)
                rings.append(_ring_points(centre, ex, ey, -zaxis * (t * g.length), r))
            add('skirt', kin.PELVIS, np.stack(rings))
        else:
            crotch_z = min(crotch_z, g.waist_height - 2 * dl)
            above = np.array([centre[0], centre[1], crotch_z + 0.03])
            r_hip = _section_radii(V, F, above, zaxis, ex, C, 0.6)
            r_hip = r_waist if r_hip is None else np.maximum(r_hip + 2 * th, r_waist)
            h_p = g.waist_height - crotch_z
            R = max(2, int(round(h_p / dl)) + 1)
            rings = []
            for i in range(R):
                t = i / (R - 1)
                r = (1 - t) * r_waist + t * r_hip
                if 0 < i < R - 1:
                    r = fitted(t, g.waist_height - t * h_p, r)
                rings.append(_ring_points(centre, ex, ey, -zaxis * (t * h_p), r))
            add('pelvis', kin.PELVIS, np.stack(rings))
            z_open = g.waist_height - g.length
            for side, thigh, knee in (('left', kin.LEFT_THIGH, 'left_knee'),
                                      ('right', kin.RIGHT_THIGH, 'right_knee')):
                hip = np.asarray(J[f'{side}_hip'], dtype=np.float64)
                axis = hip - np.asarray(J[knee], dtype=np.float64)
                axis /= np.linalg.norm(axis)
                z_top = crotch_z
                z_bot = min(z_open, z_top - 2 * dl)
                # Points of the thigh axis at the heights of the top ring and the opening.
                top_c = hip + axis * ((z_top - hip[2]) / axis[2])
                bot_c = hip + axis * ((z_bot - hip[2]) / axis[2])
                e1 = ex - axis * (ex @ axis)
                e1 /= np.linalg.norm(e1)
                e2 = np.cross(axis, e1)
                Ct = int(p.leg_columns)
                ft = np.any(seg[F] == thigh, axis=1)
                r_top = _section_radii(V, F[ft], top_c, axis, e1, Ct, 0.2, inner=False) \
                    if np.any(ft) else None
                r_open = np.full(Ct, g.hem_circumference / (2 * np.pi))
                r_top = r_open if r_top is None else r_top + th
                L_leg = float(np.linalg.norm(top_c - bot_c))
                R = max(2, int(round(L_leg / dl)) + 1)
                rings = []
                for i in range(R):
                    t = i / (R - 1)
                    rings.append(_ring_points(top_c, e1, e2, (bot_c - top_c) * t,
                                              (1 - t) * r_top + t * r_open))
                add(f'{side}_leg', thigh, np.stack(rings))
        return (tuple(blocks), np.concatenate(rest), np.concatenate(home),
                np.concatenate(top))

    @staticmethod
    def _topology(blocks, rest, home, top):
        strings, ring_e, str_e = [], [], []
        maxR = max([b.rings for b in blocks], default=1)
        for b in blocks:
            for j in range(b.columns):
                s = np.full(maxR, -1, dtype=np.int64)
                s[:b.rings] = [b.index(i, j) for i in range(b.rings)]
                strings.append(s)
            for i in range(b.rings):
                for j in range(b.columns):
                    ring_e.append((b.index(i, j), b.index(i, j + 1)))
                    if i + 1 < b.rings:
                        str_e.append((b.index(i, j), b.index(i + 1, j)))
        strings = np.array(strings, dtype=np.int64).reshape(-1, maxR)
        edges = np.array(ring_e + str_e, dtype=np.int64).reshape(-1, 2)
        rest_length = np.linalg.norm(rest[edges[:, 1]] - rest[edges[:, 0]], axis=1) \
            if len(edges) else np.zeros(0)
        return GarmentGrid(blocks=blocks, strings=strings,
                           string_length=(strings >= 0).sum(axis=1).astype(np.int64),
                           edges=edges, rest_length=rest_length, n_ring_edges=len(ring_e),
                           rest_vertices=rest, home_segment=home, top=top)

    @staticmethod
    def _faces(blocks):
        faces = []
        for b in blocks:
            for i in range(b.rings - 1):
                for j in range(b.columns):
                    a, bb = b.index(i, j), b.index(i + 1, j)
                    c, d = b.index(i, j + 1), b.index(i + 1, j + 1)
                    faces.append((a, bb, d))
                    faces.append((a, d, c))
        return np.array(faces, dtype=np.int64).reshape(-1, 3)

    # ----------------------------------------------------------------------- states
    def _state(self, V, fixed, segment, T, distance=None):
        return ClothState(vertices=V, faces=self.faces, fixed=fixed, segment=segment,
                          rest_grid=self.grid, transforms=np.array(T, dtype=np.float64),
                          distance=distance)

    def rest_state(self, T):
        """Return the undraped garment as measured (tubes) moved with its home segments.

        Parameters
        ----------
        T : (7, 4, 4) float
            Segment transforms.

        Returns
        -------
        ClothState
        """
        g = self.grid
        V = kin.transform_points(np.asarray(T), g.rest_vertices, g.home_segment)
        return self._state(V, g.top.copy(), g.home_segment.copy(), T)

    def initial_state(self, T):
        """Return the garment at the start of the lowering, for segment transforms ``T``.

        The waistband (and the top rings of the legs of shorts) are fixed points on their
        segments.  Skirt strings (and those of the pelvis part of shorts) stick out
        horizontally from the waistband, so that draping lowers them onto the body from
        above; the legs of shorts are their cylinders transformed with the thighs.

        Parameters
        ----------
        T : (7, 4, 4) float

        Returns
        -------
        ClothState
        """
        state = self.rest_state(T)
        V = state.vertices
        g = self.grid
        R0 = np.asarray(T)[kin.PELVIS, :3, :3]
        for b in g.blocks:
            if b.segment != kin.PELVIS:
                continue
            idx = np.arange(b.start, b.start + b.size).reshape(b.rings, b.columns)
            rest = g.rest_vertices[idx]
            centre_axis = rest[0].mean(axis=0)
            u = (rest[0] - centre_axis) @ R0.T
            u[:, 2] = 0.0
            nu = np.linalg.norm(u, axis=1, keepdims=True)
            u = np.where(nu > 1e-9, u / np.maximum(nu, 1e-12), [1.0, 0.0, 0.0])
            step = np.linalg.norm(np.diff(rest, axis=0), axis=2)
            s = np.concatenate([np.zeros((1, b.columns)), np.cumsum(step, axis=0)])
            V[idx] = V[idx[0]][None] + s[:, :, None] * u[None]
        return state

    def carry(self, state, T_old, T_new, hang=True):
        """Move the particles with the motion of their segments from ``T_old`` to ``T_new``.

        Fixed points move rigidly with the segment they touch, and so do the free particles
        held between two fixed points of their string.  With ``hang`` a particle of a string's
        tail (below its lowest fixed point) keeps its world offset to that fixed point
        (gravity keeps a hanging string hanging while its fixed point moves); without it every
        particle moves rigidly with its segment.

        Parameters
        ----------
        state : ClothState
        T_old, T_new : (7, 4, 4) float
        hang : bool

        Returns
        -------
        ClothState
            A copy with ``transforms = T_new``.
        """
        T_old = np.asarray(T_old, dtype=np.float64)
        T_new = np.asarray(T_new, dtype=np.float64)
        M = T_new @ np.linalg.inv(T_old)
        out = state.copy()
        moved = kin.transform_points(M, state.vertices, state.segment)
        if hang and len(moved):
            piv = string_pivots(state.rest_grid, state.fixed)
            tail = _tails(state.rest_grid, state.fixed)
            moved[tail] = moved[piv[tail]] + (state.vertices[tail] - state.vertices[piv[tail]])
        out.vertices = moved
        out.transforms = T_new.copy()
        out.wind = None
        out.calm = None
        return out

    def _flare(self, V, fixed, sd):
        """Swing the hanging tails of the skirt strings outward to the hem flare (in place).

        The hem ring's perimeter falls short of ``hem_flare * hem_circumference`` by some
        length; the free tails share it: the tail of every string whose hem particle hangs free
        (below its lowest fixed point ``x``) is rotated rigidly about the horizontal axis
        through ``x`` perpendicular to the radial direction from the waistband centre (a
        zero-pitch twist as in the draping, equation 3) until its hem particle has moved
        outward by ``missing / (2 pi * free fraction)`` (at most ``max_flare_deg``).

        Parameters
        ----------
        V : (k, 3) float64
            Particle positions (world), modified.
        fixed : (k,) bool
        sd : (k,) float64
            Distance lower bounds; those of swung particles are kept (they move outward).
        """
        p = self.params
        g = self.grid
        b = g.blocks[0]
        idx = np.arange(b.start, b.start + b.size).reshape(b.rings, b.columns)
        centre = V[idx[0]].mean(axis=0)
        f = fixed[idx]                                   # (rings, columns)
        lowest = b.rings - 1 - np.argmax(f[::-1], axis=0)
        cols = np.nonzero(lowest < b.rings - 1)[0]
        if len(cols) == 0:
            return
        # The hem may widen until its perimeter reaches the flared measure: the free tails
        # share the missing length (a hem already stretched by raised thighs stays as it is).
        ring = V[idx[-1]]
        perimeter = float(np.sum(np.linalg.norm(ring - np.roll(ring, 1, axis=0), axis=1)))
        missing = p.hem_flare * self.subject.garment.hem_circumference - perimeter
        if missing <= 0:
            return
        widen = missing / (2 * np.pi * len(cols) / b.columns)
        piv = V[idx[lowest[cols], cols]]                 # (c, 3)
        hem = V[idx[-1, cols]]
        radial = piv - centre
        radial[:, 2] = 0.0
        nr = np.linalg.norm(radial, axis=1, keepdims=True)
        u = radial / np.maximum(nr, 1e-9)
        d = hem - piv
        du = np.sum(d * u, axis=1)
        L = np.hypot(du, d[:, 2])
        r_p = nr[:, 0]
        r_target = r_p + du + widen
        phi = np.arctan2(du, -d[:, 2])                  # 0: hanging straight down
        want = np.arcsin(np.clip((r_target - r_p) / np.maximum(L, 1e-9), -0.95, 0.95))
        alpha = np.clip(want - phi, 0.0, np.radians(p.max_flare_deg))
        down = np.array([0.0, 0.0, -1.0])
        axis = np.cross(down, u)                         # turns "down" toward u
        axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
        alpha[nr[:, 0] < 1e-6] = 0.0
        for k, c in enumerate(cols):
            if alpha[k] <= 1e-4:
                continue
            tail = idx[lowest[c] + 1:, c]
            R = kin.rodrigues(axis[k], float(alpha[k]))
            V[tail] = (V[tail] - piv[k]) @ R.T + piv[k]

    # ----------------------------------------------------------------------- draping
    def drape(self, T, body, previous=None, wind=None, iterations=None):
        """Drape the garment on the body posed with ``T``.

        Parameters
        ----------
        T : (7, 4, 4) float
            Segment transforms.
        body : BodySurface
            Posed to ``T`` here if it is not already.
        previous : ClothState, optional
            The last frame's state: warm start from it (its calm state when it carries wind),
            carried with the motion of each particle's segment, ``warm_iterations`` iterations.
            Without it a cold drape: ``iterations`` iterations from :meth:`initial_state`.
        wind : Wind, optional
            Applied after draping (:func:`clothmocap_tracker.wind.apply_wind`).
        iterations : int, optional
            Overrides the number of iterations.

        Returns
        -------
        ClothState
        """
        p = self.params
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (N_SEGMENTS, 4, 4):
            raise ValueError(f'KinematicGarment.drape: T: expected shape (7, 4, 4), '
                             f'got {T.shape}')
        if not np.array_equal(body.T, T):
            body.update(T)
        g = self.grid
        if previous is None:
            state = self.initial_state(T)
            n_it = p.iterations if iterations is None else int(iterations)
        else:
            base = previous.calm if previous.calm is not None else previous
            if base.vertices.shape != g.rest_vertices.shape:
                raise ValueError('KinematicGarment.drape: previous: state of another garment')
            state = self.carry(base, base.transforms, T)
            top = g.top
            state.vertices[top] = kin.transform_points(T, g.rest_vertices[top],
                                                       g.home_segment[top])
            state.segment[top] = g.home_segment[top]
            n_it = p.warm_iterations if iterations is None else int(iterations)
        if g.n_particles == 0:
            state.distance = np.zeros(0)
            return state
        V = np.ascontiguousarray(state.vertices)
        fixed = np.ascontiguousarray(g.top.copy())
        seg = np.ascontiguousarray(state.segment.astype(np.int64))
        sd = np.empty(len(V))
        args = body.kernel_args()
        _contact_pass(V, fixed, seg, sd, g.top, p.contact_threshold, p.thickness, *args)
        _drape_kernel(V, fixed, seg, sd, g.strings, g.string_length, n_it, self._step,
                      p.contact_threshold, p.thickness, p.release, *args)
        lmin, lmax = self._limits
        self.last_stretch = _reconstrain(V, fixed, sd, g.edges, lmin, lmax, p.reconstrain_sweeps,
                                         p.reconstrain_max_move, p.thickness, *args)
        # Particles the re-constraining laid onto the body touch it: fixed points.
        _contact_pass(V, fixed, seg, sd, g.top, p.contact_threshold, p.thickness, *args)
        _hang_segments(fixed, seg, g.strings, g.string_length)
        if p.hem_flare > 0 and self.garment_type == 'skirt':
            self._flare(V, fixed, sd)
        state = self._state(V, fixed, seg, T, sd)
        if wind is not None:
            from .wind import apply_wind
            state = apply_wind(state, wind, body)
        return state


# --------------------------------------------------------------------------- kernels
@numba.njit(cache=True, fastmath=True, nogil=True)
def _swing(px, py, pz, xx, xy, xz, step, cos_step, sin_step):
    """Rotate p about the joint through fixed point x by the draping step toward hanging.

    The joint axis is the horizontal direction from x to p turned by 90 degrees about the
    vertical, ``n = z x u``; rotating by ``alpha`` moves p down in its vertical plane through
    x.  The step is clamped at the vertical below x, where the swing comes to rest.
    ``cos_step, sin_step`` are ``cos(step), sin(step)`` (the common case, computed once).
    """
    dx, dy, dz = px - xx, py - xy, pz - xz
    a = np.sqrt(dx * dx + dy * dy)
    if a < 1e-9:
        return False, px, py, pz
    phi = np.arctan2(a, -dz)
    if step <= phi:
        if step < 1e-9:
            return False, px, py, pz
        ca, sa = cos_step, sin_step
    else:
        if phi < 1e-9:
            return False, px, py, pz
        ca, sa = np.cos(phi), np.sin(phi)
    a2 = a * ca + dz * sa
    b2 = dz * ca - a * sa
    f = a2 / a
    return True, xx + dx * f, xy + dy * f, xz + b2


@numba.njit(cache=True, nogil=True)
def _contact_pass(V, fixed, seg, sd, top, threshold, thickness,
                  R, t, origins, dims, offsets, data, h, present, depth):
    """Fix every particle closer than threshold; push it out to thickness.

    The push follows the surface normal, repeated (up to four times) where the distance
    field bends (creases between segments).  Attached particles are pushed out too but are
    fixed points anyway.
    """
    for i in range(V.shape[0]):
        d, nx, ny, nz, s = sdf_point(V[i, 0], V[i, 1], V[i, 2], R, t, origins, dims,
                                     offsets, data, h, present, depth)
        pushed = d < thickness
        for _ in range(4):
            if d >= thickness - 1e-4:
                break
            k = thickness - d
            V[i, 0] += k * nx
            V[i, 1] += k * ny
            V[i, 2] += k * nz
            d, nx, ny, nz, s2 = sdf_point(V[i, 0], V[i, 1], V[i, 2], R, t, origins, dims,
                                          offsets, data, h, present, depth)
        sd[i] = d
        if top[i]:
            fixed[i] = True
        elif pushed or d < threshold:
            fixed[i] = True
            seg[i] = s


@numba.njit(cache=True, nogil=True)
def _drape_kernel(V, fixed, seg, sd, strings, string_length, iterations, step, threshold,
                  thickness, release, R, t, origins, dims, offsets, data, h, present, depth):
    """Run the draping iterations in place (see the module docstring).

    ``sd`` holds a lower bound of every particle's distance to the body (exact after a
    query); it is updated in place.
    """
    n_str = strings.shape[0]
    cs, ss = np.cos(step), np.sin(step)
    for _ in range(iterations):
        moved = 0
        for c in range(n_str):
            n = string_length[c]
            L = n - 1
            while L > 0 and not fixed[strings[c, L]]:
                L -= 1
            if release and L > 0:
                iL = strings[c, L]
                A = L - 1
                while A > 0 and not fixed[strings[c, A]]:
                    A -= 1
                iA = strings[c, A]
                ok, qx, qy, qz = _swing(V[iL, 0], V[iL, 1], V[iL, 2],
                                        V[iA, 0], V[iA, 1], V[iA, 2], step, cs, ss)
                if ok:
                    d2 = sdf_point(qx, qy, qz, R, t, origins, dims, offsets, data, h,
                                   present, depth)[0]
                    if d2 > sd[iL] + 1e-6:
                        fixed[iL] = False
                        L = A
                        moved += 1
            if L == n - 1:
                continue
            ip = strings[c, L]
            xx, xy, xz = V[ip, 0], V[ip, 1], V[ip, 2]
            for r in range(L + 1, n):
                i = strings[c, r]
                ok, qx, qy, qz = _swing(V[i, 0], V[i, 1], V[i, 2], xx, xy, xz, step, cs, ss)
                if not ok:
                    continue
                moved += 1
                # The distance is 1-Lipschitz: skip the query while the particle cannot
                # have come within the threshold since its last query.
                mx, my, mz = qx - V[i, 0], qy - V[i, 1], qz - V[i, 2]
                sd[i] -= np.sqrt(mx * mx + my * my + mz * mz)
                if sd[i] >= threshold:
                    V[i, 0] = qx
                    V[i, 1] = qy
                    V[i, 2] = qz
                    continue
                d, nx, ny, nz, s = sdf_point(qx, qy, qz, R, t, origins, dims, offsets, data,
                                             h, present, depth)
                if d < threshold:
                    fixed[i] = True
                    seg[i] = s
                    if d < thickness:
                        k = thickness - d
                        qx += k * nx
                        qy += k * ny
                        qz += k * nz
                        d = thickness
                V[i, 0] = qx
                V[i, 1] = qy
                V[i, 2] = qz
                sd[i] = d
        if moved == 0:
            break


@numba.njit(cache=True, nogil=True)
def _reconstrain(V, fixed, sd, edges, lmin, lmax, sweeps, max_move, thickness,
                 R, t, origins, dims, offsets, data, h, present, depth):
    """Re-constrain edges with a free end into ``[lmin, lmax]`` (Gauss-Seidel sweeps).

    Ring edges may shorten (``lmin = 0``) but not stretch beyond the tolerance; string edges
    keep their length, as the rotations of the draping do.

    A correction moves a particle at most ``max_move`` per sweep, and after every sweep the
    free particles that entered the body are pushed out to ``thickness``, so that the cloth
    slides around a limb rather than tunnelling through it.  Returns the largest remaining
    relative stretch of an edge with a free end.
    """
    worst = 0.0
    moved = np.zeros(V.shape[0], dtype=np.bool_)
    P0 = V.copy()
    for _ in range(sweeps):
        worst = 0.0
        for e in range(edges.shape[0]):
            a, b = edges[e, 0], edges[e, 1]
            fa, fb = fixed[a], fixed[b]
            if fa and fb:
                continue
            dx = V[b, 0] - V[a, 0]
            dy = V[b, 1] - V[a, 1]
            dz = V[b, 2] - V[a, 2]
            L = np.sqrt(dx * dx + dy * dy + dz * dz)
            if L > lmax[e]:
                worst = max(worst, L / lmax[e] - 1.0)
                k = min(L - lmax[e], 2.0 * max_move) / L
            elif L < lmin[e] and L > 1e-12:
                worst = max(worst, 1.0 - L / lmin[e])
                k = max(L - lmin[e], -2.0 * max_move) / L
            else:
                continue
            if fa:
                k = min(max(k, -max_move / L), max_move / L)
                V[b, 0] -= k * dx
                V[b, 1] -= k * dy
                V[b, 2] -= k * dz
                moved[b] = True
            elif fb:
                k = min(max(k, -max_move / L), max_move / L)
                V[a, 0] += k * dx
                V[a, 1] += k * dy
                V[a, 2] += k * dz
                moved[a] = True
            else:
                k *= 0.5
                V[a, 0] += k * dx
                V[a, 1] += k * dy
                V[a, 2] += k * dz
                V[b, 0] -= k * dx
                V[b, 1] -= k * dy
                V[b, 2] -= k * dz
                moved[a] = True
                moved[b] = True
        for i in range(V.shape[0]):
            if not moved[i]:
                continue
            moved[i] = False
            mx, my, mz = V[i, 0] - P0[i, 0], V[i, 1] - P0[i, 1], V[i, 2] - P0[i, 2]
            bound = sd[i] - np.sqrt(mx * mx + my * my + mz * mz)
            if bound >= thickness:
                continue
            d, nx, ny, nz, s = sdf_point(V[i, 0], V[i, 1], V[i, 2], R, t, origins, dims,
                                         offsets, data, h, present, depth)
            if d < thickness:
                k = thickness - d
                V[i, 0] += k * nx
                V[i, 1] += k * ny
                V[i, 2] += k * nz
                d = thickness
            sd[i] = d
            P0[i, 0] = V[i, 0]
            P0[i, 1] = V[i, 1]
            P0[i, 2] = V[i, 2]
        if worst < 1e-3:
            break
    # Keep sd a lower bound of the distance of the particles moved since their last query.
    for i in range(V.shape[0]):
        mx, my, mz = V[i, 0] - P0[i, 0], V[i, 1] - P0[i, 1], V[i, 2] - P0[i, 2]
        m2 = mx * mx + my * my + mz * mz
        if m2 > 0.0:
            sd[i] -= np.sqrt(m2)
    return worst


@numba.njit(cache=True, nogil=True)
def _hang_segments(fixed, seg, strings, string_length):
    """Give every free particle the segment of the fixed point above it on its string."""
    for c in range(strings.shape[0]):
        s = seg[strings[c, 0]]
        for r in range(string_length[c]):
            i = strings[c, r]
            if fixed[i]:
                s = seg[i]
            else:
                seg[i] = s
