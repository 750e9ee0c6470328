"""Standing-start initialization from the camera images by region-based pose estimation.

No silhouettes are needed: the root pose of the standing rest pose is found by maximizing the
paper's two-region segmentation energy (section 2.1, coupled with the pose in section 4) with
the projected model silhouette ``H(F)`` as the partition of every image,

    E(pose, p1, p2) = sum_cameras sum_x  H(x) log p1(I(x)) + (1 - H(x)) log p2(I(x)),

where ``p1`` and ``p2`` are Gaussian-smoothed colour histograms of the person and of the
background, re-estimated from the partition (expectation-maximization), so that no colour is
known beforehand.  For fixed densities ``E = sum_x log p2(I(x)) + sum_{x in H} L(x)`` with the
log-ratio map ``L = log p1 - log p2``: the pose term is the sum of ``L`` inside the projected
silhouette.

The search: the rest pose (theta = 0, soles on the floor z = 0) at floor position ``(x, y)`` of
the pelvis joint and heading ``h`` (rotation about the vertical through the pelvis joint).

1. Initial densities: ``p2`` = the whole image's histogram (the background dominates), ``p1``
   uniform, so ``L`` is high for colours rare in the image.
2. A coarse grid over the floor area every camera sees (the view frusta intersected with the
   floor) scores the model as a body of revolution about the pelvis column (its
   heading-averaged half width per height, summed with row-cumulative sums of ``L``); the best
   positions survive a non-maximum suppression and get a heading scan over half a turn on the
   decimated mesh (a lower-body silhouette is nearly front/back symmetric).
3. Per candidate, EM: ``p1`` re-estimated inside / ``p2`` outside the candidate's silhouette,
   ``L`` recomputed, a local pattern search in position and heading; the candidates are then
   compared by their full energy ``E`` (each with its own densities).
4. Front/back: only the feet tell, so ``h`` and ``h + pi`` are both refined and compared at a
   higher resolution; the difference of their energies is the heading margin.
5. A last EM step at that resolution on the full model: a heading scan, then a local search.
"""

from dataclasses import dataclass, field
import math
import time

import cv2
import numpy as np
from scipy import ndimage

from clothmocap_core import kinematics as kin
from clothmocap_core.raster import rasterize

try:  # the batch scorer is a numba kernel; the fallback is the same loop in Python (slow).
    import numba
except ImportError:  # pragma: no cover
    numba = None


@dataclass
class RegionInitParams:
    """Parameters of the region-based initialization.

    Attributes
    ----------
    coarse_scale : float
        Image resolution of the coarse grid search (relative to the camera images).
    scale : float
        Resolution of the EM refinement.
    flip_scale : float
        Resolution of the front/back comparison.
    bins : int
        Colour histogram bins per RGB channel (``bins ** 3`` in all); mono images use
        ``2 * bins`` grey bins.
    smoothing : float
        Standard deviation of the Gaussian kernel smoothing the histograms, in bins.
    grid_step : float
        Step of the coarse floor grid, m.
    column_levels : int
        Height levels of the body-of-revolution model of the coarse search.
    n_headings : int
        Headings over half a turn scanned per candidate.
    n_candidates : int
        Candidates kept after the coarse search (non-maximum suppressed) for the EM.
    suppression : float
        Radius of the non-maximum suppression, m.  With 4 candidates 0.3 m apart the search
        missed the standing start of ``bags/untuned/makehuman_skirt_walking`` by 19 cm and
        48 degrees although the energy at the true pose was higher (-292120 vs -292766): no
        candidate started in its basin.  8 candidates 0.15 m apart find it (6 mm, 0.5 deg).
    em_iterations : int
        Density re-estimations per candidate.
    min_step : float
        Final position step of the local search, m.
    min_heading_step : float
        Final heading step of the local search, rad.
    cell : float
        Vertex-clustering cell of the decimated model of the refinement, m.
    final_refine : bool
        End with an EM step (densities and local search) at ``flip_scale`` on the full model.
    final_heading_range : float
        The final step first scans headings within this range (rad) of the chosen one.
    combine : str
        Several frames: ``'median'`` scores the per-pixel median image of each camera (noise
        suppressed at the cost of one frame); ``'sum'`` sums the scores of all frames (the
        densities pooled per camera; time grows with the number of frames).
    garment : str
        ``'drape'``: the garment draped on the rest pose by
        :class:`clothmocap_tracker.draping.KinematicGarment`; ``'volume'``: a cone (skirt) or
        tubes (shorts) from the garment measures; ``'none'``: the body alone.
    eps : float
        Probability floor of the smoothed densities.
    """

    coarse_scale: float = 0.125
    scale: float = 0.25
    flip_scale: float = 0.5
    bins: int = 16
    smoothing: float = 1.0
    grid_step: float = 0.05
    column_levels: int = 24
    n_headings: int = 12
    n_candidates: int = 8
    suppression: float = 0.15
    em_iterations: int = 4
    min_step: float = 0.005
    min_heading_step: float = math.radians(1.0)
    cell: float = 0.03
    final_refine: bool = True
    final_heading_range: float = math.radians(24.0)
    combine: str = 'median'
    garment: str = 'drape'
    eps: float = 1e-6


