"""Physically simulated garments: XPBD particle cloth on the moving body.

The garment is a particle grid with point masses from the fabric's area density.  Distance
constraints model stretch (grid edges), shear (quad diagonals) and bending (edges skipping one
particle), each with its XPBD compliance; gravity, aerodynamic drag and lift from a time-varying
wind act on every triangle; the waistband particles are attached to the pelvis (kinematic);
particles collide with the posed body, represented by spheres fitted to the subject's mesh per
segment (moving with the segment transforms, interpolated over the sub-steps), and with the
floor, with friction.  Integration is sub-stepped XPBD (Macklin et al. 2016, "XPBD:
position-based simulation of compliant constrained dynamics"; Macklin et al. 2019, "Small
steps in physics simulation").

This is deliberately not the tracker's kinematic draping: the garment has mass, inertia and
its own state from frame to frame.

- Skirt: a conical frustum of ``rings x around`` particles from the waistband (fitted to the
  body's cross-section at ``waist_height``) down to the hem (``hem_circumference``).
- Shorts: a two-leg tube: rings from the waistband to the crotch, where each half of the ring,
  closed by a seam shared by both legs, continues as a leg tube down to the leg opening.
"""

from dataclasses import dataclass
import math

import numba
import numpy as np

from clothmocap_core import kinematics as kin


@dataclass
class ClothParams:
    """Material and solver parameters (SI units)."""

    density: float = 0.18          # kg / m^2
    stretch_compliance: float = 1e-7   # m / N (XPBD alpha)
    shear_compliance: float = 2e-6
    bend_compliance: float = 2e-4
    damping: float = 0.4           # 1/s, velocity damping
    friction: float = 0.3
    thickness: float = 0.008       # m, collision margin
    substeps: int = 10
    iterations: int = 6
    wind_speed: float = 0.8        # m/s, mean
    wind_gust: float = 0.6         # relative gust amplitude
    drag: float = 1.2              # drag coefficient
    spacing: float = 0.03          # m, target particle spacing

    @classmethod
    def for_garment(cls, gtype, overrides=None):
        """Return the defaults for ``skirt`` (light, flowing) or ``shorts`` (stiffer)."""
        p = cls()
        if gtype == 'shorts':
            p.density = 0.30
            p.bend_compliance = 2e-5
            p.shear_compliance = 5e-7
            p.wind_speed = 0.6
        for k, v in (overrides or {}).items():
            if not hasattr(p, k):
                raise KeyError(k)
            setattr(p, k, type(getattr(p, k))(v))
        return p


# ---------------------------------------------------------------------------------------------
# collision proxy: spheres fitted to the body per segment

