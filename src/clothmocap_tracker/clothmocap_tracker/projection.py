"""Projected model silhouettes and their contours with 3D surface points (paper section 2.2).

The posed body mesh, together with the draped garment, is rasterized per camera with a z-buffer
at a working resolution.  The contour pixels of the model silhouette are mapped back to the 3D
surface point seen there (perspective-correct barycentric interpolation in the front-most
triangle) and to the body segment that point moves with, so that each contour pixel becomes a 3D
model point ``X`` of the point-line constraint.
"""

from dataclasses import dataclass

import cv2
import numpy as np

from clothmocap_core.raster import rasterize

_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))


@dataclass
class ModelView:
    """The projected model in one camera at working resolution.

    Attributes
    ----------
    mask : (h, w) uint8
        Model silhouette (255 inside).
    contour : (k, 2) int64
        Contour pixels ``(x, y)`` (silhouette pixels with a 4-neighbour outside).
    points : (k, 3) float64
        World surface point seen at each contour pixel.
    segment : (k,) int64
        Body segment each contour point moves with.
    normal : (k, 2) float64
        Outward unit normal of the silhouette at each contour pixel (image axes).
    """

    mask: np.ndarray
    contour: np.ndarray
    points: np.ndarray
    segment: np.ndarray
    normal: np.ndarray = None


def to_working(uv, scale):
    """Map full-resolution pixel coordinates to working resolution (pixel centres kept)."""
    return (np.asarray(uv, dtype=np.float64) + 0.5) * scale - 0.5


def to_full(uv, scale):
    """Map working-resolution pixel coordinates to full resolution (inverse of to_working)."""
    return (np.asarray(uv, dtype=np.float64) + 0.5) / scale - 0.5


def contour_pixels(mask):
    """Return the contour pixels of a binary mask.

    Parameters
    ----------
    mask : (h, w) uint8
        Nonzero inside.

    Returns
    -------
    contour_image : (h, w) bool
        Inside pixels with at least one 4-neighbour outside (or at the image border).
    xy : (k, 2) int64
        Their ``(x, y)`` coordinates in row-major order.
    """
    edge = np.zeros(mask.shape, dtype=bool)
    x0, y0, w, h = cv2.boundingRect((mask > 0).astype(np.uint8))
    if w == 0 or h == 0:
        return edge, np.zeros((0, 2), np.int64)
    m = (mask[y0:y0 + h, x0:x0 + w] > 0).astype(np.uint8)
    inner = cv2.erode(m, _CROSS, borderType=cv2.BORDER_CONSTANT, borderValue=0)
    e = (m > 0) & (inner == 0)
    edge[y0:y0 + h, x0:x0 + w] = e
    ys, xs = np.nonzero(e)
    return edge, np.stack([xs + x0, ys + y0], axis=1).astype(np.int64)


def contour_normals(mask, xy, sigma=1.5):
    """Return the outward unit normals of a silhouette at its contour pixels.

    Parameters
    ----------
    mask : (h, w) uint8
    xy : (k, 2) int
        Contour pixels.
    sigma : float
        Gaussian smoothing of the mask before differentiation, px.

    Returns
    -------
    (k, 2) float64
        ``-grad(blur(mask))`` normalized (zero where the gradient vanishes).
    """
    if len(xy) == 0:
        return np.zeros((0, 2))
    x0, y0 = xy.min(axis=0) - 6
    x1, y1 = xy.max(axis=0) + 7
    x0, y0 = max(int(x0), 0), max(int(y0), 0)
    crop = mask[y0:y1, x0:x1].astype(np.float32)
    blur = cv2.GaussianBlur(crop, (0, 0), sigma)
    yy, xx = xy[:, 1] - y0, xy[:, 0] - x0
    gx = cv2.Sobel(blur, cv2.CV_32F, 1, 0, ksize=3)[yy, xx]
    gy = cv2.Sobel(blur, cv2.CV_32F, 0, 1, ksize=3)[yy, xx]
    u = -np.stack([gx, gy], axis=1).astype(np.float64)
    norm = np.linalg.norm(u, axis=1, keepdims=True)
    return np.where(norm > 1e-9, u / np.maximum(norm, 1e-9), 0.0)


