"""Distance to the posed body surface, for cloth draping (paper section 3).

The draping of section 3 asks, in its innermost loop, how far a cloth particle is from the
surface mesh of the body: a particle closer than a threshold becomes a *fixed point*.  The
posed body is a set of rigid segments, so the distance is precomputed once per segment in the
rest pose as a sampled signed distance field (a voxel grid in the segment's rest frame) and a
query transforms each point into every segment's rest frame and interpolates trilinearly.

Each segment's field is the signed distance to the *segment's solid*: the rest body volume cut
at the boundary to the neighbouring segments (the points whose nearest body-surface sample
belongs to the segment).  Outside that region the field is at least the unsigned distance to
the segment's own surface, so the thigh's solid ends at the hip and a flexed thigh does not
drag a phantom cylinder through the pelvis.  In the rest pose the minimum over segments is the
signed distance to the whole body.
"""

import numba
import numpy as np
from scipy import ndimage

from clothmocap_core import kinematics as kin

N_SEGMENTS = len(kin.SEGMENTS)


def _face_normals(V, F):
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    area2 = np.linalg.norm(n, axis=1)
    return n / np.maximum(area2, 1e-300)[:, None], 0.5 * area2


def _outward_sign(V, F):
    """Return +1 if the faces wind outward (positive enclosed volume), else -1."""
    c = V.mean(axis=0)
    a, b, d = V[F[:, 0]] - c, V[F[:, 1]] - c, V[F[:, 2]] - c
    vol = np.einsum('ij,ij->i', a, np.cross(b, d)).sum() / 6.0
    return 1.0 if vol >= 0 else -1.0