def fit_collision_spheres(subject, spacing=0.025):
    """Fit spheres to the subject's mesh, per segment, in the rest pose.

    Legs: slices across the hip -> knee -> ankle axes (and the foot's long axis), one sphere
    per slice at the slice centroid with the 40th percentile of the radial distances.  Pelvis:
    horizontal slices whose elliptic cross-section is covered by a row of spheres along y.

    Returns
    -------
    centres : (k, 3) float64
        Rest-pose centres, model frame.
    radii : (k,) float64
    segment : (k,) int64
    """
    V, seg, J = subject.vertices, subject.segment, subject.joints
    C, R, S = [], [], []
    for side in ('left', 'right'):
        segs = [getattr(kin, f'{side.upper()}_THIGH'), getattr(kin, f'{side.upper()}_SHANK'),
                getattr(kin, f'{side.upper()}_FOOT')]
        axes = [(J[f'{side}_hip'], J[f'{side}_knee']), (J[f'{side}_knee'], J[f'{side}_ankle'])]
        foot = V[seg == segs[2]]
        if len(foot):
            toe = foot[np.argmax(foot[:, 0])]
            heel = foot[np.argmin(foot[:, 0])]
            zf = max(0.5 * J[f'{side}_ankle'][2], 0.03)
            axes.append((np.array([heel[0], J[f'{side}_ankle'][1], zf]),
                         np.array([toe[0], J[f'{side}_ankle'][1], zf])))
        for s, (a, b) in zip(segs, axes):
            P = V[seg == s]
            if len(P) < 4:
                continue
            d = b - a
            L = np.linalg.norm(d)
            d = d / L
            t = (P - a) @ d
            n = max(int(L / spacing), 2)
            edges = np.linspace(t.min(), t.max(), n + 1)
            for k in range(n):
                sl = P[(t >= edges[k]) & (t <= edges[k + 1])]
                if len(sl) < 3:
                    continue
                # bounding-box centre of the slice (a D-shaped slice at the crotch would pull
                # the centroid sideways), then the 40th percentile of the radial distances
                c = sl.mean(axis=0)
                r = sl - c
                r = r - np.outer(r @ d, d)
                lo_, hi_ = np.min(r, axis=0), np.max(r, axis=0)
                c = c + 0.5 * (lo_ + hi_)
                r = sl - c
                r = r - np.outer(r @ d, d)
                rad = float(np.percentile(np.linalg.norm(r, axis=1), 40))
                if s == segs[2]:  # the foot: a flattened tube, use the smaller extent
                    rad = min(rad, 0.5 * np.ptp(sl[:, 2]) + 0.005)
                C.append(c)
                R.append(max(rad, 0.01))
                S.append(s)
    P = V[seg == kin.PELVIS]
    z0, z1 = P[:, 2].min(), P[:, 2].max()
    for z in np.arange(z0 + 0.01, z1, spacing):
        sl = P[np.abs(P[:, 2] - z) < spacing / 2]
        if len(sl) < 6:
            continue
        xc, yc = 0.5 * (sl[:, 0].min() + sl[:, 0].max()), 0.5 * (sl[:, 1].min() + sl[:, 1].max())
        B = 0.5 * np.ptp(sl[:, 0]) * 0.95
        A = 0.5 * np.ptp(sl[:, 1]) * 0.95
        if A >= B:
            m = max(int(math.ceil((A - B) / (0.5 * B))) + 1, 1)
            for y in np.linspace(yc - (A - B), yc + (A - B), m):
                C.append([xc, y, z])
                R.append(B)
                S.append(kin.PELVIS)
        else:
            m = max(int(math.ceil((B - A) / (0.5 * A))) + 1, 1)
            for x in np.linspace(xc - (B - A), xc + (B - A), m):
                C.append([x, yc, z])
                R.append(A)
                S.append(kin.PELVIS)
    return np.asarray(C, dtype=np.float64), np.asarray(R), np.asarray(S, dtype=np.int64)


def _section_radius(subject, z, centre, angles, band=0.015):
    """Return the body's radial extent at height ``z`` in the directions ``angles`` (rad).

    Parameters
    ----------
    centre : (2,) float
    angles : (n,) float

    Returns
    -------
    (n,) float64
    """
    V = subject.vertices
    sl = V[np.abs(V[:, 2] - z) < band]
    d = sl[:, :2] - centre
    ang = np.arctan2(d[:, 1], d[:, 0])
    r = np.hypot(d[:, 0], d[:, 1])
    out = np.zeros(len(angles))
    for i, a in enumerate(angles):
        da = np.abs((ang - a + np.pi) % (2 * np.pi) - np.pi)
        near = da < 0.25
        out[i] = r[near].max() if np.any(near) else (r.max() if len(r) else 0.1)
    # smooth around the ring
    k = np.array([0.25, 0.5, 0.25])
    return np.convolve(np.concatenate([out[-1:], out, out[:1]]), k, mode='valid')


# ---------------------------------------------------------------------------------------------
# garment meshes

