"""Closest-point contour correspondences between model and image silhouettes (section 2.2).

Each correspondence pairs a 3D model point ``X`` (from a model contour pixel, see
:mod:`.projection`) with the 3D Pluecker line ``L = (n, m)`` back-projected from an image contour
pixel.  Both directions are used: model contour -> nearest image contour pixel (pulls the model
onto the silhouette boundary) and image contour -> nearest model contour pixel (pulls limbs into
image regions the model misses).
"""

from dataclasses import dataclass

import cv2
import numba
import numpy as np
from scipy.spatial import cKDTree

from .projection import contour_normals, contour_pixels, to_full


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
    tree : scipy.spatial.cKDTree or None
        Over ``xy`` (None if the contour is empty).
    """

    mask: np.ndarray
    xy: np.ndarray
    n: np.ndarray
    m: np.ndarray
    a: np.ndarray
    normal: np.ndarray
    tree: object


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
    n, m = camera.pluecker_lines(full)
    n2, _ = camera.pluecker_lines(full + u)
    a = n2 - n * np.sum(n2 * n, axis=1, keepdims=True)
    a /= np.maximum(np.linalg.norm(a, axis=1, keepdims=True), 1e-12)
    return ImageContour(small, xy, n, m, a, u, cKDTree(xy))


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
    if contour.tree is None or len(view.contour) == 0:
        return _concat([])
    step = max(int(step), 1)
    d1, i1 = contour.tree.query(view.contour[::step])
    if both_directions:
        d2, j2 = cKDTree(view.contour).query(contour.xy[::step])
    else:
        d2, j2 = np.zeros(0), np.zeros(0, np.int64)
    use_normal = view.normal is not None and min_cos > -1.0
    mnormal = view.normal if use_normal else np.zeros((len(view.contour), 2))
    out = _pairs(d1, i1.astype(np.int64), d2, j2.astype(np.int64),
                 np.ascontiguousarray(view.points, dtype=np.float64),
                 np.ascontiguousarray(view.segment, dtype=np.int64),
                 np.ascontiguousarray(mnormal, dtype=np.float64),
                 np.ascontiguousarray(contour.normal, dtype=np.float64),
                 contour.n, contour.m, contour.a, float(max_px), float(min_cos), use_normal,
                 step, int(camera_index))
    return Correspondences(*out)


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
    if contour.tree is None or len(view.contour) == 0:
        return float('nan')
    d, _ = contour.tree.query(view.contour)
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