@dataclass
class RegionInitResult:
    """The standing-start root pose found from the images.

    Attributes
    ----------
    M_root : (4, 4) float64
        Root pose (model -> world) of the rest pose.
    theta : (N_JOINTS,) float64
        Joint angles: zeros (the rest pose).
    score : float
        Final segmentation energy ``E`` (nats, summed over the views at ``params.scale``),
        with the densities re-estimated from the final partition.
    heading : float
        Heading of the model's x axis (forward) about the world z axis, rad.
    heading_margin : float
        ``sum L`` of the chosen heading minus that of the opposite one at ``flip_scale``
        (nats, >= 0): how clearly the feet decide front/back.
    n_candidates : int
        Floor positions scored in the coarse grid search.
    n_evaluations : int
        Poses scored in all.
    time : float
        Wall time of the initialization, s (model preparation included unless a prepared
        :class:`RegionModel` was passed).
    info : dict
        Diagnostics: ``pelvis`` (3,) world, ``candidates`` (coarse winners with their final
        energies), ``model_time``.
    """

    M_root: np.ndarray
    theta: np.ndarray
    score: float
    heading: float
    heading_margin: float
    n_candidates: int
    n_evaluations: int
    time: float
    info: dict = field(default_factory=dict)

    @property
    def initial(self):
        """Return ``(M_root, theta)`` as :meth:`Tracker.reset(initial=...)` takes it."""
        return self.M_root.copy(), self.theta.copy()


# ----------------------------------------------------------------------------- the model
def cluster_decimate(vertices, faces, cell):
    """Decimate a mesh by vertex clustering (silhouette-preserving at pixels above ``cell``).

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    cell : float
        Cluster cell size, m; every vertex moves at most ``cell * sqrt(3)``.

    Returns
    -------
    vertices : (k, 3) float64
        Cluster means.
    faces : (f, 3) int64
        The non-degenerate, distinct triangles between clusters.
    """
    V = np.asarray(vertices, dtype=np.float64)
    F = np.asarray(faces, dtype=np.int64)
    if cell <= 0 or len(V) == 0:
        return V.copy(), F.copy()
    key = np.floor(V / cell).astype(np.int64)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    k = inv.max() + 1
    Vn = np.zeros((k, 3))
    np.add.at(Vn, inv, V)
    Vn /= np.bincount(inv, minlength=k)[:, None]
    Fn = inv[F]
    ok = (Fn[:, 0] != Fn[:, 1]) & (Fn[:, 1] != Fn[:, 2]) & (Fn[:, 0] != Fn[:, 2])
    Fn = Fn[ok]
    if len(Fn):
        Fn = np.unique(np.sort(Fn, axis=1), axis=0)
    return Vn, Fn.reshape(-1, 3)