@dataclass
class GarmentMesh:
    """Rest geometry and topology of a garment.

    Attributes
    ----------
    X : (n, 3) float64
        Initial particle positions, model frame (rest pose of the body).
    faces : (m, 3) int64
    uv : (n, 2) float64
        Texture coordinates in metres (around, down).
    pinned : (n,) bool
        Waistband particles attached to the pelvis.
    rest : (n, 3) float64 or None
        Rest shape used for the constraint rest lengths (default ``X``).
    grid : list of (n_rings, n_around) int arrays
        Particle index grids (rings of a tube), for the constraints.
    """

    X: np.ndarray
    faces: np.ndarray
    uv: np.ndarray
    pinned: np.ndarray
    rest: np.ndarray
    grid: list


def _tube_faces(grid):
    F = []
    nr, na = grid.shape
    for r in range(nr - 1):
        for j in range(na):
            j1 = (j + 1) % na
            a, b, c, d = grid[r, j], grid[r + 1, j], grid[r + 1, j1], grid[r, j1]
            F.append((a, b, c))
            F.append((a, c, d))
    return F


def skirt_mesh(subject, garment, spacing=0.03):
    """Build the skirt: a conical frustum hanging from a waistband fitted to the body.

    Returns
    -------
    GarmentMesh
    """
    zw = garment.waist_height
    L = garment.length
    rw = garment.waist_circumference / (2 * np.pi)
    rh = garment.hem_circumference / (2 * np.pi)
    n_around = int(np.clip(round(garment.hem_circumference / spacing / 4) * 4, 32, 72))
    n_rings = max(int(round(L / spacing)) + 1, 6)
    V = subject.vertices
    band = V[np.abs(V[:, 2] - zw) < 0.015]
    centre = np.array([0.5 * (band[:, 0].min() + band[:, 0].max()), 0.0])
    phi = 2 * np.pi * np.arange(n_around) / n_around
    u = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    r_body_w = _section_radius(subject, zw, centre, phi) + 0.006
    # rest shape: the waistband follows the body section, below it a frustum flaring to the
    # hem circle
    r_band = r_body_w
    X = np.zeros((n_rings, n_around, 3))
    rest = np.zeros_like(X)
    grid = np.arange(n_rings * n_around).reshape(n_rings, n_around)
    s = np.linspace(0.0, 1.0, n_rings)
    drop = np.sqrt(np.maximum(L ** 2 - (rh - rw) ** 2, 1e-4))
    for k in range(n_rings):
        z = zw - s[k] * drop
        r_rest = (1 - s[k]) * r_band + s[k] * rh
        if k > 0:  # the pattern follows the hips with some ease, then flares
            r_rest = np.maximum(r_rest, _section_radius(subject, z, centre, phi) + 0.015)
        rest[k, :, :2] = centre + r_rest[:, None] * u
        rest[k, :, 2] = z
    X[:] = rest
    uv = np.zeros((n_rings, n_around, 2))
    uv[..., 0] = phi[None, :] * (0.5 * (rw + rh))
    uv[..., 1] = s[:, None] * L
    pinned = np.zeros((n_rings, n_around), dtype=bool)
    pinned[0] = True
    return GarmentMesh(X=X.reshape(-1, 3), faces=np.asarray(_tube_faces(grid), dtype=np.int64),
                       uv=uv.reshape(-1, 2), pinned=pinned.ravel(), rest=rest.reshape(-1, 3),
                       grid=[grid])