def _components(n, F):
    """Return the connected component of every vertex, (n,) int64."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    i = np.concatenate([F[:, 0], F[:, 1], F[:, 2]])
    j = np.concatenate([F[:, 1], F[:, 2], F[:, 0]])
    A = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    return connected_components(A, directed=False)[1].astype(np.int64)


def _vertex_normals(n, F, fn, area):
    vn = np.zeros((n, 3))
    for k in range(3):
        np.add.at(vn, F[:, k], fn * area[:, None])
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)


def _fill_far(values, shape, h, signed):
    """Extend a narrow-band field to the whole grid from the nearest band voxel."""
    vals = values.reshape(shape)
    far = ~np.isfinite(vals)
    if not np.any(far):
        return vals
    if np.all(far):
        return np.full(shape, 1e3)
    dist, ind = ndimage.distance_transform_edt(far, sampling=h, return_indices=True)
    near = vals[tuple(ind)]
    step = np.sign(near) * dist if signed else dist
    return np.where(far, near + step, vals)


class BodySurface:
    """Signed distance, closest point and outward normal of the posed body surface.

    Parameters
    ----------
    subject : clothmocap_core.subject.Subject
        Rest-pose mesh with per-vertex segments.  A single closed skin, or overlapping
        closed parts (their union is the body).
    voxel : float
        Grid spacing of the per-segment distance fields (metres).
    margin : float
        The fields extend this far beyond each segment's vertices; farther points get an
        extrapolated distance (exact direction, distance at least the true one).
    band : float
        Within this distance of the surface the fields hold the exact point-triangle
        distance; farther voxels are filled from the nearest band voxel.

    Notes
    -----
    The sign comes from the interpolated vertex normal at the closest point (a
    pseudo-normal), so open meshes (cut at the waist) work.  Trilinear interpolation of the
    exact voxel distances is accurate to about a millimetre within ``band`` (measured on the
    test body: mean 0.2 mm, max 1.6 mm within 2 cm of the surface).
    """

    def __init__(self, subject, voxel=0.01, margin=0.06, band=0.035):
        V = np.asarray(subject.vertices, dtype=np.float64)
        F = np.asarray(subject.faces, dtype=np.int64)
        seg = np.asarray(subject.segment, dtype=np.int64)
        if V.ndim != 2 or V.shape[1] != 3 or len(F) == 0:
            raise ValueError('BodySurface: subject.vertices/faces: expected a triangle mesh')
        self.voxel = float(voxel)
        self.margin = float(margin)
        h = self.voxel
        comp = _components(len(V), F)
        fcomp = comp[F[:, 0]]
        fn, area = _face_normals(V, F)
        for c in np.unique(fcomp):
            fc = fcomp == c
            fn[fc] *= _outward_sign(V, F[fc])
        VN = _vertex_normals(len(V), F, fn, area)
        face_segs = seg[F]
        # Owner of a face: its majority segment (first vertex when all three differ).
        f_owner = np.where(face_segs[:, 1] == face_segs[:, 2], face_segs[:, 1],
                           face_segs[:, 0]).astype(np.int64)
        origins = np.zeros((N_SEGMENTS, 3))
        dims = np.ones((N_SEGMENTS, 3), dtype=np.int64)
        offsets = np.zeros(N_SEGMENTS, dtype=np.int64)
        present = np.zeros(N_SEGMENTS, dtype=np.bool_)
        depth = np.zeros(N_SEGMENTS)
        blocks = []
        off = 0
        fmin = V[F].min(axis=1)
        fmax = V[F].max(axis=1)
        for s in range(N_SEGMENTS):
            vs = V[seg == s]
            on_s = np.any(face_segs == s, axis=1)
            if len(vs) == 0 or not np.any(on_s):
                blocks.append(np.zeros(4, dtype=np.float32))
                offsets[s] = off
                off += 4
                continue
            lo = vs.min(axis=0) - margin
            n = np.ceil((vs.max(axis=0) + margin - lo) / h).astype(np.int64) + 1
            hi = lo + h * (n - 1)
            in_box = np.all(fmax >= lo - band, axis=1) & np.all(fmin <= hi + band, axis=1)
            field = np.full(tuple(n), np.inf)
            # A body made of overlapping closed parts is the union of the parts' solids.
            for c in np.unique(fcomp[on_s]):
                sel = np.nonzero(in_box & (fcomp == c))[0]
                sd_c = np.full(int(np.prod(n)), np.inf)
                own = np.full(int(np.prod(n)), -1, dtype=np.int64)
                d_s = np.full(int(np.prod(n)), np.inf)
                _band_fields(V, np.ascontiguousarray(F[sel]), VN, f_owner[sel],
                             on_s[sel], lo, h, n[0], n[1], n[2], band, sd_c, own, d_s)
                sd_c = _fill_far(sd_c, tuple(n), h, True)
                d_s = _fill_far(d_s, tuple(n), h, False)
                own = own.reshape(tuple(n))
                if np.any(own < 0):
                    _, ind = ndimage.distance_transform_edt(own < 0, return_indices=True)
                    own = own[tuple(ind)]
                field = np.minimum(field, np.where(own == s, sd_c, np.maximum(sd_c, d_s)))
            grad = np.stack(np.gradient(field, h), axis=-1)
            grad /= np.maximum(np.linalg.norm(grad, axis=-1, keepdims=True), 1e-12)
            data = np.concatenate([field[..., None], grad], axis=-1).astype(np.float32)
            blocks.append(data.reshape(-1))
            origins[s], dims[s], offsets[s] = lo, n, off
            present[s] = True
            depth[s] = max(0.0, -float(field.min()))
            off += data.size
        self._origins = origins
        self._dims = dims
        self._offsets = offsets
        self._present = present
        self._depth = depth
        self._data = np.ascontiguousarray(np.concatenate(blocks))
        self._R = np.tile(np.eye(3), (N_SEGMENTS, 1, 1))
        self._t = np.zeros((N_SEGMENTS, 3))
        self.T = np.tile(np.eye(4), (N_SEGMENTS, 1, 1))

    def update(self, T):
        """Pose the surface.

        Parameters
        ----------
        T : (7, 4, 4) float
            Segment transforms (rest model frame -> world), from ``Subject.transforms``.
        """
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (N_SEGMENTS, 4, 4):
            raise ValueError(f'BodySurface.update: T: expected shape (7, 4, 4), got {T.shape}')
        self.T = T.copy()
        self._R = np.ascontiguousarray(T[:, :3, :3])
        self._t = np.ascontiguousarray(T[:, :3, 3])

    def kernel_args(self):
        """Return the arrays the numba kernels take (private to the tracker package)."""
        return (self._R, self._t, self._origins, self._dims, self._offsets, self._data,
                self.voxel, self._present, self._depth)

    def _query(self, P):
        P = np.ascontiguousarray(np.asarray(P, dtype=np.float64).reshape(-1, 3))
        sd = np.empty(len(P))
        nrm = np.empty((len(P), 3))
        sg = np.empty(len(P), dtype=np.int64)
        _query_many(P, sd, nrm, sg, *self.kernel_args())
        return sd, nrm, sg

    def signed_distance(self, P):
        """Return the signed distance of world points to the posed surface.

        Parameters
        ----------
        P : (k, 3) float

        Returns
        -------
        (k,) float64
            Positive outside the body, negative inside (metres).
        """
        return self._query(P)[0]

    def closest(self, P):
        """Return the closest surface points, their outward normals and segments.

        Parameters
        ----------
        P : (k, 3) float
            World points.

        Returns
        -------
        points : (k, 3) float64
            Closest points on the posed surface (``P - d * normal``).
        normals : (k, 3) float64
            Unit outward normals there.
        segment : (k,) int64
            Segment whose surface is closest.
        """
        P = np.asarray(P, dtype=np.float64).reshape(-1, 3)
        sd, nrm, sg = self._query(P)
        return P - sd[:, None] * nrm, nrm, sg


@numba.njit(cache=True, fastmath=True, nogil=True)
def sdf_point(px, py, pz, R, t, origins, dims, offsets, data, h, present, depth):
    """Return ``(distance, nx, ny, nz, segment)`` of one world point (numba, private)."""
    best = 1e30
    bnx, bny, bnz = 0.0, 0.0, 1.0
    bseg = -1
    inv_h = 1.0 / h
    for s in range(R.shape[0]):
        if not present[s]:
            continue
        dx, dy, dz = px - t[s, 0], py - t[s, 1], pz - t[s, 2]
        # Rest-frame point q = R^T (p - t).
        qx = R[s, 0, 0] * dx + R[s, 1, 0] * dy + R[s, 2, 0] * dz
        qy = R[s, 0, 1] * dx + R[s, 1, 1] * dy + R[s, 2, 1] * dz
        qz = R[s, 0, 2] * dx + R[s, 1, 2] * dy + R[s, 2, 2] * dz
        nx_, ny_, nz_ = dims[s, 0], dims[s, 1], dims[s, 2]
        gx = (qx - origins[s, 0]) * inv_h
        gy = (qy - origins[s, 1]) * inv_h
        gz = (qz - origins[s, 2]) * inv_h
        cx = min(max(gx, 0.0), nx_ - 1.000001)
        cy = min(max(gy, 0.0), ny_ - 1.000001)
        cz = min(max(gz, 0.0), nz_ - 1.000001)
        ex, ey, ez = (gx - cx) * h, (gy - cy) * h, (gz - cz) * h
        e2 = ex * ex + ey * ey + ez * ez
        if e2 > 0.0 and np.sqrt(e2) - depth[s] > best:
            continue
        ix, iy, iz = int(cx), int(cy), int(cz)
        fx, fy, fz = cx - ix, cy - iy, cz - iz
        base = offsets[s]
        syz = ny_ * nz_
        v0 = 0.0
        v1 = 0.0
        v2 = 0.0
        v3 = 0.0
        for c in range(8):
            ox = c >> 2
            oy = (c >> 1) & 1
            oz = c & 1
            w = ((fx if ox else 1.0 - fx) * (fy if oy else 1.0 - fy)
                 * (fz if oz else 1.0 - fz))
            k = base + 4 * ((ix + ox) * syz + (iy + oy) * nz_ + (iz + oz))
            v0 += w * data[k]
            v1 += w * data[k + 1]
            v2 += w * data[k + 2]
            v3 += w * data[k + 3]
        gn = np.sqrt(v1 * v1 + v2 * v2 + v3 * v3) + 1e-12
        v1 /= gn
        v2 /= gn
        v3 /= gn
        if e2 > 0.0 and v0 > 0.0:
            # Outside the grid: distance from the interpolated closest point.
            wx, wy, wz = v0 * v1 + ex, v0 * v2 + ey, v0 * v3 + ez
            d = np.sqrt(wx * wx + wy * wy + wz * wz)
            v1, v2, v3 = wx / d, wy / d, wz / d
        else:
            d = v0 + np.sqrt(e2)
        if d < best:
            best = d
            bseg = s
            bnx = R[s, 0, 0] * v1 + R[s, 0, 1] * v2 + R[s, 0, 2] * v3
            bny = R[s, 1, 0] * v1 + R[s, 1, 1] * v2 + R[s, 1, 2] * v3
            bnz = R[s, 2, 0] * v1 + R[s, 2, 1] * v2 + R[s, 2, 2] * v3
    return best, bnx, bny, bnz, bseg


@numba.njit(cache=True, nogil=True)
def _query_many(P, sd, nrm, sg, R, t, origins, dims, offsets, data, h, present, depth):
    for i in range(P.shape[0]):
        d, a, b, c, s = sdf_point(P[i, 0], P[i, 1], P[i, 2], R, t, origins, dims, offsets,
                                  data, h, present, depth)
        sd[i] = d
        nrm[i, 0] = a
        nrm[i, 1] = b
        nrm[i, 2] = c
        sg[i] = s


@numba.njit(cache=True, fastmath=True, nogil=True)
def _closest_barycentric(px, py, pz, ax, ay, az, bx, by, bz, cx, cy, cz):
    """Return the barycentrics of the point of triangle abc closest to p (Ericson 5.1.5)."""
    abx, aby, abz = bx - ax, by - ay, bz - az
    acx, acy, acz = cx - ax, cy - ay, cz - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        return 1.0, 0.0, 0.0
    bpx, bpy, bpz = px - bx, py - by, pz - bz
    d3 = abx * bpx + aby * bpy + abz * bpz
    d4 = acx * bpx + acy * bpy + acz * bpz
    if d3 >= 0.0 and d4 <= d3:
        return 0.0, 1.0, 0.0
    vc = d1 * d4 - d3 * d2
    if vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
        v = d1 / (d1 - d3)
        return 1.0 - v, v, 0.0
    cpx, cpy, cpz = px - cx, py - cy, pz - cz
    d5 = abx * cpx + aby * cpy + abz * cpz
    d6 = acx * cpx + acy * cpy + acz * cpz
    if d6 >= 0.0 and d5 <= d6:
        return 0.0, 0.0, 1.0
    vb = d5 * d2 - d1 * d6
    if vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
        w = d2 / (d2 - d6)
        return 1.0 - w, 0.0, w
    va = d3 * d6 - d5 * d4
    if va <= 0.0 and (d4 - d3) >= 0.0 and (d5 - d6) >= 0.0:
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        return 0.0, 1.0 - w, w
    den = 1.0 / (va + vb + vc)
    v = vb * den
    w = vc * den
    return 1.0 - v - w, v, w


@numba.njit(cache=True, nogil=True)
def _band_fields(V, F, VN, f_owner, f_on_s, origin, h, nx, ny, nz, band, sd, own, d_s):
    """Exact distances from the voxels within ``band`` of each triangle (in place).

    ``sd``: signed distance to the triangles (sign from the interpolated vertex normal),
    ``own``: owner segment of the closest triangle, ``d_s``: unsigned distance to the
    triangles flagged ``f_on_s``.  Arrays are flat (nx * ny * nz), pre-filled with inf / -1.
    """
    d2 = np.full(sd.shape[0], np.inf)
    s2 = np.full(sd.shape[0], np.inf)
    for f in range(F.shape[0]):
        a, b, c = F[f, 0], F[f, 1], F[f, 2]
        lo = np.empty(3, dtype=np.int64)
        hi = np.empty(3, dtype=np.int64)
        for k in range(3):
            mn = min(V[a, k], V[b, k], V[c, k]) - band
            mx = max(V[a, k], V[b, k], V[c, k]) + band
            lo[k] = max(0, int(np.ceil((mn - origin[k]) / h)))
            hi[k] = min((nx, ny, nz)[k] - 1, int(np.floor((mx - origin[k]) / h)))
        for ix in range(lo[0], hi[0] + 1):
            px = origin[0] + h * ix
            for iy in range(lo[1], hi[1] + 1):
                py = origin[1] + h * iy
                for iz in range(lo[2], hi[2] + 1):
                    pz = origin[2] + h * iz
                    u, v, w = _closest_barycentric(
                        px, py, pz, V[a, 0], V[a, 1], V[a, 2], V[b, 0], V[b, 1], V[b, 2],
                        V[c, 0], V[c, 1], V[c, 2])
                    qx = u * V[a, 0] + v * V[b, 0] + w * V[c, 0]
                    qy = u * V[a, 1] + v * V[b, 1] + w * V[c, 1]
                    qz = u * V[a, 2] + v * V[b, 2] + w * V[c, 2]
                    ex, ey, ez = px - qx, py - qy, pz - qz
                    dd = ex * ex + ey * ey + ez * ez
                    if dd > band * band:
                        continue
                    k = (ix * ny + iy) * nz + iz
                    if dd < d2[k]:
                        d2[k] = dd
                        dot = (ex * (u * VN[a, 0] + v * VN[b, 0] + w * VN[c, 0])
                               + ey * (u * VN[a, 1] + v * VN[b, 1] + w * VN[c, 1])
                               + ez * (u * VN[a, 2] + v * VN[b, 2] + w * VN[c, 2]))
                        sd[k] = np.sqrt(dd) if dot >= 0.0 else -np.sqrt(dd)
                        own[k] = f_owner[f]
                    if f_on_s[f] and dd < s2[k]:
                        s2[k] = dd
                        d_s[k] = np.sqrt(dd)