def _tube(z0, z1, r0, r1, cx=0.0, cy=0.0, n=16):
    """Return a closed vertical truncated cone (vertices (2n+2, 3), faces)."""
    phi = np.linspace(0.0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    V = np.concatenate([
        np.column_stack([cx + r0 * ring[:, 0], cy + r0 * ring[:, 1], np.full(n, z0)]),
        np.column_stack([cx + r1 * ring[:, 0], cy + r1 * ring[:, 1], np.full(n, z1)]),
        [[cx, cy, z0], [cx, cy, z1]]])
    F = []
    for k in range(n):
        a, b = k, (k + 1) % n
        F += [(a, b, b + n), (a, b + n, a + n), (2 * n, b, a), (2 * n + 1, a + n, b + n)]
    return V, np.array(F, dtype=np.int64)


def garment_volume(subject):
    """Return a simple garment volume from the measures: a cone (skirt) or tubes (shorts).

    Parameters
    ----------
    subject : clothmocap_core.subject.Subject

    Returns
    -------
    vertices : (k, 3) float64
        Model frame.
    faces : (f, 3) int64
    """
    g = subject.garment
    if g.type == 'none':
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    pel = np.asarray(subject.joints['pelvis'], dtype=np.float64)
    r_w = g.waist_circumference / (2 * np.pi)
    r_h = g.hem_circumference / (2 * np.pi)
    top, bottom = g.waist_height, g.waist_height - g.length
    if g.type == 'skirt':
        return _tube(bottom, top, r_h, r_w, pel[0], pel[1])
    hips = [np.asarray(subject.joints[n], dtype=np.float64) for n in ('left_hip', 'right_hip')]
    crotch = min(h[2] for h in hips)
    parts = [_tube(crotch, top, r_w, r_w, pel[0], pel[1])]
    parts += [_tube(bottom, crotch + 0.02, r_h, r_h, h[0], h[1]) for h in hips]
    Vs, Fs, off = [], [], 0
    for V, F in parts:
        Vs.append(V)
        Fs.append(F + off)
        off += len(V)
    return np.concatenate(Vs), np.concatenate(Fs)


def draped_garment(subject):
    """Return the garment draped on the rest pose (model frame), or an empty mesh.

    Returns
    -------
    vertices : (k, 3) float64
    faces : (f, 3) int64
    """
    if subject.garment.type == 'none':
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    from .body import BodySurface
    from .draping import KinematicGarment
    T = subject.transforms(np.eye(4), np.zeros(kin.N_JOINTS))
    state = KinematicGarment(subject).drape(T, BodySurface(subject))
    return np.asarray(state.vertices, dtype=np.float64), np.asarray(state.faces, dtype=np.int64)


class RegionModel:
    """The rest-pose model (body + garment) prepared for the region-based search.

    Vertices are stored relative to the pelvis column on the floor: ``V - (pelvis_x, pelvis_y,
    floor_z)``, so that a pose ``(x, y, h)`` puts the pelvis joint above ``(x, y)`` and the soles
    on z = 0.

    Parameters
    ----------
    subject : clothmocap_core.subject.Subject
    params : RegionInitParams

    Attributes
    ----------
    centre : (3,) float64
        ``(pelvis_x, pelvis_y, floor_z)`` in the model frame.
    vertices, faces : (n, 3) float64, (m, 3) int64
        Full model (body then garment), centred.
    fine : tuple
        ``(vertices, faces)`` decimated with ``params.cell``.
    feet : (n,) bool
        Body vertices on a foot segment (``False`` for garment vertices).
    time : float
        Preparation time, s.
    """

    def __init__(self, subject, params=None):
        t0 = time.perf_counter()
        p = params if params is not None else RegionInitParams()
        self.subject = subject
        pel = np.asarray(subject.joints['pelvis'], dtype=np.float64)
        self.centre = np.array([pel[0], pel[1], subject.floor_z])
        if p.garment == 'drape':
            try:
                Vg, Fg = draped_garment(subject)
            except ValueError:  # a garment the draping rejects: fall back to the measures
                Vg, Fg = garment_volume(subject)
        elif p.garment == 'volume':
            Vg, Fg = garment_volume(subject)
        elif p.garment == 'none':
            Vg, Fg = np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
        else:
            raise ValueError(f'RegionInitParams.garment: expected drape, volume or none, '
                             f'got {p.garment!r}')
        Vb = np.asarray(subject.vertices, dtype=np.float64)
        V = np.concatenate([Vb, Vg]) - self.centre
        F = np.concatenate([np.asarray(subject.faces, dtype=np.int64),
                            np.asarray(Fg, dtype=np.int64) + len(Vb)])
        self.vertices = np.ascontiguousarray(V)
        self.faces = np.ascontiguousarray(F)
        self.feet = np.zeros(len(V), dtype=bool)
        self.feet[:len(Vb)] = np.isin(subject.segment, (kin.LEFT_FOOT, kin.RIGHT_FOOT))
        self.fine = tuple(np.ascontiguousarray(a) for a in cluster_decimate(V, F, p.cell))
        self.height = float(V[:, 2].max())
        self.time = time.perf_counter() - t0

    def root(self, x, y, heading):
        """Return ``M_root`` (4, 4) of the rest pose with the pelvis above ``(x, y)``."""
        M = np.eye(4)
        R = kin.rodrigues((0.0, 0.0, 1.0), heading)
        M[:3, :3] = R
        M[:3, 3] = np.array([x, y, 0.0]) - R @ self.centre
        return M

    def pose_of(self, M_root):
        """Return ``(x, y, heading)`` of a root pose (its pelvis column and yaw)."""
        M = np.asarray(M_root, dtype=np.float64)
        c = M[:3, :3] @ self.centre + M[:3, 3]
        return float(c[0]), float(c[1]), math.atan2(M[1, 0], M[0, 0])


# ------------------------------------------------------------------------ colour densities
def _as_frames(images):
    if isinstance(images, dict):
        return [images]
    frames = list(images)
    if not frames or not all(isinstance(f, dict) for f in frames):
        raise ValueError('initialize_from_images: images: expected a dict camera name -> image '
                         'or a non-empty list of such dicts')
    return frames


def median_images(frames):
    """Return the per-camera, per-pixel median image of several standing frames.

    Parameters
    ----------
    frames : list of dict
        Camera name -> (h, w, 3) or (h, w) uint8 (None for a missing image).

    Returns
    -------
    dict
        Camera name -> uint8 median over the frames that have an image of the same shape as
        the camera's first one.
    """
    out = {}
    names = []
    for f in frames:
        names += [n for n in f if n not in names]
    for name in names:
        imgs = [np.asarray(f[name]) for f in frames if f.get(name) is not None]
        if not imgs:
            continue
        imgs = [i for i in imgs if i.shape == imgs[0].shape and i.dtype == imgs[0].dtype]
        out[name] = imgs[0] if len(imgs) == 1 else \
            np.median(np.stack(imgs), axis=0).astype(imgs[0].dtype)
    return out


def quantize(image, scale, bins):
    """Downsample an image and map every pixel to its colour bin.

    Parameters
    ----------
    image : (h, w, 3) uint8 RGB or (h, w) uint8 mono
    scale : float
    bins : int
        Bins per RGB channel; mono images get ``2 * bins`` grey bins.

    Returns
    -------
    index : (round(h * scale), round(w * scale)) int64
        Bin index (``r * bins**2 + g * bins + b`` for RGB).
    n_bins : int
    """
    img = np.asarray(image)
    h, w = img.shape[:2]
    size = (max(1, int(round(w * scale))), max(1, int(round(h * scale))))
    if scale != 1.0:
        img = cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    img = img.astype(np.int64)
    if img.ndim == 2:
        nb = 2 * bins
        return (img * nb) >> 8, nb
    q = (img * bins) >> 8
    return (q[..., 0] * bins + q[..., 1]) * bins + q[..., 2], bins ** 3


def density(counts, n_bins, rgb, sigma, eps):
    """Return a Gaussian-smoothed, normalized histogram (a colour density).

    Parameters
    ----------
    counts : (n_bins,) float
    rgb : bool
        Smooth in the 3D colour cube (``n_bins = bins**3``) or along the grey axis.

    Returns
    -------
    (n_bins,) float64
        Sums to about 1; at least ``eps`` everywhere.
    """
    c = np.asarray(counts, dtype=np.float64)
    if sigma > 0:
        if rgb:
            b = int(round(n_bins ** (1.0 / 3.0)))
            c = ndimage.gaussian_filter(c.reshape(b, b, b), sigma, mode='constant').reshape(-1)
        else:
            c = ndimage.gaussian_filter1d(c, sigma, mode='constant')
    s = c.sum()
    c = c / s if s > 0 else np.full(n_bins, 1.0 / n_bins)
    return np.maximum(c, eps)


class _Views:
    """Quantized images of all (frame, camera) views at one resolution, packed for the kernel."""

    def __init__(self, cams, qimgs, n_bins, scale):
        self.cams = cams
        self.q = qimgs
        self.n_bins = n_bins
        self.scale = scale
        self.sizes = np.array([[q.shape[1], q.shape[0]] for q in qimgs], dtype=np.int64)
        sz = self.sizes[:, 0] * self.sizes[:, 1]
        self.offsets = np.concatenate([[0], np.cumsum(sz)[:-1]]).astype(np.int64)
        self.K = np.ascontiguousarray([c.K for c in cams], dtype=np.float64)
        self.D = np.ascontiguousarray([c.D for c in cams], dtype=np.float64)
        self.R = np.ascontiguousarray([c.R for c in cams], dtype=np.float64)
        self.t = np.ascontiguousarray([c.t for c in cams], dtype=np.float64)
        self.stamp = np.zeros(int(sz.sum()), dtype=np.int64)
        self.tag = 0
        self.L = np.zeros(int(sz.sum()), dtype=np.float64)
        self.evaluations = 0

    def set_densities(self, logratio):
        """Fill the flat log-ratio map from per-camera log-ratio tables (name -> (n_bins,))."""
        parts = [logratio[c.name][q].reshape(-1) for c, q in zip(self.cams, self.q)]
        self.L = np.ascontiguousarray(np.concatenate(parts))

    def columns(self, positions, levels, radius):
        """Return ``sum L`` inside the projected body of revolution at each floor position.

        Parameters
        ----------
        positions : (P, 2) float
            Floor positions of the pelvis column, world.
        levels : (k,) float
            Heights of the column's levels, m (increasing).
        radius : (k,) float
            Half width of the model at each level, m.

        Returns
        -------
        (P,) float64
        """
        positions = np.asarray(positions, dtype=np.float64).reshape(-1, 2)
        P, k, n = len(positions), len(levels), len(self.cams)
        u = np.zeros((P, n, k))
        v = np.zeros((P, n, k))
        d = np.zeros((P, n, k))
        pts = np.column_stack([np.repeat(positions, k, axis=0),
                               np.tile(np.asarray(levels, dtype=np.float64), P)])
        for c, cam in enumerate(self.cams):
            uv, depth = cam.project(pts)
            uv = (uv + 0.5) * self.scale - 0.5
            u[:, c] = uv[:, 0].reshape(P, k)
            v[:, c] = uv[:, 1].reshape(P, k)
            d[:, c] = depth.reshape(P, k)
        # Row-cumulative sums of L, one extra leading zero per row.
        parts = []
        for c in range(n):
            w, h = self.sizes[c]
            Lc = self.L[self.offsets[c]:self.offsets[c] + w * h].reshape(h, w)
            Cc = np.zeros((h, w + 1))
            np.cumsum(Lc, axis=1, out=Cc[:, 1:])
            parts.append(Cc.reshape(-1))
        C = np.ascontiguousarray(np.concatenate(parts))
        offsets = np.concatenate([[0], np.cumsum(self.sizes[:, 1] * (self.sizes[:, 0] + 1))[:-1]])
        fscale = np.ascontiguousarray(self.K[:, 0, 0] * self.scale)
        out = np.zeros(P)
        _column_batch(u, v, d, np.ascontiguousarray(radius, dtype=np.float64), fscale,
                      self.sizes, offsets.astype(np.int64), C, out)
        self.evaluations += P
        return out

    def score(self, mesh, poses):
        """Return ``sum L`` inside the silhouette of ``mesh`` at each pose (P,)."""
        V, F = mesh
        poses = np.ascontiguousarray(np.asarray(poses, dtype=np.float64).reshape(-1, 3))
        out = np.zeros(len(poses))
        _score_batch(V, F, poses, self.K, self.D, self.R, self.t, self.sizes, self.offsets,
                     self.scale, self.L, self.stamp, self.tag, out)
        self.tag += len(poses) + 1
        self.evaluations += len(poses)
        return out


def _score_batch_py(V, F, poses, K, D, R, t, sizes, offsets, scale, L, stamp, tag, out):
    n = V.shape[0]
    uv = np.empty((n, 2))
    dep = np.empty(n)
    for p in range(poses.shape[0]):
        px, py, h = poses[p, 0], poses[p, 1], poses[p, 2]
        ch, sh = math.cos(h), math.sin(h)
        mark = tag + p + 1
        total = 0.0
        for c in range(K.shape[0]):
            w, hh, off = sizes[c, 0], sizes[c, 1], offsets[c]
            k1, k2, p1, p2, k3 = D[c, 0], D[c, 1], D[c, 2], D[c, 3], D[c, 4]
            for i in range(n):
                X = ch * V[i, 0] - sh * V[i, 1] + px
                Y = sh * V[i, 0] + ch * V[i, 1] + py
                Z = V[i, 2]
                xc = R[c, 0, 0] * X + R[c, 0, 1] * Y + R[c, 0, 2] * Z + t[c, 0]
                yc = R[c, 1, 0] * X + R[c, 1, 1] * Y + R[c, 1, 2] * Z + t[c, 1]
                zc = R[c, 2, 0] * X + R[c, 2, 1] * Y + R[c, 2, 2] * Z + t[c, 2]
                dep[i] = zc
                if zc <= 1e-6:
                    continue
                x = xc / zc
                y = yc / zc
                r2 = x * x + y * y
                rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
                xd = x * rad + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
                yd = y * rad + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
                u = K[c, 0, 0] * xd + K[c, 0, 1] * yd + K[c, 0, 2]
                v = K[c, 1, 1] * yd + K[c, 1, 2]
                uv[i, 0] = (u + 0.5) * scale - 0.5
                uv[i, 1] = (v + 0.5) * scale - 0.5
            for f in range(F.shape[0]):
                a, b, d = F[f, 0], F[f, 1], F[f, 2]
                if dep[a] <= 1e-6 or dep[b] <= 1e-6 or dep[d] <= 1e-6:
                    continue
                x0, y0 = uv[a, 0], uv[a, 1]
                x1, y1 = uv[b, 0], uv[b, 1]
                x2, y2 = uv[d, 0], uv[d, 1]
                area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
                if area == 0.0:
                    continue
                if area < 0:
                    x1, y1, x2, y2 = x2, y2, x1, y1
                xmin = max(int(math.ceil(min(x0, x1, x2))), 0)
                xmax = min(int(math.floor(max(x0, x1, x2))), w - 1)
                ymin = max(int(math.ceil(min(y0, y1, y2))), 0)
                ymax = min(int(math.floor(max(y0, y1, y2))), hh - 1)
                for yy in range(ymin, ymax + 1):
                    for xx in range(xmin, xmax + 1):
                        if (x1 - xx) * (y2 - yy) - (x2 - xx) * (y1 - yy) < 0:
                            continue
                        if (x2 - xx) * (y0 - yy) - (x0 - xx) * (y2 - yy) < 0:
                            continue
                        if (x0 - xx) * (y1 - yy) - (x1 - xx) * (y0 - yy) < 0:
                            continue
                        idx = off + yy * w + xx
                        if stamp[idx] != mark:
                            stamp[idx] = mark
                            total += L[idx]
        out[p] = total


if numba is not None:
    _score_batch = numba.njit(cache=True, nogil=True)(_score_batch_py)
else:  # pragma: no cover
    _score_batch = _score_batch_py


def column_profile(vertices, levels, n_angles=12):
    """Return the heading-averaged half width of the model at each height level.

    The coarse search models the standing subject as a body of revolution about the pelvis
    column: at height ``z`` its half width is the mean over viewing directions of half the
    width of the model's horizontal slice around ``z``.

    Parameters
    ----------
    vertices : (n, 3) float
        Centred model vertices (pelvis column at x = y = 0, soles at z = 0).
    levels : (k,) float
        Heights, m.

    Returns
    -------
    (k,) float64
        Half widths, m (0 where the model has no vertex near the level).
    """
    V = np.asarray(vertices, dtype=np.float64)
    levels = np.asarray(levels, dtype=np.float64)
    half = 0.5 * (levels[1] - levels[0]) if len(levels) > 1 else 0.05
    phi = np.arange(n_angles) * (math.pi / n_angles)
    dirs = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    out = np.zeros(len(levels))
    for i, z in enumerate(levels):
        sl = V[np.abs(V[:, 2] - z) <= half, :2]
        if len(sl) == 0:
            continue
        proj = sl @ dirs.T
        out[i] = 0.5 * float(np.mean(proj.max(axis=0) - proj.min(axis=0)))
    return out


def _column_batch_py(u, v, d, radius, fscale, widths, offsets, C, out):
    """Sum the row-cumulative log-ratio ``C`` over the projected columns (see _Views.columns)."""
    P, n_views, k = u.shape
    for p in range(P):
        total = 0.0
        for c in range(n_views):
            w, h, off = widths[c, 0], widths[c, 1], offsets[c]
            for j in range(k - 1):
                va, vb = v[p, c, j], v[p, c, j + 1]
                lo, hi = min(va, vb), max(va, vb)
                # Half-open row ranges: a row on a level boundary is counted once.
                r0 = max(int(math.ceil(lo)), 0)
                r1 = min(int(math.ceil(hi)) - 1, h - 1)
                span = vb - va
                for row in range(r0, r1 + 1):
                    s = 0.0 if span == 0.0 else (row - va) / span
                    uc = u[p, c, j] + s * (u[p, c, j + 1] - u[p, c, j])
                    dc = d[p, c, j] + s * (d[p, c, j + 1] - d[p, c, j])
                    rc = radius[j] + s * (radius[j + 1] - radius[j])
                    if dc <= 1e-6 or rc <= 0.0:
                        continue
                    hw = rc * fscale[c] / dc
                    a = max(int(math.ceil(uc - hw)), 0)
                    b = min(int(math.floor(uc + hw)), w - 1)
                    if b < a:
                        continue
                    base = off + row * (w + 1)
                    total += C[base + b + 1] - C[base + a]
        out[p] = total


if numba is not None:
    _column_batch = numba.njit(cache=True, nogil=True)(_column_batch_py)
else:  # pragma: no cover
    _column_batch = _column_batch_py


# --------------------------------------------------------------------------- the search
def capture_area(cams, height, step, margin=0.1):
    """Return the floor points every camera sees from the floor up to ``height``.

    Parameters
    ----------
    cams : list of clothmocap_core.rig.Camera
    height : float
        Top of the column that must be in view (the model's height), m.
    step : float
        Grid step, m.
    margin : float
        Horizontal margin around the column (half the body's width), m.

    Returns
    -------
    (k, 2) float64
        Floor positions ``(x, y)``; falls back to the points all but one camera sees when
        none is seen by all.
    """
    centres = np.array([c.center for c in cams])
    lo = centres[:, :2].min(axis=0)
    hi = centres[:, :2].max(axis=0)
    if np.any(hi - lo < 1.0):  # cameras in a line or a single camera: look around them
        mid = 0.5 * (lo + hi)
        lo, hi = mid - 5.0, mid + 5.0
    gx = np.arange(lo[0], hi[0] + 1e-9, step)
    gy = np.arange(lo[1], hi[1] + 1e-9, step)
    X, Y = np.meshgrid(gx, gy, indexing='ij')
    P = np.stack([X.ravel(), Y.ravel()], axis=1)
    seen = np.zeros(len(P), dtype=np.int64)
    for cam in cams:
        ok = np.ones(len(P), dtype=bool)
        for z in (0.0, 0.5 * height, height):
            for dx, dy in ((margin, 0.0), (-margin, 0.0), (0.0, margin), (0.0, -margin)):
                Q = np.column_stack([P[:, 0] + dx, P[:, 1] + dy, np.full(len(P), z)])
                uv, depth = cam.project(Q)
                ok &= (depth > 0.1) & (uv[:, 0] >= 0) & (uv[:, 1] >= 0) \
                    & (uv[:, 0] <= cam.width - 1) & (uv[:, 1] <= cam.height - 1)
        seen += ok
    for need in (len(cams), len(cams) - 1):
        sel = seen >= max(need, 1)
        if sel.any():
            return P[sel]
    return P[seen == seen.max()]


def _partition_logratio(views, model, pose, params):
    """Re-estimate ``p1`` inside / ``p2`` outside the model at ``pose``; return L tables and E.

    Returns
    -------
    logratio : dict
        Camera name -> (n_bins,) ``log p1 - log p2``.
    energy : float
        ``E`` of the partition with these densities (nats).
    masks : list of (h, w) bool
        The partition ``H`` per view.
    """
    M = model.root(*pose)
    V = model.vertices @ M[:3, :3].T + (M[:3, 3] + M[:3, :3] @ model.centre)
    masks = []
    inside, outside = {}, {}
    for cam, q in zip(views.cams, views.q):
        uv, depth = cam.project(V)
        uv = (uv + 0.5) * views.scale - 0.5
        H = rasterize(uv, depth, model.faces, q.shape[1], q.shape[0]) > 0
        masks.append(H)
        nb = views.n_bins[cam.name]
        ci = inside.setdefault(cam.name, np.zeros(nb))
        co = outside.setdefault(cam.name, np.zeros(nb))
        ci += np.bincount(q[H], minlength=nb)
        co += np.bincount(q[~H], minlength=nb)
    logratio, logp1, logp2 = {}, {}, {}
    for name in inside:
        nb = len(inside[name])
        rgb = nb > 2 * params.bins
        logp1[name] = np.log(density(inside[name], nb, rgb, params.smoothing, params.eps))
        logp2[name] = np.log(density(outside[name], nb, rgb, params.smoothing, params.eps))
        logratio[name] = logp1[name] - logp2[name]
    energy = 0.0
    for cam, q, H in zip(views.cams, views.q, masks):
        energy += logp1[cam.name][q[H]].sum() + logp2[cam.name][q[~H]].sum()
    return logratio, float(energy), masks


def _local_search(views, mesh, pose, step, hstep, min_step, min_hstep, max_iter=80):
    """Compass search in (x, y, heading): move to the best improving axis neighbour, else shrink.

    Returns
    -------
    pose : (3,) float64
    score : float
    """
    pose = np.asarray(pose, dtype=np.float64).copy()
    best = views.score(mesh, pose[None])[0]
    offs = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1],
                     [1, 1, 0], [-1, -1, 0], [1, -1, 0], [-1, 1, 0]], dtype=np.float64)
    for _ in range(max_iter):
        cand = pose + offs * (step, step, hstep)
        s = views.score(mesh, cand)
        k = int(np.argmax(s))
        if s[k] > best:
            best, pose = s[k], cand[k]
            continue
        if step <= min_step and hstep <= min_hstep:
            break
        step = max(0.5 * step, min_step)
        hstep = max(0.5 * hstep, min_hstep)
    return pose, float(best)