def shorts_mesh(subject, garment, spacing=0.03):
    """Build the shorts: waistband, seat rings down to the crotch, then two leg tubes.

    Returns
    -------
    GarmentMesh
    """
    J = subject.joints
    zw = garment.waist_height
    hip_z = 0.5 * (J['left_hip'][2] + J['right_hip'][2])
    hy = 0.5 * (J['left_hip'][1] - J['right_hip'][1])
    z_crotch = hip_z - 0.07
    z_open = zw - garment.length
    if z_open > z_crotch - 0.04:
        z_open = z_crotch - 0.04
    N = 48
    M = N // 2
    K = 7
    V = subject.vertices
    band = V[np.abs(V[:, 2] - zw) < 0.015]
    centre = np.array([0.5 * (band[:, 0].min() + band[:, 0].max()), 0.0])
    phi = 2 * np.pi * np.arange(N) / N
    u = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    n_seat = max(int(round((zw - z_crotch) / spacing)) + 1, 3)
    zs = np.linspace(zw, z_crotch, n_seat)
    pts = []
    uvs = []
    rings = []
    for k, z in enumerate(zs):
        rb = _section_radius(subject, z, centre, phi) + (0.006 if k == 0 else 0.025)
        if k > 0:
            rb = rb * (1.0 + 0.04 * k / n_seat)
        rings.append(np.arange(len(pts), len(pts) + N))
        pts.extend(np.column_stack([centre + rb[:, None] * u, np.full(N, z)]))
        uvs.extend(np.column_stack([phi * 0.16, np.full(N, zw - z)]))
    crotch = rings[-1]
    P = np.asarray(pts)
    Bc = 0.5 * np.ptp(P[crotch][:, 0])
    xc = float(P[crotch][:, 0].mean())
    seam = np.arange(len(pts), len(pts) + K)
    for i in range(1, K + 1):
        pts.append([xc - Bc + 2 * Bc * i / (K + 1), 0.0, z_crotch])
        uvs.append([0.0, zw - z_crotch])
    grids = [np.asarray(rings)]
    faces = _tube_faces(np.asarray(rings))
    r_open = garment.hem_circumference / (2 * np.pi)
    n_leg = max(int(round((z_crotch - z_open) / spacing)), 2)
    for side, ring0 in (('left', np.concatenate([crotch[:M + 1], seam])),
                        ('right', np.concatenate([crotch[M:], crotch[:1], seam[::-1]]))):
        sy = 1.0 if side == 'left' else -1.0
        P = np.asarray(pts)
        P0 = P[ring0]
        c0 = P0[:, :2].mean(axis=0)
        d = P0[:, :2] - c0
        psi = np.arctan2(d[:, 1], d[:, 0])
        uu = np.stack([np.cos(psi), np.sin(psi)], axis=1)
        leg_c = np.array([centre[0], sy * hy])
        rows = [ring0]
        for k in range(1, n_leg + 1):
            s = k / n_leg
            z = z_crotch - s * (z_crotch - z_open)
            b = min(1.0, s * 2.5)
            b = b * b * (3 - 2 * b)
            circ = leg_c + r_open * uu
            xy = (1 - b) * (P0[:, :2] + (leg_c - c0) * b) + b * circ
            rows.append(np.arange(len(pts), len(pts) + len(ring0)))
            pts.extend(np.column_stack([xy, np.full(len(ring0), z)]))
            uvs.extend(np.column_stack([psi * r_open, np.full(len(ring0), zw - z)]))
        g = np.asarray(rows)
        grids.append(g)
        faces += _tube_faces(g)
    X = np.asarray(pts, dtype=np.float64)
    pinned = np.zeros(len(X), dtype=bool)
    pinned[rings[0]] = True
    # the back rise is longer than the front (room to flex the hips): in the rest shape the
    # back of the garment is 30 % longer from the waistband down
    rest = X.copy()
    back = np.clip(-(X[:, 0] - centre[0]) / 0.1, 0.0, 1.0)
    rest[:, 2] = zw - (zw - X[:, 2]) * (1.0 + 0.3 * back)
    return GarmentMesh(X=X, faces=np.asarray(faces, dtype=np.int64), uv=np.asarray(uvs),
                       pinned=pinned, rest=rest, grid=grids)