def project_model(camera, vertices, faces, vertex_segment, scale=0.5, with_contour=True):
    """Rasterize a world-frame model and lift its contour pixels to 3D surface points.

    Parameters
    ----------
    camera : clothmocap_core.rig.Camera
    vertices : (n, 3) float
        Posed world vertices of body and garment.
    faces : (m, 3) int
    vertex_segment : (n,) int
        Segment each vertex moves with.
    scale : float
        Working resolution relative to the camera image.
    with_contour : bool
        Lift the contour to 3D (else only the mask is filled; ``contour`` etc. are empty).

    Returns
    -------
    ModelView
    """
    w = int(round(camera.width * scale))
    h = int(round(camera.height * scale))
    uv, depth = camera.project(vertices)
    uv = to_working(uv, scale)
    if not with_contour:
        mask = rasterize(uv, depth, faces, w, h)
        empty = np.zeros((0, 2), np.int64)
        return ModelView(mask, empty, np.zeros((0, 3)), np.zeros(0, np.int64), np.zeros((0, 2)))
    mask, _, tri = rasterize(uv, depth, faces, w, h, zbuffer=True)
    _, xy = contour_pixels(mask)
    f = tri[xy[:, 1], xy[:, 0]]
    ok = f >= 0
    xy, f = xy[ok], f[ok]
    F = np.asarray(faces)[f]
    p = uv[F]                                   # (k, 3, 2)
    x, y = xy[:, 0].astype(np.float64), xy[:, 1].astype(np.float64)
    # Screen-space barycentric weights of the pixel centre.
    x0, y0 = p[:, 0, 0], p[:, 0, 1]
    x1, y1 = p[:, 1, 0], p[:, 1, 1]
    x2, y2 = p[:, 2, 0], p[:, 2, 1]
    area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
    area = np.where(np.abs(area) < 1e-12, 1e-12, area)
    b0 = ((x1 - x) * (y2 - y) - (x2 - x) * (y1 - y)) / area
    b1 = ((x2 - x) * (y0 - y) - (x0 - x) * (y2 - y)) / area
    b = np.clip(np.stack([b0, b1, 1.0 - b0 - b1], axis=1), 0.0, 1.0)
    # Perspective correction: interpolate with weights b_i / z_i.
    z = np.maximum(depth[F], 1e-9)
    b = b / z
    b /= np.maximum(b.sum(axis=1, keepdims=True), 1e-300)
    V = np.asarray(vertices, dtype=np.float64)
    points = np.einsum('ki,kij->kj', b, V[F])
    segment = np.asarray(vertex_segment)[F[np.arange(len(F)), np.argmax(b, axis=1)]]
    return ModelView(mask, xy, points, segment.astype(np.int64), contour_normals(mask, xy))


def decimate(vertices, faces, segment, cell):
    """Simplify a mesh by vertex clustering on a grid, never merging across segments.

    Parameters
    ----------
    vertices : (n, 3) float
    faces : (m, 3) int
    segment : (n,) int
    cell : float
        Grid cell size, m.

    Returns
    -------
    vertices : (n', 3) float64
        Cluster means.
    faces : (m', 3) int64
        Non-degenerate, de-duplicated triangles (orientation kept).
    segment : (n',) int64
    """
    V = np.asarray(vertices, dtype=np.float64)
    S = np.asarray(segment, dtype=np.int64)
    key = np.concatenate([np.floor(V / cell).astype(np.int64), S[:, None]], axis=1)
    _, label, counts = np.unique(key, axis=0, return_inverse=True, return_counts=True)
    label = label.reshape(-1)
    nc = len(counts)
    Vc = np.zeros((nc, 3))
    np.add.at(Vc, label, V)
    Vc /= counts[:, None]
    Sc = np.zeros(nc, dtype=np.int64)
    Sc[label] = S
    F = label[np.asarray(faces, dtype=np.int64)]
    ok = (F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])
    F = F[ok]
    _, first = np.unique(np.sort(F, axis=1), axis=0, return_index=True)
    F = F[np.sort(first)]
    used = np.unique(F)
    remap = np.full(nc, -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return Vc[used], remap[F], Sc[used]


def working_model(subject, max_faces=6000, cell=0.008):
    """Return a decimated copy of the subject for fast silhouette rendering.

    The cell size grows by 25 % steps from ``cell`` until at most ``max_faces`` triangles remain;
    a mesh that is already small enough is returned unchanged.

    Returns
    -------
    clothmocap_core.subject.Subject
        Same joints, twists and garment; simplified ``vertices``, ``faces``, ``segment``.
    """
    from clothmocap_core.subject import Subject
    if len(subject.faces) <= max_faces:
        return subject
    V, F, S = subject.vertices, subject.faces, subject.segment
    while True:
        V2, F2, S2 = decimate(subject.vertices, subject.faces, subject.segment, cell)
        V, F, S = V2, F2, S2
        if len(F) <= max_faces:
            break
        cell *= 1.25
    return Subject(vertices=V, faces=F, segment=S, joints=subject.joints,
                   garment=subject.garment, mesh_file=subject.mesh_file,
                   segments_from_file=subject.segments_from_file, twists=subject.twists)
