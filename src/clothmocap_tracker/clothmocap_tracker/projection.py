"""Projected model silhouettes and their contours with 3D surface points (paper section 2.2).

The posed body mesh, together with the draped garment, is rasterized per camera with a z-buffer
at a working resolution.  The contour pixels of the model silhouette are mapped back to the 3D
surface point seen there (perspective-correct barycentric interpolation in the front-most
triangle) and to the body segment that point moves with, so that each contour pixel becomes a 3D
model point ``X`` of the point-line constraint.
"""

from dataclasses import dataclass

import cv2
import numba
import numpy as np

from clothmocap_core.raster import _raster, _window, rasterize

_CROSS = cv2.getStructuringElement(cv2.MORPH_CROSS, (3, 3))
#: The Gaussian of :func:`contour_normals` (sigma 1.5 px: 13 taps, as ``cv2.GaussianBlur``).
_GAUSS_1_5 = cv2.getGaussianKernel(13, 1.5, cv2.CV_32F).ravel().astype(np.float32)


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
        ``-grad(blur(mask))`` normalized (zero where the gradient vanishes): the mask's
        Gaussian blur (``cv2.GaussianBlur``'s kernel and border) in the box of the contour
        grown by 6 px, differentiated by the 3x3 Sobel operator.
    """
    xy = np.ascontiguousarray(xy, dtype=np.int64).reshape(-1, 2)
    if abs(sigma - 1.5) < 1e-12:
        g = _GAUSS_1_5
    else:
        ksize = int(round(sigma * 8 + 1)) | 1
        g = cv2.getGaussianKernel(ksize, sigma, cv2.CV_32F).ravel().astype(np.float32)
    return _normals(np.ascontiguousarray(mask, dtype=np.uint8), xy, g)


@numba.njit(cache=True, nogil=True)
def _reflect101(i, n):
    """Index ``i`` reflected into ``[0, n)`` without repeating the edge (BORDER_REFLECT_101)."""
    if n == 1:
        return 0
    while i < 0 or i >= n:
        if i < 0:
            i = -i
        if i >= n:
            i = 2 * n - 2 - i
    return i


@numba.njit(cache=True, nogil=True)
def _normals(mask, xy, g):
    """contour_normals' arithmetic: blur of the contour's box (grown by 6 px), Sobel at xy."""
    k = xy.shape[0]
    out = np.zeros((k, 2))
    if k == 0:
        return out
    H, W = mask.shape
    x0, y0 = xy[0, 0], xy[0, 1]
    x1, y1 = x0, y0
    for i in range(k):
        x0, x1 = min(x0, xy[i, 0]), max(x1, xy[i, 0])
        y0, y1 = min(y0, xy[i, 1]), max(y1, xy[i, 1])
    x0, y0 = max(x0 - 6, 0), max(y0 - 6, 0)
    x1, y1 = min(x1 + 7, W), min(y1 + 7, H)
    ch, cw = y1 - y0, x1 - x0
    r = g.shape[0] // 2
    rows = np.zeros((ch, cw), np.float32)
    for y in range(ch):
        for x in range(cw):
            acc = np.float32(0.0)
            for j in range(-r, r + 1):
                v = mask[y0 + y, x0 + _reflect101(x + j, cw)]
                if v != 0:
                    acc += g[j + r] * np.float32(v)
            rows[y, x] = acc
    blur = np.zeros((ch, cw), np.float32)
    for y in range(ch):
        for j in range(-r, r + 1):
            yy = _reflect101(y + j, ch)
            gj = g[j + r]
            for x in range(cw):
                blur[y, x] += gj * rows[yy, x]
    for i in range(k):
        x, y = xy[i, 0] - x0, xy[i, 1] - y0
        xm, xp = _reflect101(x - 1, cw), _reflect101(x + 1, cw)
        ym, yp = _reflect101(y - 1, ch), _reflect101(y + 1, ch)
        gx = ((blur[ym, xp] - blur[ym, xm]) + 2.0 * (blur[y, xp] - blur[y, xm])
              + (blur[yp, xp] - blur[yp, xm]))
        gy = ((blur[yp, xm] - blur[ym, xm]) + 2.0 * (blur[yp, x] - blur[ym, x])
              + (blur[yp, xp] - blur[ym, xp]))
        ux, uy = -float(gx), -float(gy)
        norm = np.sqrt(ux * ux + uy * uy)
        if norm > 1e-9:
            out[i, 0], out[i, 1] = ux / norm, uy / norm
    return out


def project_working(camera, vertices, scale):
    """Project world points to working-resolution pixel coordinates.

    The same as ``to_working(camera.project(vertices)[0], scale)`` (plumb_bob distortion), in
    one pass.

    Parameters
    ----------
    camera : clothmocap_core.rig.Camera
    vertices : (n, 3) float
        World points.
    scale : float

    Returns
    -------
    uv : (n, 2) float64
        Working-resolution pixel coordinates.
    depth : (n,) float64
        Camera-frame z (``<= 0``: behind the camera, ``uv`` meaningless).
    """
    X = np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3)
    uv = np.empty((len(X), 2))
    depth = np.empty(len(X))
    _project_points(X, np.ascontiguousarray(camera.R, dtype=np.float64),
                    np.ascontiguousarray(camera.t, dtype=np.float64).reshape(3),
                    np.ascontiguousarray(camera.K, dtype=np.float64),
                    np.ascontiguousarray(camera.D, dtype=np.float64).reshape(5),
                    float(scale), uv, depth)
    return uv, depth


@numba.njit(cache=True, nogil=True)
def _project_points(X, R, t, K, D, scale, uv, depth):
    """Pinhole projection with plumb_bob distortion to working pixels (as Camera.project)."""
    k1, k2, p1, p2, k3 = D[0], D[1], D[2], D[3], D[4]
    for i in range(X.shape[0]):
        xc = X[i, 0] * R[0, 0] + X[i, 1] * R[0, 1] + X[i, 2] * R[0, 2] + t[0]
        yc = X[i, 0] * R[1, 0] + X[i, 1] * R[1, 1] + X[i, 2] * R[1, 2] + t[1]
        zc = X[i, 0] * R[2, 0] + X[i, 1] * R[2, 1] + X[i, 2] * R[2, 2] + t[2]
        depth[i] = zc
        z = 1e-9 if abs(zc) < 1e-9 else zc
        x = xc / z
        y = yc / z
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
        v = K[1, 1] * yd + K[1, 2]
        uv[i, 0] = (u + 0.5) * scale - 0.5
        uv[i, 1] = (v + 0.5) * scale - 0.5


@numba.njit(cache=True, nogil=True)
def _lift_contour(mask, tri, x_lo, y_lo, uv, depth, faces, V, vseg, xy, points, segment):
    """Find the model contour pixels and lift them to 3D surface points.

    ``mask`` and ``tri`` are a window of the image whose top-left pixel is ``(x_lo, y_lo)``
    and outside which nothing is filled (:func:`clothmocap_core.raster.rasterize_window`).
    Contour pixels (row-major) are inside pixels with a 4-neighbour outside or on the image
    border (as :func:`contour_pixels`) that a triangle covers in the z-buffer; each gets the
    perspective-correct barycentric surface point of its front-most triangle and the segment
    of that triangle's vertex with the largest weight.  Returns the number of pixels written
    to ``xy`` (image coordinates), ``points``, ``segment`` (sized for the worst case by the
    caller).
    """
    h, w = mask.shape
    k = 0
    for y in range(h):
        for x in range(w):
            if mask[y, x] == 0:
                continue
            # A neighbour outside the window is empty (or outside the image).
            if not (x == 0 or y == 0 or x == w - 1 or y == h - 1 or mask[y, x - 1] == 0
                    or mask[y, x + 1] == 0 or mask[y - 1, x] == 0 or mask[y + 1, x] == 0):
                continue
            f = tri[y, x]
            if f < 0:
                continue
            a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
            px, py = float(x + x_lo), float(y + y_lo)
            x0, y0 = uv[a, 0], uv[a, 1]
            x1, y1 = uv[b, 0], uv[b, 1]
            x2, y2 = uv[c, 0], uv[c, 1]
            area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
            if abs(area) < 1e-12:
                area = 1e-12
            b0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area
            b1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area
            b2 = 1.0 - b0 - b1
            b0 = min(max(b0, 0.0), 1.0) / max(depth[a], 1e-9)
            b1 = min(max(b1, 0.0), 1.0) / max(depth[b], 1e-9)
            b2 = min(max(b2, 0.0), 1.0) / max(depth[c], 1e-9)
            s = max(b0 + b1 + b2, 1e-300)
            b0, b1, b2 = b0 / s, b1 / s, b2 / s
            for j in range(3):
                points[k, j] = b0 * V[a, j] + b1 * V[b, j] + b2 * V[c, j]
            # argmax, the first of equal weights
            top = a
            if b1 > b0 and b1 >= b2:
                top = b
            elif b2 > b0 and b2 > b1:
                top = c
            segment[k] = vseg[top]
            xy[k, 0] = x + x_lo
            xy[k, 1] = y + y_lo
            k += 1
    return k


@numba.njit(cache=True, nogil=True)
def _model_view(X, R, t, K, D, scale, faces, vseg, width, height, g):
    """project_model's whole arithmetic in one call (projection, window, z-buffer, contour).

    Returns
    -------
    mask, contour, points, segment, normal
        The fields of :class:`ModelView`.
    """
    n = X.shape[0]
    uv = np.empty((n, 2))
    depth = np.empty(n)
    _project_points(X, R, t, K, D, scale, uv, depth)
    mask = np.zeros((height, width), np.uint8)
    window = np.empty(4, np.int64)
    if not _window(uv, depth, width, height, 1, window):
        return (mask, np.zeros((0, 2), np.int64), np.zeros((0, 3)), np.zeros(0, np.int64),
                np.zeros((0, 2)))
    # The z-buffer and the contour scan cover the model's window only (the same pixels).
    x_lo, y_lo, x_hi, y_hi = window[0], window[1], window[2], window[3]
    win = np.zeros((y_hi - y_lo, x_hi - x_lo), np.uint8)
    zbuf = np.full((y_hi - y_lo, x_hi - x_lo), np.inf)
    tri = np.full((y_hi - y_lo, x_hi - x_lo), -1, np.int64)
    _raster(uv, depth, faces, x_lo, y_lo, x_hi, y_hi, zbuf, tri, win)
    n_max = 0
    for y in range(y_hi - y_lo):
        for x in range(x_hi - x_lo):
            if win[y, x] != 0:
                mask[y + y_lo, x + x_lo] = 255
                n_max += 1
    # Every contour pixel has an outside 4-neighbour: at most one per pixel on the
    # boundary of the filled region, bounded by the number of filled pixels.
    xy = np.empty((n_max, 2), np.int64)
    points = np.empty((n_max, 3))
    segment = np.empty(n_max, np.int64)
    k = _lift_contour(win, tri, x_lo, y_lo, uv, depth, faces, X, vseg, xy, points, segment)
    xy = xy[:k]
    return mask, xy, points[:k], segment[:k], _normals(mask, xy, g)


def model_view_arrays(camera, vertices, faces, vertex_segment, scale):
    """Return the contiguous arrays :func:`_model_view` takes for a camera and a model."""
    w = int(round(camera.width * scale))
    h = int(round(camera.height * scale))
    return (np.ascontiguousarray(vertices, dtype=np.float64).reshape(-1, 3),
            np.ascontiguousarray(camera.R, dtype=np.float64),
            np.ascontiguousarray(camera.t, dtype=np.float64).reshape(3),
            np.ascontiguousarray(camera.K, dtype=np.float64),
            np.ascontiguousarray(camera.D, dtype=np.float64).reshape(5), float(scale),
            np.ascontiguousarray(faces, dtype=np.int64),
            np.ascontiguousarray(vertex_segment, dtype=np.int64), w, h, _GAUSS_1_5)


def project_model(camera, vertices, faces, vertex_segment, scale=0.5, with_contour=True):
    """Rasterize a world-frame model and lift its contour pixels to 3D surface points.

    With the contour, the whole computation is one compiled call that releases the GIL
    (:func:`_model_view`).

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
    if not with_contour:
        w = int(round(camera.width * scale))
        h = int(round(camera.height * scale))
        uv, depth = project_working(camera, vertices, scale)
        empty = np.zeros((0, 2), np.int64)
        return ModelView(rasterize(uv, depth, faces, w, h), empty, np.zeros((0, 3)),
                         np.zeros(0, np.int64), np.zeros((0, 2)))
    return ModelView(*_model_view(*model_view_arrays(camera, vertices, faces, vertex_segment,
                                                     scale)))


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