def _constraints(gm, params):
    """Return the distance constraints (i, j), rest lengths and compliances of a garment."""
    pairs, comp = [], []
    for g in gm.grid:
        nr, na = g.shape
        for r in range(nr):
            for j in range(na):
                j1, j2 = (j + 1) % na, (j + 2) % na
                pairs.append((g[r, j], g[r, j1]))
                comp.append(params.stretch_compliance)
                pairs.append((g[r, j], g[r, j2]))
                comp.append(params.bend_compliance)
                if r + 1 < nr:
                    pairs.append((g[r, j], g[r + 1, j]))
                    comp.append(params.stretch_compliance)
                    pairs.append((g[r, j], g[r + 1, j1]))
                    comp.append(params.shear_compliance)
                    pairs.append((g[r, j1], g[r + 1, j]))
                    comp.append(params.shear_compliance)
                if r + 2 < nr:
                    pairs.append((g[r, j], g[r + 2, j]))
                    comp.append(params.bend_compliance)
    pairs = np.asarray(pairs, dtype=np.int64)
    # drop duplicates (the crotch seam is shared) and degenerate pairs
    key = np.sort(pairs, axis=1)
    _, first = np.unique(key[:, 0] * (len(gm.X) + 1) + key[:, 1], return_index=True)
    first = np.sort(first)
    pairs = pairs[first]
    comp = np.asarray(comp)[first]
    ok = pairs[:, 0] != pairs[:, 1]
    pairs, comp = pairs[ok], comp[ok]
    rest = np.linalg.norm(gm.rest[pairs[:, 0]] - gm.rest[pairs[:, 1]], axis=1)
    return pairs, rest, comp


@numba.njit(cache=True, nogil=True)
def _collide(x, xp, w, sph0, sph1, rad, a1, substeps, friction, thickness):
    """Push particles out of the moving body spheres and above the floor (friction on contact)."""
    n = x.shape[0]
    for i in range(n):
        if w[i] == 0.0:
            continue
        for q in range(rad.shape[0]):
            cx = (1 - a1) * sph0[q, 0] + a1 * sph1[q, 0]
            cy = (1 - a1) * sph0[q, 1] + a1 * sph1[q, 1]
            cz = (1 - a1) * sph0[q, 2] + a1 * sph1[q, 2]
            dx = x[i, 0] - cx
            dy = x[i, 1] - cy
            dz = x[i, 2] - cz
            r = rad[q] + thickness
            d2 = dx * dx + dy * dy + dz * dz
            if d2 < r * r:
                d = math.sqrt(d2) + 1e-12
                pen = r - d
                nx, ny, nz = dx / d, dy / d, dz / d
                x[i, 0] += pen * nx
                x[i, 1] += pen * ny
                x[i, 2] += pen * nz
                if friction > 0.0:
                    # damp the tangential motion relative to the sphere over this sub-step
                    mx = x[i, 0] - xp[i, 0] - (sph1[q, 0] - sph0[q, 0]) / substeps
                    my = x[i, 1] - xp[i, 1] - (sph1[q, 1] - sph0[q, 1]) / substeps
                    mz = x[i, 2] - xp[i, 2] - (sph1[q, 2] - sph0[q, 2]) / substeps
                    mn = mx * nx + my * ny + mz * nz
                    x[i, 0] -= friction * (mx - mn * nx)
                    x[i, 1] -= friction * (my - mn * ny)
                    x[i, 2] -= friction * (mz - mn * nz)
        if x[i, 2] < thickness:
            x[i, 2] = thickness
            if friction > 0.0:
                x[i, 0] -= friction * (x[i, 0] - xp[i, 0])
                x[i, 1] -= friction * (x[i, 1] - xp[i, 1])


