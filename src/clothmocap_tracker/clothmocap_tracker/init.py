"""Automatic initialization from the data contract's standing start.

The subject starts standing in the rest pose (all joint angles 0, soles on the floor z = 0).
The root position comes from a visual hull carved from the silhouettes over the floor area, the
heading from a search over candidate headings scoring the projected model's overlap (IoU) with the
silhouettes.  A lower-body silhouette is nearly front/back symmetric, only the feet tell: the best
heading and its opposite are both refined by registration and then compared by how well the
projected feet fall inside the silhouettes.
"""

from dataclasses import dataclass
import math

import cv2
import numpy as np

from clothmocap_core import kinematics as kin
from clothmocap_core.raster import rasterize

from .projection import to_working


@dataclass
class InitParams:
    """Parameters of the initialization.

    Attributes
    ----------
    hull_step : float
        Coarse visual-hull grid step over the floor, m (refined to a third of it).
    hull_heights : tuple of float
        Model heights (fractions of the hip height) of the hull sample layers.
    n_headings : int
        Heading candidates of the IoU search.
    scale : float
        Resolution of the IoU images relative to the camera images.
    feet_weight : float
        Weight of the feet score in the front/back decision.
    """

    hull_step: float = 0.05
    hull_heights: tuple = (0.15, 0.35, 0.55, 0.75, 0.95)
    n_headings: int = 24
    scale: float = 0.25
    feet_weight: float = 1.0


def rest_root(subject, x, y, heading):
    """Return ``M_root`` of the standing rest pose at floor position ``(x, y)`` and heading."""
    M = np.eye(4)
    M[:3, :3] = kin.rodrigues((0.0, 0.0, 1.0), heading)
    M[:3, 3] = (x, y, -subject.floor_z)
    return M


def _inside(cams, masks, P):
    """Return (occupied, seen) per point: inside every silhouette that sees it in-image."""
    occ = np.ones(len(P), dtype=bool)
    seen = np.zeros(len(P), dtype=np.int64)
    for cam, mask in zip(cams, masks):
        uv, depth = cam.project(P)
        x = np.rint(uv[:, 0]).astype(np.int64)
        y = np.rint(uv[:, 1]).astype(np.int64)
        inimg = (depth > 0) & (x >= 0) & (y >= 0) & (x < mask.shape[1]) & (y < mask.shape[0])
        ins = np.zeros(len(P), dtype=bool)
        ins[inimg] = mask[y[inimg], x[inimg]] > 0
        occ &= ins | ~inimg
        seen += inimg
    return occ & (seen >= max(min(2, len(cams)), len(cams) - 1))


def visual_hull(rig, silhouettes, subject, params=InitParams()):
    """Carve the occupied floor area and return the hull's horizontal points.

    Parameters
    ----------
    rig : clothmocap_core.rig.Rig
    silhouettes : dict
        Camera name -> (h, w) uint8 full-resolution mask (None for a missing camera).
    subject : clothmocap_core.subject.Subject

    Returns
    -------
    points : (k, 3) float64
        Occupied sample points (world); empty if nothing is carved.
    """
    cams = [c for c in rig.cameras if silhouettes.get(c.name) is not None]
    masks = [silhouettes[c.name] for c in cams]
    if not cams:
        return np.zeros((0, 3))
    centres = np.array([c.center for c in rig.cameras])
    mid = centres[:, :2].mean(axis=0)
    radius = 0.9 * np.min(np.linalg.norm(centres[:, :2] - mid, axis=1))
    hip_z = 0.5 * (subject.joints['left_hip'][2] + subject.joints['right_hip'][2]) \
        - subject.floor_z
    heights = np.array(params.hull_heights) * hip_z
    step = params.hull_step
    lo, hi = mid - radius, mid + radius
    for level in range(2):
        gx = np.arange(lo[0], hi[0] + 1e-9, step)
        gy = np.arange(lo[1], hi[1] + 1e-9, step)
        X, Y, Z = np.meshgrid(gx, gy, heights, indexing='ij')
        P = np.stack([X.ravel(), Y.ravel(), Z.ravel()], axis=1)
        P = P[np.linalg.norm(P[:, :2] - mid, axis=1) <= radius]
        occ = _inside(cams, masks, P)
        if not occ.any():
            return np.zeros((0, 3))
        Q = P[occ]
        # Keep columns occupied at most layers (the person, not a spurious blob).
        if level == 0:
            lo = Q[:, :2].min(axis=0) - 2 * step
            hi = Q[:, :2].max(axis=0) + 2 * step
            step = step / 3.0
    return Q


