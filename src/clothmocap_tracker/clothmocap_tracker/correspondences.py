"""Closest-point contour correspondences between model and image silhouettes (section 2.2).

Each correspondence pairs a 3D model point ``X`` (from a model contour pixel, see
:mod:`.projection`) with the 3D Pluecker line ``L = (n, m)`` back-projected from an image contour
pixel.  Both directions are used: model contour -> nearest image contour pixel (pulls the model
onto the silhouette boundary) and image contour -> nearest model contour pixel (pulls limbs into
image regions the model misses).  The nearest contour pixels are found in a bucket grid
(:class:`ContourGrid`; of equidistant pixels, and on integer pixels ties are common, the one
whose contour normal agrees best with the query's), so that one camera's whole step,
projection to pairs, is one compiled call that releases the GIL (:func:`camera_step`).
"""

from dataclasses import dataclass

import cv2
import numba
import numpy as np
from .projection import (ModelView, _model_view, contour_normals, contour_pixels,
                         model_view_arrays, project_model, to_full)

#: Cell size of :class:`ContourGrid`, working-resolution pixels.
GRID_CELL = 8


@dataclass
class ImageContour:
    """The contour of one camera's image silhouette at working resolution.

    Attributes
    ----------
    mask : (h, w) uint8
        Silhouette (255 inside) at working resolution.
    xy : (k, 2) int64
        Contour pixels.
    n, m : (k, 3) float64
        Pluecker lines (world) of the contour pixels.
    a : (k, 3) float64
        Unit world direction perpendicular to each line that the image contour's outward normal
        back-projects to (a displacement of a point on the line along ``a`` moves its image
        across the contour).
    normal : (k, 2) float64
        Outward unit contour normals in the image.
    grid : ContourGrid or None
        Over ``xy`` (None if the contour is empty).
    """

    mask: np.ndarray
    xy: np.ndarray
    n: np.ndarray
    m: np.ndarray
    a: np.ndarray
    normal: np.ndarray
    grid: object


class ContourGrid:
    """Exact nearest-pixel queries over a set of contour pixels, by a bucket grid.

    The pixels are sorted into square cells of ``cell`` px; a query visits the cells ring by
    ring around its own and stops once no unvisited cell can hold a nearer pixel (of equal
    distances the lowest index wins).  The compiled kernels (:func:`_grid_build`,
    :func:`_grid_query`) run without the GIL.

    Parameters
    ----------
    xy : (k, 2) int
        Pixel coordinates, k >= 1.
    cell : int
    """

    def __init__(self, xy, cell=GRID_CELL):
        self.xy = np.ascontiguousarray(xy, dtype=np.int64).reshape(-1, 2)
        self.meta, self.start, self.order = _grid_build(self.xy, int(cell))

    def query(self, points, max_distance=np.inf):
        """Return the distance to and the index of the nearest pixel of each point.

        Parameters
        ----------
        points : (q, 2) int or float
        max_distance : float
            Points with no pixel this near get distance ``inf`` and index -1 (faster).

        Returns
        -------
        distance : (q,) float64
        index : (q,) int64
        """
        q = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 2)
        z = np.zeros((0, 2))
        return _grid_query(q, self.xy, self.meta, self.start, self.order, float(max_distance), z, z)