@numba.njit(cache=True, nogil=True)
def _xpbd_steps(x, v, w, pin_idx, pin0, pin1, pairs, rest, comp, sph0, sph1, rad, ext_acc,
                dt, substeps, iterations, damping, friction, thickness):
    n = x.shape[0]
    h = dt / substeps
    xp = np.empty_like(x)
    lam = np.zeros(pairs.shape[0])
    g = -9.81
    for s in range(substeps):
        a1 = (s + 1.0) / substeps
        # predict
        for i in range(n):
            xp[i, 0] = x[i, 0]
            xp[i, 1] = x[i, 1]
            xp[i, 2] = x[i, 2]
            if w[i] > 0:
                v[i, 0] += h * ext_acc[i, 0]
                v[i, 1] += h * ext_acc[i, 1]
                v[i, 2] += h * (ext_acc[i, 2] + g)
                x[i, 0] += h * v[i, 0]
                x[i, 1] += h * v[i, 1]
                x[i, 2] += h * v[i, 2]
        for k in range(pin_idx.shape[0]):
            i = pin_idx[k]
            for c in range(3):
                x[i, c] = (1 - a1) * pin0[k, c] + a1 * pin1[k, c]
        for k in range(lam.shape[0]):
            lam[k] = 0.0
        for it in range(iterations):
            for k in range(pairs.shape[0]):
                i, j = pairs[k, 0], pairs[k, 1]
                wsum = w[i] + w[j]
                if wsum == 0.0:
                    continue
                dx = x[i, 0] - x[j, 0]
                dy = x[i, 1] - x[j, 1]
                dz = x[i, 2] - x[j, 2]
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                if d < 1e-9:
                    continue
                C = d - rest[k]
                at = comp[k] / (h * h)
                dl = (-C - at * lam[k]) / (wsum + at)
                lam[k] += dl
                dx /= d
                dy /= d
                dz /= d
                x[i, 0] += w[i] * dl * dx
                x[i, 1] += w[i] * dl * dy
                x[i, 2] += w[i] * dl * dz
                x[j, 0] -= w[j] * dl * dx
                x[j, 1] -= w[j] * dl * dy
                x[j, 2] -= w[j] * dl * dz
            # collisions inside the solver loop, so that the fabric can slide over the body
            # while its constraints are satisfied; friction only in the final pass
            _collide(x, xp, w, sph0, sph1, rad, a1, substeps, friction if it == iterations - 1
                     else 0.0, thickness)
        # velocities
        damp = max(0.0, 1.0 - damping * h)
        for i in range(n):
            for c in range(3):
                v[i, c] = (x[i, c] - xp[i, c]) / h * damp