def heading_candidates(n):
    """Return ``n`` evenly spaced headings in [0, 2 pi)."""
    return np.arange(n) * (2.0 * math.pi / n)


class SilhouetteScorer:
    """Score model poses by their silhouette overlap with the images at low resolution."""

    def __init__(self, rig, subject, silhouettes, scale=0.25):
        self.subject = subject
        self.scale = scale
        self.items = []
        for cam in rig.cameras:
            mask = silhouettes.get(cam.name)
            if mask is None:
                continue
            w = int(round(cam.width * scale))
            h = int(round(cam.height * scale))
            small = cv2.resize((mask > 0).astype(np.uint8), (w, h),
                               interpolation=cv2.INTER_AREA) > 0
            self.items.append((cam, small, w, h))
        feet = np.isin(subject.segment, (kin.LEFT_FOOT, kin.RIGHT_FOOT))
        self.feet_faces = subject.faces[feet[subject.faces].all(axis=1)]

    def score(self, M_root, theta):
        """Return ``(mean IoU over cameras, mean fraction of projected feet inside)``."""
        V = self.subject.pose(M_root, theta)
        ious, feet = [], []
        for cam, small, w, h in self.items:
            uv, depth = cam.project(V)
            uv = to_working(uv, self.scale)
            model = rasterize(uv, depth, self.subject.faces, w, h) > 0
            union = np.count_nonzero(model | small)
            ious.append(np.count_nonzero(model & small) / union if union else 0.0)
            fm = rasterize(uv, depth, self.feet_faces, w, h) > 0
            nf = np.count_nonzero(fm)
            if nf:
                feet.append(np.count_nonzero(fm & small) / nf)
        return (float(np.mean(ious)) if ious else 0.0,
                float(np.mean(feet)) if feet else 0.0)


def initialize(rig, subject, silhouettes, refine=None, params=InitParams()):
    """Find the standing start's root pose from the silhouettes alone.

    Parameters
    ----------
    rig, subject
    silhouettes : dict
        Camera name -> full-resolution mask or None.
    refine : callable, optional
        ``refine(M_root, theta) -> (M_root, theta)``: registration from a candidate.

    Returns
    -------
    M_root : (4, 4) float64 or None
        None if the silhouettes carve no hull.
    theta : (N_JOINTS,) float64
    info : dict
        ``hull_points``, ``heading``, ``iou``, ``feet`` (diagnostics).
    """
    Q = visual_hull(rig, silhouettes, subject, params)
    theta0 = np.zeros(kin.N_JOINTS)
    if len(Q) == 0:
        return None, theta0, {'hull_points': 0}
    cx, cy = np.median(Q[:, 0]), np.median(Q[:, 1])
    # The pelvis centre is the root's origin column: shift from the hull centre to it.
    pel = np.asarray(subject.joints['pelvis'])
    scorer = SilhouetteScorer(rig, subject, silhouettes, params.scale)
    best = None
    for h in heading_candidates(params.n_headings):
        M = rest_root(subject, cx, cy, h)
        M[:2, 3] -= (M[:3, :3] @ pel)[:2]
        iou, _ = scorer.score(M, theta0)
        if best is None or iou > best[0]:
            best = (iou, h, M)
    results = []
    for h in (best[1], best[1] + math.pi):
        M = rest_root(subject, cx, cy, h)
        M[:2, 3] -= (M[:3, :3] @ pel)[:2]
        th = theta0.copy()
        if refine is not None:
            M, th = refine(M, th)
        iou, feet = scorer.score(M, th)
        results.append((iou + params.feet_weight * feet, iou, feet, M, th))
    results.sort(key=lambda r: -r[0])
    total, iou, feet, M, th = results[0]
    heading = math.atan2(M[1, 0], M[0, 0])
    return M, th, {'hull_points': len(Q), 'heading': heading, 'iou': iou, 'feet': feet,
                   'feet_other': results[1][2], 'iou_other': results[1][1]}
