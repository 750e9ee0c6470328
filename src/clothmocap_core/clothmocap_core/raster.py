"""Silhouette and z-buffer rasterization of projected triangle meshes.

OpenCV's ``fillPoly``/``drawContours`` fill overlapping polygons by the even-odd rule (a pixel
covered twice comes out empty), which is wrong for a self-overlapping silhouette (one leg in
front of the other).  This module rasterizes each triangle with edge functions (top-left rule,
pixel centres at integer coordinates) into a union mask and, optionally, a z-buffer holding the
front-most triangle index per pixel.  :func:`rasterize_window` fills only a window of the
image (the buffers are the window's size, the arithmetic is in image pixels, so the result is
the same pixels as :func:`rasterize`'s).
"""

import numpy as np

try:  # numba makes the per-triangle loop ~50x faster; the numpy fallback is exact too.
    import numba
except ImportError:  # pragma: no cover
    numba = None


def _raster_py(uv, depth, faces, x_lo, y_lo, x_hi, y_hi, zbuf, ids, mask):
    # Pixels x_lo <= x < x_hi, y_lo <= y < y_hi; buffers indexed [y - y_lo, x - x_lo].
    for f in range(faces.shape[0]):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        if depth[a] <= 0 or depth[b] <= 0 or depth[c] <= 0:
            continue
        x0, y0 = uv[a, 0], uv[a, 1]
        x1, y1 = uv[b, 0], uv[b, 1]
        x2, y2 = uv[c, 0], uv[c, 1]
        area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0)
        if area == 0.0 or not np.isfinite(area):
            continue
        if area < 0:  # orient counter-clockwise in pixel coordinates
            x1, y1, x2, y2 = x2, y2, x1, y1
            b, c = c, b
            area = -area
        xmin = max(int(np.ceil(min(x0, x1, x2))), x_lo)
        xmax = min(int(np.floor(max(x0, x1, x2))), x_hi - 1)
        ymin = max(int(np.ceil(min(y0, y1, y2))), y_lo)
        ymax = min(int(np.floor(max(y0, y1, y2))), y_hi - 1)
        if xmin > xmax or ymin > ymax:
            continue
        za, zb, zc = depth[a], depth[b], depth[c]
        for y in range(ymin, ymax + 1):
            for x in range(xmin, xmax + 1):
                w0 = (x1 - x) * (y2 - y) - (x2 - x) * (y1 - y)
                w1 = (x2 - x) * (y0 - y) - (x0 - x) * (y2 - y)
                w2 = (x0 - x) * (y1 - y) - (x1 - x) * (y0 - y)
                if w0 < 0 or w1 < 0 or w2 < 0:
                    continue
                mask[y - y_lo, x - x_lo] = 255
                if zbuf is not None:
                    z = (w0 * za + w1 * zb + w2 * zc) / area
                    if z < zbuf[y - y_lo, x - x_lo]:
                        zbuf[y - y_lo, x - x_lo] = z
                        ids[y - y_lo, x - x_lo] = f


if numba is not None:
    _raster = numba.njit(cache=True, nogil=True)(_raster_py)
else:  # pragma: no cover
    _raster = _raster_py