class GarmentSim:
    """A simulated garment on a subject.

    Parameters
    ----------
    subject : clothmocap_core.subject.Subject
        With ``subject.garment`` of type ``skirt`` or ``shorts``.
    params : ClothParams, optional
    seed : int
        Seeds the wind.
    """

    def __init__(self, subject, params=None, seed=0):
        g = subject.garment
        self.subject = subject
        self.params = params or ClothParams.for_garment(g.type)
        p = self.params
        if g.type == 'skirt':
            self.mesh = skirt_mesh(subject, g, p.spacing)
        elif g.type == 'shorts':
            self.mesh = shorts_mesh(subject, g, p.spacing)
        else:
            raise ValueError(f'no garment to simulate: {g.type!r}')
        gm = self.mesh
        self.faces = gm.faces
        self.uv = gm.uv
        self.n = len(gm.X)
        self.pairs, self.rest, self.comp = _constraints(gm, p)
        # lumped masses from the triangle areas of the rest shape
        A = 0.5 * np.linalg.norm(np.cross(gm.rest[gm.faces[:, 1]] - gm.rest[gm.faces[:, 0]],
                                          gm.rest[gm.faces[:, 2]] - gm.rest[gm.faces[:, 0]]),
                                 axis=1)
        mass = np.zeros(self.n)
        for k in range(3):
            mass += np.bincount(gm.faces[:, k], weights=A / 3.0, minlength=self.n)
        mass = np.maximum(mass * p.density, 1e-6)
        self.mass = mass
        self.w = np.where(gm.pinned, 0.0, 1.0 / mass)
        self.pin_idx = np.flatnonzero(gm.pinned)
        self.pin_rest = gm.X[self.pin_idx]
        self.spheres, self.radii, self.sph_seg = fit_collision_spheres(subject)
        rng = np.random.default_rng(seed + 271828)
        self.wind_dir0 = rng.uniform(0, 2 * np.pi)
        self.wind_phase = rng.uniform(0, 2 * np.pi, 4)
        self.x = None
        self.v = None
        self._prev = None

    def wind(self, t):
        """Return the wind velocity (3,) m/s at time ``t`` s (gusty, slowly turning)."""
        p = self.params
        ph = self.wind_phase
        speed = p.wind_speed * max(0.0, 1.0 + p.wind_gust * (0.6 * math.sin(2 * np.pi * t / 3.1
                                                                            + ph[0])
                                                             + 0.4 * math.sin(2 * np.pi * t / 1.3
                                                                              + ph[1])))
        a = self.wind_dir0 + 0.6 * math.sin(2 * np.pi * t / 7.0 + ph[2])
        return np.array([speed * math.cos(a), speed * math.sin(a),
                         0.1 * speed * math.sin(2 * np.pi * t / 2.3 + ph[3])])

    def _kinematic(self, M_root, theta):
        T = self.subject.transforms(M_root, theta)
        pins = kin.transform_points(T[kin.PELVIS], self.pin_rest)
        sph = kin.transform_points(T, self.spheres, self.sph_seg)
        return pins, sph

    def _aero(self, t):
        """Per-particle aerodynamic acceleration (drag and lift on each triangle), (n, 3)."""
        x, v, F = self.x, self.v, self.faces
        e1 = x[F[:, 1]] - x[F[:, 0]]
        e2 = x[F[:, 2]] - x[F[:, 0]]
        nrm = np.cross(e1, e2)
        area2 = np.linalg.norm(nrm, axis=1) + 1e-12
        nrm /= area2[:, None]
        vt = (v[F[:, 0]] + v[F[:, 1]] + v[F[:, 2]]) / 3.0
        rel = self.wind(t)[None, :] - vt
        vn = np.sum(rel * nrm, axis=1)
        # pressure force on the triangle: 0.5 rho Cd A |vn| vn n
        f = (0.5 * 1.2 * self.params.drag * 0.5 * area2 * np.abs(vn) * vn)[:, None] * nrm
        force = np.zeros_like(x)
        for k in range(3):
            for c in range(3):
                force[:, c] += np.bincount(F[:, k], weights=f[:, c] / 3.0, minlength=self.n)
        return force / self.mass[:, None]

    def reset(self, M_root, theta, settle=1.5, dt=1 / 50):
        """Place the garment on the body in pose ``(M_root, theta)`` and let it settle."""
        X0 = kin.transform_points(M_root, self.mesh.X)
        self.x = X0.copy()
        self.v = np.zeros_like(self.x)
        pins, sph = self._kinematic(M_root, theta)
        self._prev = (pins, sph)
        steps = int(round(settle / dt))
        for i in range(steps):
            self._advance(pins, sph, dt, -settle + i * dt, wind_scale=min(1.0, i / steps * 2))
        return self.x.copy()

    def _advance(self, pins, sph, dt, t, wind_scale=1.0):
        p = self.params
        pins0, sph0 = self._prev
        acc = self._aero(t) * wind_scale
        _xpbd_steps(self.x, self.v, self.w, self.pin_idx, pins0, pins, self.pairs, self.rest,
                    self.comp, sph0, sph, self.radii, acc, dt, p.substeps, p.iterations,
                    p.damping, p.friction, p.thickness)
        self._prev = (pins, sph)

    def step(self, M_root, theta, dt, t):
        """Advance the garment to the body pose of the next frame.

        Parameters
        ----------
        M_root : (4, 4) float
        theta : (N_JOINTS,) float
        dt : float
            Frame period, s.
        t : float
            Time of the new frame, s.

        Returns
        -------
        (n, 3) float64
            World particle positions.
        """
        pins, sph = self._kinematic(M_root, theta)
        self._advance(pins, sph, dt, t)
        return self.x.copy()

    def stretch(self):
        """Return the 99th percentile of the structural constraints' relative stretch."""
        d = np.linalg.norm(self.x[self.pairs[:, 0]] - self.x[self.pairs[:, 1]], axis=1)
        s = self.comp == self.params.stretch_compliance
        return float(np.percentile(d[s] / self.rest[s] - 1.0, 99))
