"""Silhouette and z-buffer rasterization of projected triangle meshes.

OpenCV's ``fillPoly``/``drawContours`` fill overlapping polygons by the even-odd rule (a pixel
covered twice comes out empty), which is wrong for a self-overlapping silhouette (one leg in
front of the other).  This module rasterizes each triangle with edge functions (top-left rule,
pixel centres at integer coordinates) into a union mask and, optionally, a z-buffer holding the
front-most triangle index per pixel.
"""

import numpy as np

try:  # numba makes the per-triangle loop ~50x faster; the numpy fallback is exact too.
    import numba
except ImportError:  # pragma: no cover
    numba = None


def _raster_py(uv, depth, faces, width, height, zbuf, ids, mask):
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
        xmin = max(int(np.ceil(min(x0, x1, x2))), 0)
        xmax = min(int(np.floor(max(x0, x1, x2))), width - 1)
        ymin = max(int(np.ceil(min(y0, y1, y2))), 0)
        ymax = min(int(np.floor(max(y0, y1, y2))), height - 1)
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
                mask[y, x] = 255
                if zbuf is not None:
                    z = (w0 * za + w1 * zb + w2 * zc) / area
                    if z < zbuf[y, x]:
                        zbuf[y, x] = z
                        ids[y, x] = f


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
    uv = np.ascontiguousarray(uv, dtype=np.float64)
    depth = np.ascontiguousarray(depth, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    mask = np.zeros((height, width), dtype=np.uint8)
    if zbuffer:
        zbuf = np.full((height, width), np.inf)
        ids = np.full((height, width), -1, dtype=np.int64)
        _raster(uv, depth, faces, width, height, zbuf, ids, mask)
        return mask, zbuf, ids
    _raster_mask(uv, depth, faces, width, height, mask)
    return mask


def _raster_mask_py(uv, depth, faces, width, height, mask):
    _raster(uv, depth, faces, width, height, None, None, mask)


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