def rasterize(uv, depth, faces, width, height, zbuffer=False):
    """Rasterize projected triangles.

    Parameters
    ----------
    uv : (n, 2) float
        Pixel coordinates of the vertices.
    depth : (n,) float
        Camera-frame depth of the vertices; triangles with a vertex at ``depth <= 0`` are skipped.
    faces : (m, 3) int
        Triangles.
    width, height : int
        Image size.
    zbuffer : bool
        Also return the depth buffer and front-most triangle index per pixel.

    Returns
    -------
    mask : (height, width) uint8
        255 where any triangle covers the pixel centre (union, not even-odd).
    depth_buffer : (height, width) float64
        Only with ``zbuffer``: interpolated depth, ``inf`` where empty.
    triangle : (height, width) int64
        Only with ``zbuffer``: front-most triangle index, -1 where empty.
    """
    if zbuffer:
        return rasterize_window(uv, depth, faces, (0, 0, width, height))
    uv = np.ascontiguousarray(uv, dtype=np.float64)
    depth = np.ascontiguousarray(depth, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    mask = np.zeros((height, width), dtype=np.uint8)
    _raster_mask(uv, depth, faces, 0, 0, width, height, mask)
    return mask


def _bounds_py(uv, depth, lo, hi):
    # Bounding box of the vertices in front of the camera with finite uv; False if none.
    found = False
    for i in range(uv.shape[0]):
        u, v = uv[i, 0], uv[i, 1]
        if not (depth[i] > 0 and np.isfinite(u) and np.isfinite(v)):
            continue
        if not found:
            lo[0], lo[1], hi[0], hi[1] = u, v, u, v
            found = True
        else:
            lo[0], lo[1] = min(lo[0], u), min(lo[1], v)
            hi[0], hi[1] = max(hi[0], u), max(hi[1], v)
    return found


_bounds = numba.njit(cache=True, nogil=True)(_bounds_py) if numba is not None else _bounds_py


def _window_py(uv, depth, width, height, margin, out):
    # model_window's window into out (4,) int64; False if it is empty.
    lo = np.empty(2)
    hi = np.empty(2)
    if not _bounds(uv, depth, lo, hi):
        return False
    if lo[0] > width - 1 or lo[1] > height - 1 or hi[0] < 0 or hi[1] < 0:
        return False    # entirely beside the image
    # Clipped before the conversion (a vertex near the camera plane projects far away).
    x_lo = max(int(np.floor(min(max(lo[0], -1.0), float(width)))) - margin, 0)
    y_lo = max(int(np.floor(min(max(lo[1], -1.0), float(height)))) - margin, 0)
    x_hi = min(int(np.ceil(min(max(hi[0], -1.0), float(width)))) + 1 + margin, width)
    y_hi = min(int(np.ceil(min(max(hi[1], -1.0), float(height)))) + 1 + margin, height)
    if x_lo >= x_hi or y_lo >= y_hi:
        return False    # an image without pixels
    out[0], out[1], out[2], out[3] = x_lo, y_lo, x_hi, y_hi
    return True


_window = numba.njit(cache=True, nogil=True)(_window_py) if numba is not None else _window_py


def model_window(uv, depth, width, height, margin=1):
    """Return the pixel window that can hold a projected mesh, or None if it is empty.

    Parameters
    ----------
    uv : (n, 2) float
        Pixel coordinates of the vertices.
    depth : (n,) float
        Camera-frame depth; vertices at ``depth <= 0`` or with non-finite ``uv`` are ignored
        (the rasterizer skips their triangles).
    width, height : int
        Image size.
    margin : int
        Pixels added on every side (clipped to the image): with 1, every pixel of the
        window's border that is not on the image border is empty.

    Returns
    -------
    (x_lo, y_lo, x_hi, y_hi) : tuple of int or None
        Pixels ``x_lo <= x < x_hi``, ``y_lo <= y < y_hi``.
    """
    uv = np.ascontiguousarray(uv, dtype=np.float64).reshape(-1, 2)
    depth = np.ascontiguousarray(depth, dtype=np.float64).reshape(-1)
    out = np.empty(4, np.int64)
    if not _window(uv, depth, int(width), int(height), int(margin), out):
        return None
    return tuple(int(v) for v in out)


def rasterize_window(uv, depth, faces, window):
    """Rasterize projected triangles with a z-buffer into a window of the image.

    The same pixels as ``rasterize(..., zbuffer=True)`` inside the window (the edge functions
    are evaluated in image coordinates); nothing outside it is stored.

    Parameters
    ----------
    uv, depth, faces
        As :func:`rasterize`.
    window : (x_lo, y_lo, x_hi, y_hi) int
        E.g. from :func:`model_window`.

    Returns
    -------
    mask : (y_hi - y_lo, x_hi - x_lo) uint8
    depth_buffer : (y_hi - y_lo, x_hi - x_lo) float64
    triangle : (y_hi - y_lo, x_hi - x_lo) int64
        As :func:`rasterize`'s, of the window's pixels.
    """
    x_lo, y_lo, x_hi, y_hi = (int(v) for v in window)
    uv = np.ascontiguousarray(uv, dtype=np.float64)
    depth = np.ascontiguousarray(depth, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    shape = (y_hi - y_lo, x_hi - x_lo)
    mask = np.zeros(shape, dtype=np.uint8)
    zbuf = np.full(shape, np.inf)
    ids = np.full(shape, -1, dtype=np.int64)
    _raster(uv, depth, faces, x_lo, y_lo, x_hi, y_hi, zbuf, ids, mask)
    return mask, zbuf, ids


def _raster_mask_py(uv, depth, faces, x_lo, y_lo, x_hi, y_hi, mask):
    _raster(uv, depth, faces, x_lo, y_lo, x_hi, y_hi, None, None, mask)


if numba is not None:
    # A separate specialisation without the z-buffer (numba compiles the None branch away).
    _raster_mask = numba.njit(cache=True, nogil=True)(_raster_mask_py)
else:  # pragma: no cover
    _raster_mask = _raster_mask_py


def silhouette(camera, vertices, faces, scale=1.0):
    """Return the silhouette mask of a world-frame mesh seen by ``camera``.

    Parameters
    ----------
    camera : clothmocap_core.rig.Camera
    vertices : (n, 3) float
        World points.
    faces : (m, 3) int
    scale : float
        Working-resolution factor (0.5 renders a half-size mask).

    Returns
    -------
    (round(height * scale), round(width * scale)) uint8
    """
    uv, depth = camera.project(vertices)
    w = int(round(camera.width * scale))
    h = int(round(camera.height * scale))
    if scale != 1.0:
        uv = (uv + 0.5) * scale - 0.5
    return rasterize(uv, depth, faces, w, h)