def _heading_scan(views, mesh, pose, offsets):
    """Return ``pose`` with the best heading of ``pose[2] + offsets`` (rad)."""
    h = pose[2] + np.asarray(offsets, dtype=np.float64)
    cand = np.column_stack([np.full(len(h), pose[0]), np.full(len(h), pose[1]), h])
    s = views.score(mesh, cand)
    return cand[int(np.argmax(s))].copy()


def _initial_logratio(views, params):
    """Return L tables with ``p1`` uniform and ``p2`` the whole images' histogram per camera."""
    counts = {}
    for cam, q in zip(views.cams, views.q):
        nb = views.n_bins[cam.name]
        counts.setdefault(cam.name, np.zeros(nb))
        counts[cam.name] += np.bincount(q.reshape(-1), minlength=nb)
    out = {}
    for name, c in counts.items():
        nb = len(c)
        p2 = density(c, nb, nb > 2 * params.bins, params.smoothing, params.eps)
        out[name] = -math.log(nb) - np.log(p2)
    return out


def _build_views(rig, frames, scale, bins):
    cams, qs, n_bins = [], [], {}
    for frame in frames:
        for cam in rig.cameras:
            img = frame.get(cam.name)
            if img is None:
                continue
            img = np.asarray(img)
            if img.dtype != np.uint8 or img.ndim not in (2, 3) \
                    or (img.ndim == 3 and img.shape[2] != 3):
                raise ValueError(f'initialize_from_images: images[{cam.name!r}]: expected '
                                 f'(h, w, 3) or (h, w) uint8, got {img.dtype} {img.shape}')
            if img.shape[:2] != (cam.height, cam.width):
                raise ValueError(f'initialize_from_images: images[{cam.name!r}]: size '
                                 f'{img.shape[1]}x{img.shape[0]} does not match the rig '
                                 f'({cam.width}x{cam.height})')
            q, nb = quantize(img, scale, bins)
            if n_bins.setdefault(cam.name, nb) != nb:
                raise ValueError(f'initialize_from_images: images[{cam.name!r}]: mixes mono '
                                 'and colour images across frames')
            cams.append(cam)
            qs.append(q)
    if not cams:
        raise ValueError('initialize_from_images: images: no image of a rig camera')
    v = _Views(cams, qs, n_bins, scale)
    return v