@numba.njit(cache=True, nogil=True)
def _grid_build(xy, cell):
    """Sort pixels ``xy`` (k, 2) into cells of ``cell`` px.

    Returns
    -------
    meta : (5,) int64
        ``x0, y0, ncx, ncy, cell``: the grid's origin, size in cells and cell size.
    start : (ncx * ncy + 1,) int64
        Cell ``c`` holds ``order[start[c]:start[c + 1]]``.
    order : (k,) int64
    """
    k = xy.shape[0]
    x0, y0, x1, y1 = xy[0, 0], xy[0, 1], xy[0, 0], xy[0, 1]
    for i in range(k):
        x0, x1 = min(x0, xy[i, 0]), max(x1, xy[i, 0])
        y0, y1 = min(y0, xy[i, 1]), max(y1, xy[i, 1])
    ncx = (x1 - x0) // cell + 1
    ncy = (y1 - y0) // cell + 1
    start = np.zeros(ncx * ncy + 1, np.int64)
    for i in range(k):
        start[((xy[i, 1] - y0) // cell) * ncx + (xy[i, 0] - x0) // cell + 1] += 1
    for c in range(ncx * ncy):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    order = np.empty(k, np.int64)
    for i in range(k):
        c = ((xy[i, 1] - y0) // cell) * ncx + (xy[i, 0] - x0) // cell
        order[fill[c]] = i
        fill[c] += 1
    meta = np.empty(5, np.int64)
    meta[0], meta[1], meta[2], meta[3], meta[4] = x0, y0, ncx, ncy, cell
    return meta, start, order


@numba.njit(cache=True, nogil=True)
def _grid_query(q, xy, meta, start, order, max_d, qn, cn):
    """Nearest pixel of ``xy`` to each point ``q`` (see ContourGrid.query).

    Of pixels at the same distance, the one whose normal ``cn`` agrees best with the query's
    ``qn`` wins (if ``qn`` is not empty), then the lowest index.
    """
    x0, y0, ncx, ncy, cell = meta[0], meta[1], meta[2], meta[3], meta[4]
    nq = q.shape[0]
    dist = np.full(nq, np.inf)
    index = np.full(nq, -1, np.int64)
    with_normals = qn.shape[0] > 0
    for r in range(nq):
        qx, qy = q[r, 0], q[r, 1]
        cx = int(np.floor((qx - x0) / cell))
        cy = int(np.floor((qy - y0) / cell))
        ring_max = max(abs(cx), abs(cx - (ncx - 1)), abs(cy), abs(cy - (ncy - 1)))
        best, bi = np.inf, -1
        bcos = -2.0
        for ring in range(ring_max + 1):
            for gy in range(max(cy - ring, 0), min(cy + ring, ncy - 1) + 1):
                # The ring's cells: whole rows at its top and bottom, two cells between.
                step = 1 if gy == cy - ring or gy == cy + ring else max(2 * ring, 1)
                for gx in range(cx - ring, cx + ring + 1, step):
                    if gx < 0 or gx >= ncx:
                        continue
                    c = gy * ncx + gx
                    for s in range(start[c], start[c + 1]):
                        i = order[s]
                        dx, dy = xy[i, 0] - qx, xy[i, 1] - qy
                        d2 = dx * dx + dy * dy
                        if d2 > best:
                            continue
                        cs = 0.0
                        if with_normals:
                            cs = qn[r, 0] * cn[i, 0] + qn[r, 1] * cn[i, 1]
                        if d2 < best or cs > bcos or (cs == bcos and i < bi):
                            best, bi, bcos = d2, i, cs
            # Every unvisited cell is more than ring * cell px away.
            reach = float(ring * cell)
            if best <= reach * reach or reach > max_d:
                break
        if bi >= 0 and np.sqrt(best) <= max_d:
            dist[r], index[r] = np.sqrt(best), bi
    return dist, index


@dataclass
class Correspondences:
    """Point-line correspondences of all cameras.

    Attributes
    ----------
    points : (k, 3) float64
        Model points ``X`` (world, current estimate).
    segment : (k,) int64
        Body segment each model point moves with.
    n, m : (k, 3) float64
        Pluecker lines of the corresponding image contour pixels.
    a : (k, 3) float64
        Contour normal direction of each line (see :class:`ImageContour`).
    weight : (k,) float64
        Row weights (each camera and direction sums to 1 before robust weighting).
    camera : (k,) int64
        Camera index.
    pixel_distance : (k,) float64
        Image distance of the pair, working-resolution pixels.
    """

    points: np.ndarray
    segment: np.ndarray
    n: np.ndarray
    m: np.ndarray
    a: np.ndarray
    weight: np.ndarray
    camera: np.ndarray
    pixel_distance: np.ndarray

    def __len__(self):
        return len(self.points)


def image_contour(camera, mask, scale):
    """Prepare one camera's image silhouette: working-resolution mask, contour and its lines.

    Parameters
    ----------
    camera : clothmocap_core.rig.Camera
    mask : (H, W) uint8
        Full-resolution silhouette, nonzero inside.
    scale : float
        Working resolution.

    Returns
    -------
    ImageContour
    """
    w = int(round(camera.width * scale))
    h = int(round(camera.height * scale))
    if mask.shape != (h, w):
        small = cv2.resize((mask > 0).astype(np.uint8) * 255, (w, h), interpolation=cv2.INTER_AREA)
        small = np.where(small >= 128, 255, 0).astype(np.uint8)
    else:
        small = np.where(mask > 0, 255, 0).astype(np.uint8)
    _, xy = contour_pixels(small)
    if len(xy) == 0:
        z = np.zeros((0, 3))
        return ImageContour(small, xy, z, z, z, np.zeros((0, 2)), None)
    u = contour_normals(small, xy)
    full = to_full(xy, scale)
    k = len(full)
    lines_n, lines_m = camera.pluecker_lines(np.concatenate([full, full + u]))  # one call
    n, m, n2 = lines_n[:k], lines_m[:k], lines_n[k:]
    a = n2 - n * np.sum(n2 * n, axis=1, keepdims=True)
    a /= np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
    return ImageContour(small, xy, n, m, a, u, ContourGrid(xy))


def camera_correspondences(view, contour, camera_index, both_directions=True, max_px=40.0,
                           step=1, min_cos=0.3):
    """Pair model contour points with image contour lines in one camera.

    Parameters
    ----------
    view : projection.ModelView
    contour : ImageContour
    camera_index : int
    both_directions : bool
        Add the image -> model direction.
    max_px : float
        Pairs farther apart than this (working pixels) are dropped.
    step : int
        Use every ``step``-th contour pixel.
    min_cos : float
        Pairs whose outward contour normals (model, image) make a larger angle than
        ``arccos(min_cos)`` are dropped (a leg's front edge never matches a back edge).

    Returns
    -------
    Correspondences
    """
    if contour.grid is None or len(view.contour) == 0:
        return _concat([])
    use_normal = view.normal is not None and min_cos > -1.0
    mnormal = view.normal if use_normal else np.zeros((len(view.contour), 2))
    out = _view_pairs(np.ascontiguousarray(view.contour, dtype=np.int64),
                      np.ascontiguousarray(view.points, dtype=np.float64),
                      np.ascontiguousarray(view.segment, dtype=np.int64),
                      np.ascontiguousarray(mnormal, dtype=np.float64),
                      *_contour_arrays(contour), bool(both_directions), float(max_px),
                      float(min_cos), use_normal, max(int(step), 1), int(camera_index))
    return Correspondences(*out)


def camera_step(camera, vertices, faces, vertex_segment, scale, contour, camera_index,
                both_directions=True, max_px=40.0, step=1, min_cos=0.3):
    """Project the model into one camera and pair it with the image contour, in one call.

    ``project_model(...)`` followed by ``camera_correspondences(...)`` (the same results),
    as a single compiled call that releases the GIL once (the registration's per-camera
    work; on threads over the cameras it was measured slower, see the README).

    Parameters
    ----------
    camera, vertices, faces, vertex_segment, scale
        As :func:`clothmocap_tracker.projection.project_model`.
    contour, camera_index, both_directions, max_px, step, min_cos
        As :func:`camera_correspondences`.

    Returns
    -------
    view : projection.ModelView
    pairs : Correspondences
    """
    args = model_view_arrays(camera, vertices, faces, vertex_segment, scale)
    if contour.grid is None:
        return ModelView(*_model_view(*args)), _concat([])
    out = _camera_step(args, _contour_arrays(contour), bool(both_directions), float(max_px),
                       float(min_cos), min_cos > -1.0, max(int(step), 1), int(camera_index))
    return ModelView(*out[:5]), Correspondences(*out[5:])


_WARM = []


def warm_up():
    """Compile (or load from numba's cache) :func:`camera_step`'s kernels once per process.

    A first compilation takes several seconds (about 7 s here), which a tracker should spend
    while starting, not on its first frame.
    """
    if _WARM:
        return
    from clothmocap_core.rig import Camera
    cam = Camera('warm_up', 64, 48, np.array([[60.0, 0.0, 32.0], [0.0, 60.0, 24.0],
                                              [0.0, 0.0, 1.0]]),
                 np.zeros(5), np.eye(3), np.array([0.0, 0.0, 2.0]))
    V = np.array([[-0.4, -0.4, 0.0], [0.4, -0.4, 0.0], [0.0, 0.4, 0.0]])
    F = np.array([[0, 1, 2]])
    S = np.zeros(3, np.int64)
    mask = project_model(cam, V, F, S, 1.0).mask
    camera_step(cam, V, F, S, 0.5, image_contour(cam, mask, 0.5), 0)
    _WARM.append(True)


def _contour_arrays(contour):
    """The arrays of an ImageContour (non-empty) that the pairing kernels take."""
    g = contour.grid
    return (g.xy, np.ascontiguousarray(contour.normal, dtype=np.float64), contour.n, contour.m,
            contour.a, g.meta, g.start, g.order)


@numba.njit(cache=True, nogil=True)
def _camera_step(view_args, contour_args, both, max_px, min_cos, use_normal, step, camera):
    """camera_step's kernel: _model_view, then _view_pairs (model view fields, then pairs)."""
    X, R, t, K, D, scale, faces, vseg, width, height, g = view_args
    mask, xy, points, segment, normal = _model_view(X, R, t, K, D, scale, faces, vseg, width,
                                                    height, g)
    ixy, inormal, n, m, a, meta, start, order = contour_args
    if xy.shape[0] == 0:
        z3 = np.zeros((0, 3))
        e = np.zeros(0, np.int64)
        return (mask, xy, points, segment, normal, z3, e, z3, z3, z3, np.zeros(0), e,
                np.zeros(0))
    P, S, N, Mo, A, W, C, Dp = _view_pairs(xy, points, segment, normal, ixy, inormal, n, m,
                                           a, meta, start, order, both, max_px, min_cos,
                                           use_normal, step, camera)
    return mask, xy, points, segment, normal, P, S, N, Mo, A, W, C, Dp


@numba.njit(cache=True, nogil=True)
def _view_pairs(mxy, mpoints, mseg, mnormal, ixy, inormal, n, m, a, meta, start, order, both,
                max_px, min_cos, use_normal, step, camera):
    """Nearest contour pixels in both directions, then :func:`_pairs`."""
    d1, i1 = _grid_query(mxy[::step].astype(np.float64), ixy, meta, start, order, max_px,
                         np.ascontiguousarray(mnormal[::step]), inormal)
    if both:
        meta2, start2, order2 = _grid_build(mxy, GRID_CELL)
        d2, j2 = _grid_query(ixy[::step].astype(np.float64), mxy, meta2, start2, order2,
                             max_px, np.ascontiguousarray(inormal[::step]), mnormal)
    else:
        d2, j2 = np.zeros(0), np.zeros(0, np.int64)
    return _pairs(d1, i1, d2, j2, mpoints, mseg, mnormal, inormal, n, m, a, max_px, min_cos,
                  use_normal, step, camera)


@numba.njit(cache=True, nogil=True)
def _pairs(d1, i1, d2, j2, mpoints, mseg, mnormal, inormal, n, m, a, max_px, min_cos,
           use_normal, step, camera):
    """Select and gather the pairs of both directions (see camera_correspondences).

    ``d1, i1``: nearest image contour pixel of every ``step``-th model contour pixel;
    ``d2, j2``: nearest model contour pixel of every ``step``-th image contour pixel.  A pair
    is kept within ``max_px`` and, with ``use_normal``, when its outward normals agree
    (cosine ``>= min_cos``).  Each direction's weights sum to 1.

    Returns
    -------
    points, segment, n, m, a, weight, camera, pixel_distance
        As the fields of :class:`Correspondences` (model -> image pairs first).
    """
    k1 = d1.shape[0]
    k2 = d2.shape[0]
    keep1 = np.zeros(k1, dtype=np.bool_)
    keep2 = np.zeros(k2, dtype=np.bool_)
    c1 = 0
    for r in range(k1):
        if d1[r] <= max_px:
            mi, ii = r * step, i1[r]
            if (not use_normal or mnormal[mi, 0] * inormal[ii, 0]
                    + mnormal[mi, 1] * inormal[ii, 1] >= min_cos):
                keep1[r] = True
                c1 += 1
    c2 = 0
    for r in range(k2):
        if d2[r] <= max_px:
            mi, ii = j2[r], r * step
            if (not use_normal or mnormal[mi, 0] * inormal[ii, 0]
                    + mnormal[mi, 1] * inormal[ii, 1] >= min_cos):
                keep2[r] = True
                c2 += 1
    k = c1 + c2
    P = np.empty((k, 3))
    S = np.empty(k, dtype=np.int64)
    N = np.empty((k, 3))
    Mo = np.empty((k, 3))
    A = np.empty((k, 3))
    W = np.empty(k)
    C = np.full(k, camera, dtype=np.int64)
    D = np.empty(k)
    o = 0
    for r in range(k1):
        if keep1[r]:
            mi, ii = r * step, i1[r]
            for c in range(3):
                P[o, c] = mpoints[mi, c]
                N[o, c] = n[ii, c]
                Mo[o, c] = m[ii, c]
                A[o, c] = a[ii, c]
            S[o] = mseg[mi]
            W[o] = 1.0 / c1
            D[o] = d1[r]
            o += 1
    for r in range(k2):
        if keep2[r]:
            mi, ii = j2[r], r * step
            for c in range(3):
                P[o, c] = mpoints[mi, c]
                N[o, c] = n[ii, c]
                Mo[o, c] = m[ii, c]
                A[o, c] = a[ii, c]
            S[o] = mseg[mi]
            W[o] = 1.0 / c2
            D[o] = d2[r]
            o += 1
    return P, S, N, Mo, A, W, C, D


def model_residual_px(view, contour, scale):
    """Return the mean distance from the model contour to the image contour, full-resolution px.

    NaN if either contour is empty.
    """
    if contour.grid is None or len(view.contour) == 0:
        return float('nan')
    d, _ = contour.grid.query(view.contour)
    return float(d.mean() / scale)


def _concat(parts):
    if not parts:
        z3 = np.zeros((0, 3))
        return Correspondences(z3, np.zeros(0, np.int64), z3, z3, z3, np.zeros(0),
                               np.zeros(0, np.int64), np.zeros(0))
    return Correspondences(*[np.concatenate([getattr(p, f) for p in parts]) for f in (
        'points', 'segment', 'n', 'm', 'a', 'weight', 'camera', 'pixel_distance')])


def concat(parts):
    """Concatenate the correspondences of several cameras."""
    return _concat([p for p in parts if len(p)])
