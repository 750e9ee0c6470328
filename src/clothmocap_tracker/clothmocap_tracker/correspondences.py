"""Closest-point contour correspondences between model and image silhouettes (section 2.2).

Each correspondence pairs a 3D model point ``X`` (from a model contour pixel, see
:mod:`.projection`) with the 3D Pluecker line ``L = (n, m)`` back-projected from an image contour
pixel.  Both directions are used: model contour -> nearest image contour pixel (pulls the model
onto the silhouette boundary) and image contour -> nearest model contour pixel (pulls limbs into
image regions the model misses).
"""

from dataclasses import dataclass

import cv2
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
    parts = []
    if contour.tree is None or len(view.contour) == 0:
        return _concat([])
    mxy = view.contour[::step]
    d, i = contour.tree.query(mxy)
    keep = d <= max_px
    if view.normal is not None and min_cos > -1.0:
        keep &= np.sum(view.normal[::step] * contour.normal[i], axis=1) >= min_cos
    if keep.any():
        k = int(keep.sum())
        parts.append(Correspondences(
            view.points[::step][keep], view.segment[::step][keep], contour.n[i[keep]],
            contour.m[i[keep]], contour.a[i[keep]], np.full(k, 1.0 / k),
            np.full(k, camera_index, np.int64), d[keep]))
    if both_directions:
        mtree = cKDTree(view.contour)
        ixy = contour.xy[::step]
        d, j = mtree.query(ixy)
        keep = d <= max_px
        if view.normal is not None and min_cos > -1.0:
            keep &= np.sum(view.normal[j] * contour.normal[::step], axis=1) >= min_cos
        if keep.any():
            k = int(keep.sum())
            sel = np.nonzero(keep)[0] * step
            parts.append(Correspondences(
                view.points[j[keep]], view.segment[j[keep]], contour.n[sel], contour.m[sel],
                contour.a[sel], np.full(k, 1.0 / k), np.full(k, camera_index, np.int64), d[keep]))
    return _concat(parts)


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