def initialize_from_images(rig, subject, images, params=None, model=None):
    """Find the standing start's root pose from the camera images (no silhouettes).

    Maximizes the two-region energy ``E`` of the module docstring over the rest pose's floor
    position and heading, with the colour densities ``p1``/``p2`` re-estimated by EM.

    Parameters
    ----------
    rig : clothmocap_core.rig.Rig
    subject : clothmocap_core.subject.Subject
    images : dict or list of dict
        Camera name -> (h, w, 3) uint8 RGB or (h, w) uint8 mono image of one frame (None or
        absent for a missing camera), or a list of such dicts for several standing frames
        (combined as ``params.combine`` says).
    params : RegionInitParams, optional
    model : RegionModel, optional
        A prepared model of ``subject`` (saves the garment draping, ~0.5 s).

    Returns
    -------
    RegionInitResult

    Raises
    ------
    ValueError
        One line naming the bad image.
    """
    t0 = time.perf_counter()
    p = params if params is not None else RegionInitParams()
    frames = _as_frames(images)
    if len(frames) > 1 and p.combine == 'median':
        frames = [median_images(frames)]
    elif p.combine not in ('median', 'sum'):
        raise ValueError(f'RegionInitParams.combine: expected median or sum, got {p.combine!r}')
    if model is None:
        model = RegionModel(subject, p)
    coarse = _build_views(rig, frames, p.coarse_scale, p.bins)
    fine = _build_views(rig, frames, p.scale, p.bins)
    cams = list({c.name: c for c in coarse.cams}.values())

    # 1-2. Coarse grid of the pelvis column (a body of revolution) with p1 uniform, p2 the
    # image histogram.
    coarse.set_densities(_initial_logratio(coarse, p))
    area = capture_area(cams, model.height, p.grid_step)
    levels = np.linspace(0.0, model.height, p.column_levels)
    radius = column_profile(model.vertices, levels)
    sc = coarse.columns(area, levels, radius)
    order = np.argsort(-sc)
    picked = []
    for i in order:
        if all(np.hypot(*(area[i] - area[j])) > p.suppression for j in picked):
            picked.append(i)
        if len(picked) >= p.n_candidates:
            break

    # 3. Per candidate: heading scan, one EM step (densities from the partition, heading
    # rescan, local search), energy; the best candidate gets the remaining EM steps.
    fine.set_densities(_initial_logratio(fine, p))
    step0, hstep0 = 0.5 * p.grid_step, 0.5 * math.pi / p.n_headings
    half_turn = np.arange(p.n_headings) * (math.pi / p.n_headings)
    cands = []
    for i in picked:
        pose = np.array([area[i, 0], area[i, 1], 0.0])
        pose = _heading_scan(fine, model.fine, pose, half_turn)
        cands.append({'pose': pose, 'coarse_score': float(sc[i])})
    for c in cands:
        L, _, _ = _partition_logratio(fine, model, c['pose'], p)
        fine.set_densities(L)
        pose = _heading_scan(fine, model.fine, c['pose'], half_turn)
        pose, _ = _local_search(fine, model.fine, pose, step0, hstep0,
                                p.min_step, p.min_heading_step)
        c['L'], c['energy'], _ = _partition_logratio(fine, model, pose, p)
        c['pose'] = pose
    best = max(cands, key=lambda c: c['energy'])
    pose = best['pose']
    step, hstep = 0.5 * step0, 0.5 * hstep0
    for _ in range(1, p.em_iterations):
        fine.set_densities(best['L'])
        pose, _ = _local_search(fine, model.fine, pose, step, hstep,
                                p.min_step, p.min_heading_step)
        best['L'], best['energy'], _ = _partition_logratio(fine, model, pose, p)
        step, hstep = max(0.5 * step, 2 * p.min_step), max(0.5 * hstep, 2 * p.min_heading_step)

    # 4. Front/back: refine both headings with the winner's densities, compare at flip_scale.
    fine.set_densities(best['L'])
    both = []
    for dh in (0.0, math.pi):
        q, _ = _local_search(fine, model.fine, pose + (0.0, 0.0, dh), step, hstep,
                             p.min_step, p.min_heading_step)
        both.append(q)
    flip = _build_views(rig, frames, p.flip_scale, p.bins)
    flip.set_densities(best['L'])
    sc2 = flip.score((model.vertices, model.faces), np.array(both))
    k = int(np.argmax(sc2))
    pose = both[k]
    # 5. Final EM step at flip_scale with the full model (the feet fix the heading).
    if p.final_refine:
        L, _, _ = _partition_logratio(flip, model, pose, p)
        flip.set_densities(L)
        # The heading landscape is flat and ragged (only the feet tell): scan it first.
        r = p.final_heading_range
        n = 2 * int(math.ceil(r / (2 * p.min_heading_step))) + 1
        pose = _heading_scan(flip, (model.vertices, model.faces), pose, np.linspace(-r, r, n))
        pose, _ = _local_search(flip, (model.vertices, model.faces), pose, 2 * p.min_step,
                                2 * p.min_heading_step, p.min_step, p.min_heading_step)
    _, energy, _ = _partition_logratio(fine, model, pose, p)
    M = model.root(*pose)
    heading = math.atan2(M[1, 0], M[0, 0])
    pel = kin.transform_points(M, np.asarray(subject.joints['pelvis'])[None])[0]
    n_eval = coarse.evaluations + fine.evaluations + flip.evaluations
    return RegionInitResult(
        M_root=M, theta=np.zeros(kin.N_JOINTS), score=energy, heading=heading,
        heading_margin=float(sc2[k] - sc2[1 - k]), n_candidates=len(area),
        n_evaluations=n_eval, time=time.perf_counter() - t0,
        info={'pelvis': pel, 'model_time': model.time, 'capture_points': len(area),
              'candidates': [{'pose': c['pose'].tolist(), 'energy': c['energy'],
                              'coarse_score': c['coarse_score']} for c in cands]})


def model_silhouettes(rig, subject, M_root, scale=1.0, model=None, params=None):
    """Return the projected rest-pose model silhouettes (body + garment) for debugging.

    Parameters
    ----------
    rig : clothmocap_core.rig.Rig
    subject : clothmocap_core.subject.Subject
    M_root : (4, 4) float
        Root pose of the rest pose.
    scale : float
        Resolution relative to the camera images.
    model : RegionModel, optional

    Returns
    -------
    dict
        Camera name -> (round(h * scale), round(w * scale)) uint8 (255 inside).
    """
    if model is None:
        model = RegionModel(subject, params)
    M = np.asarray(M_root, dtype=np.float64)
    V = (model.vertices + model.centre) @ M[:3, :3].T + M[:3, 3]
    out = {}
    for cam in rig.cameras:
        uv, depth = cam.project(V)
        uv = (uv + 0.5) * scale - 0.5
        out[cam.name] = rasterize(uv, depth, model.faces, int(round(cam.width * scale)),
                                  int(round(cam.height * scale)))
    return out
