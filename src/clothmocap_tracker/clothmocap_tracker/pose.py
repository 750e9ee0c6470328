"""Linearized point-line pose estimation for the kinematic chain (paper equations 4 and 5).

A model point ``X`` on segment ``s`` must lie on its image ray ``L = (n, m)``::

    (exp(theta xi^) exp(theta_1 xi_1^) ... exp(theta_k xi_k^) X)_3x1 x n - m = 0

Linearized around the current estimate, the point moves by::

    delta = omega x (X - c) + v + sum_j dtheta_j w_j' x (X - q_j')

with the root twist ``(omega, v)`` (about the centre ``c``) and each joint ``j`` on the point's
chain a zero-pitch twist with world axis ``w_j'`` through ``q_j'`` (the joint's twist mapped to
the current configuration by the adjoint of the transform preceding it).  With
``r = X x n - m`` the constraint becomes ``n x delta = r`` (three rows per correspondence), and one
weighted least-squares system gives the root twist and all joint angles together.  The update
is applied with the exponential map and the joint limits are enforced by an active set.
"""

from dataclasses import dataclass
import math

import numba
import numpy as np

from clothmocap_core import kinematics as kin

N_ROOT = 6
N_PARAMS = N_ROOT + kin.N_JOINTS

#: Offset added to the segment index of garment points: a cloth point hanging from segment
#: ``s`` has the code ``CLOTH + s``.
CLOTH = len(kin.SEGMENTS)
#: Joints that do not move the cloth hanging from their segment in the linearization: turning
#: a thigh about its own axis (hip rotation) or a foot does not turn the garment around it.
CLOTH_EXCLUDED = tuple(i for i, n in enumerate(kin.JOINT_NAMES)
                       if n.endswith('hip_rotation') or 'ankle' in n)

#: chain_mask[s, j] is True when joint j moves the points of segment code s (body segments,
#: then garment points by the segment they hang from).
CHAIN_MASK = np.zeros((2 * len(kin.SEGMENTS), kin.N_JOINTS), dtype=bool)
for _s, _chain in enumerate(kin.SEGMENT_CHAIN):
    CHAIN_MASK[_s, list(_chain)] = True
    CHAIN_MASK[CLOTH + _s, [j for j in _chain if j not in CLOTH_EXCLUDED]] = True


def world_joint_axes(M_root, theta, twists):
    """Return every joint's axis in the current world configuration.

    Parameters
    ----------
    M_root : (4, 4) float
    theta : (N_JOINTS,) float
    twists : (N_JOINTS, 6) float
        Rest-pose zero-pitch twists ``(w, -w x q)``.

    Returns
    -------
    w : (N_JOINTS, 3) float64
        Unit world axes ``w_j'``.
    q : (N_JOINTS, 3) float64
        A world point on each axis ``q_j'``.
    T : (7, 4, 4) float64
        Segment transforms (forward kinematics, as ``kinematics.segment_transforms``).
    """
    T = np.empty((len(kin.SEGMENTS), 4, 4))
    w = np.empty((kin.N_JOINTS, 3))
    q = np.empty((kin.N_JOINTS, 3))
    _world_joint_axes(np.ascontiguousarray(M_root, dtype=np.float64),
                      np.ascontiguousarray(theta, dtype=np.float64),
                      np.ascontiguousarray(twists, dtype=np.float64),
                      _SEG_PARENT, _SEG_JOINT_START, _SEG_JOINTS, w, q, T)
    return w, q, T


# The kinematic tree as flat arrays for the kernel: segment s has the joints
# _SEG_JOINTS[_SEG_JOINT_START[s]:_SEG_JOINT_START[s + 1]], in order.
_SEG_PARENT = np.array(kin.SEGMENT_PARENT, dtype=np.int64)
_SEG_JOINT_START = np.cumsum([0] + [len(j) for j in kin.SEGMENT_JOINTS]).astype(np.int64)
_SEG_JOINTS = np.array([j for js in kin.SEGMENT_JOINTS for j in js], dtype=np.int64)


@numba.njit(cache=True, nogil=True)
def _world_joint_axes(M_root, theta, twists, parent, start, joints, w, q, T):
    """Forward kinematics with the world joint axes (in place; see world_joint_axes)."""
    A = np.empty((4, 4))
    E = np.empty((4, 4))
    B = np.empty((4, 4))
    for s in range(parent.shape[0]):
        if parent[s] < 0:
            A[:, :] = M_root
        else:
            A[:, :] = T[parent[s]]
        for k in range(start[s], start[s + 1]):
            j = joints[k]
            nw = np.sqrt(twists[j, 0] ** 2 + twists[j, 1] ** 2 + twists[j, 2] ** 2)
            x, y, z = twists[j, 0] / nw, twists[j, 1] / nw, twists[j, 2] / nw
            v0, v1, v2 = twists[j, 3], twists[j, 4], twists[j, 5]
            # The axis point nearest the origin: q = w x v.
            q0, q1, q2 = y * v2 - z * v1, z * v0 - x * v2, x * v1 - y * v0
            for i in range(3):
                w[j, i] = A[i, 0] * x + A[i, 1] * y + A[i, 2] * z
                q[j, i] = A[i, 0] * q0 + A[i, 1] * q1 + A[i, 2] * q2 + A[i, 3]
            # exp(theta xi^) of the zero-pitch twist (Rodrigues), as _exp_zero_pitch.
            c, sn = math.cos(theta[j]), math.sin(theta[j])
            C = 1.0 - c
            E[0, 0], E[0, 1], E[0, 2] = c + x * x * C, x * y * C - z * sn, x * z * C + y * sn
            E[1, 0], E[1, 1], E[1, 2] = y * x * C + z * sn, c + y * y * C, y * z * C - x * sn
            E[2, 0], E[2, 1], E[2, 2] = z * x * C - y * sn, z * y * C + x * sn, c + z * z * C
            E[0, 3] = q0 - (E[0, 0] * q0 + E[0, 1] * q1 + E[0, 2] * q2)
            E[1, 3] = q1 - (E[1, 0] * q0 + E[1, 1] * q1 + E[1, 2] * q2)
            E[2, 3] = q2 - (E[2, 0] * q0 + E[2, 1] * q1 + E[2, 2] * q2)
            E[3, 0], E[3, 1], E[3, 2], E[3, 3] = 0.0, 0.0, 0.0, 1.0
            for i in range(4):
                for m in range(4):
                    B[i, m] = (A[i, 0] * E[0, m] + A[i, 1] * E[1, m] + A[i, 2] * E[2, m]
                               + A[i, 3] * E[3, m])
            A[:, :] = B
        T[s] = A


def _cross(a, b):
    """Return ``a x b`` along the last axis (broadcasting, without np.cross's overhead)."""
    return np.stack([a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
                     a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
                     a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]], axis=-1)


def jacobian(X, segment, n, w_axes, q_axes, center):
    """Return the linearized point-line rows ``A`` with ``A @ dx = n x delta``.

    Parameters
    ----------
    X : (k, 3) float
        Model points (world).
    segment : (k,) int
    n : (k, 3) float
        Line directions.
    w_axes, q_axes : (N_JOINTS, 3) float
        From :func:`world_joint_axes`.
    center : (3,) float
        Centre of the root rotation.

    Returns
    -------
    (k, 3, N_PARAMS) float64
        Parameter order: ``omega (3), v (3), dtheta (N_JOINTS)``.
    """
    X = np.asarray(X, dtype=np.float64)
    n = np.asarray(n, dtype=np.float64)
    k = len(X)
    A = np.empty((k, 3, N_PARAMS))
    d = X - center
    # n x (omega x d) = (n . d) omega - d (n . omega)
    nd = np.einsum('ki,ki->k', n, d)
    A[:, :, 0:3] = -d[:, :, None] * n[:, None, :]
    A[:, 0, 0] += nd
    A[:, 1, 1] += nd
    A[:, 2, 2] += nd
    # n x v = hat(n) v
    A[:, 0, 3], A[:, 0, 4], A[:, 0, 5] = 0.0, -n[:, 2], n[:, 1]
    A[:, 1, 3], A[:, 1, 4], A[:, 1, 5] = n[:, 2], 0.0, -n[:, 0]
    A[:, 2, 3], A[:, 2, 4], A[:, 2, 5] = -n[:, 1], n[:, 0], 0.0
    # n x (w_j' x (X - q_j')) for the joints on the point's chain
    cols = _cross(n[:, None, :], _cross(w_axes[None, :, :], X[:, None, :] - q_axes[None]))
    cols *= CHAIN_MASK[segment][..., None]
    A[:, :, N_ROOT:] = cols.transpose(0, 2, 1)
    return A


def tangent_rows(X, segment, n, a, w_axes, q_axes, center):
    """Return the point-line rows of :func:`jacobian` in the contour basis ``(a x n, a)``.

    Row ``k`` is ``(a_k x n_k) . A_k`` and row ``K + k`` is ``a_k . A_k`` with ``A_k`` the
    (3, N_PARAMS) block of :func:`jacobian` (the across- and along-contour components of
    ``n x delta``), computed without forming ``A``.

    Parameters
    ----------
    X, segment, n, w_axes, q_axes, center
        As for :func:`jacobian`.
    a : (K, 3) float
        Contour normal direction of each line (``Correspondences.a``).

    Returns
    -------
    (2 K, N_PARAMS) float64
    """
    X = np.ascontiguousarray(X, dtype=np.float64)
    out = np.empty((2 * len(X), N_PARAMS))
    _tangent_rows(X, np.ascontiguousarray(segment, dtype=np.int64),
                  np.ascontiguousarray(n, dtype=np.float64),
                  np.ascontiguousarray(a, dtype=np.float64),
                  np.ascontiguousarray(w_axes, dtype=np.float64),
                  np.ascontiguousarray(q_axes, dtype=np.float64),
                  np.asarray(center, dtype=np.float64), CHAIN_MASK, out)
    return out


@numba.njit(cache=True, nogil=True)
def _tangent_rows(X, segment, n, a, w_axes, q_axes, center, chain, out):
    """Fill ``out`` (2 K, N_PARAMS) with the rows of :func:`tangent_rows` (in place)."""
    K = X.shape[0]
    nj = w_axes.shape[0]
    for k in range(K):
        nx, ny, nz = n[k, 0], n[k, 1], n[k, 2]
        ax, ay, az = a[k, 0], a[k, 1], a[k, 2]
        bx, by, bz = ay * nz - az * ny, az * nx - ax * nz, ax * ny - ay * nx   # a x n
        dx, dy, dz = X[k, 0] - center[0], X[k, 1] - center[1], X[k, 2] - center[2]
        nd = nx * dx + ny * dy + nz * dz
        # omega columns: A[i, p] = nd delta_ip - d_i n_p
        bd = bx * dx + by * dy + bz * dz
        ad = ax * dx + ay * dy + az * dz
        out[k, 0] = bx * nd - bd * nx
        out[k, 1] = by * nd - bd * ny
        out[k, 2] = bz * nd - bd * nz
        out[K + k, 0] = ax * nd - ad * nx
        out[K + k, 1] = ay * nd - ad * ny
        out[K + k, 2] = az * nd - ad * nz
        # v columns: b . (n x e_p), the rows of hat(n) weighted by b.
        out[k, 3] = by * nz - bz * ny
        out[k, 4] = bz * nx - bx * nz
        out[k, 5] = bx * ny - by * nx
        out[K + k, 3] = ay * nz - az * ny
        out[K + k, 4] = az * nx - ax * nz
        out[K + k, 5] = ax * ny - ay * nx
        s = segment[k]
        for j in range(nj):
            if not chain[s, j]:
                out[k, N_ROOT + j] = 0.0
                out[K + k, N_ROOT + j] = 0.0
                continue
            ux = X[k, 0] - q_axes[j, 0]
            uy = X[k, 1] - q_axes[j, 1]
            uz = X[k, 2] - q_axes[j, 2]
            wx, wy, wz = w_axes[j, 0], w_axes[j, 1], w_axes[j, 2]
            cx, cy, cz = wy * uz - wz * uy, wz * ux - wx * uz, wx * uy - wy * ux
            # column n x c
            ex, ey, ez = ny * cz - nz * cy, nz * cx - nx * cz, nx * cy - ny * cx
            out[k, N_ROOT + j] = bx * ex + by * ey + bz * ez
            out[K + k, N_ROOT + j] = ax * ex + ay * ey + az * ez


def point_jacobian(X, segment, w_axes, q_axes, center):
    """Return ``G`` with ``delta = G @ dx``: the linearized motion of the points themselves.

    Parameters are as for :func:`jacobian`.

    Returns
    -------
    (k, 3, N_PARAMS) float64
    """
    X = np.asarray(X, dtype=np.float64)
    G = np.zeros((len(X), 3, N_PARAMS))
    d = X - center
    G[:, 0, 1], G[:, 0, 2] = d[:, 2], -d[:, 1]
    G[:, 1, 0], G[:, 1, 2] = -d[:, 2], d[:, 0]
    G[:, 2, 0], G[:, 2, 1] = d[:, 1], -d[:, 0]
    G[:, 0, 3] = G[:, 1, 4] = G[:, 2, 5] = 1.0
    cols = _cross(w_axes[None, :, :], X[:, None, :] - q_axes[None])
    cols *= CHAIN_MASK[segment][..., None]
    G[:, :, N_ROOT:] = cols.transpose(0, 2, 1)
    return G


def floor_terms(X, segment, M_root, theta, twists, center, floor_z=0.0, weight=1.0,
                axes=None):
    """Return normal-equation terms keeping model points above the floor.

    A point below ``floor_z`` gets the residual ``floor_z - z`` on its vertical motion (a
    one-sided constraint: points above the floor add nothing).

    Returns
    -------
    H : (N_PARAMS, N_PARAMS) float64
    g : (N_PARAMS,) float64
    n_below : int
    """
    X = np.asarray(X, dtype=np.float64)
    below = X[:, 2] < floor_z
    H = np.zeros((N_PARAMS, N_PARAMS))
    g = np.zeros(N_PARAMS)
    k = int(below.sum())
    if k == 0:
        return H, g, 0
    if axes is None:
        w_axes, q_axes, _ = world_joint_axes(M_root, theta, twists)
    else:
        w_axes, q_axes = axes
    rows = point_jacobian(X[below], segment[below], w_axes, q_axes, center)[:, 2, :]
    r = floor_z - X[below, 2]
    wt = weight / max(k, 8)
    H = wt * rows.T @ rows
    g = wt * rows.T @ r
    return H, g, k


def upright_terms(M_root, weight, up=(0.0, 0.0, 1.0)):
    """Return normal-equation terms of a soft prior keeping the root's z axis along ``up``.

    The root's up axis ``u = R e_z`` moves with the rotational step ``omega`` (world frame) as
    ``u + omega x u``; the residual ``up - u`` is weighted by ``weight``.

    Parameters
    ----------
    M_root : (4, 4) float
    weight : float
        m^2/rad^2, like the joint priors of :class:`SolveParams`.
    up : (3,) float
        Target direction of the root's z axis (unit): the world's vertical, or the last
        frame's axis (a prior on the change of pelvis tilt only).

    Returns
    -------
    H : (N_PARAMS, N_PARAMS) float64
    g : (N_PARAMS,) float64
    """
    u = np.asarray(M_root, dtype=np.float64)[:3, 2]
    J = -np.array([[0.0, -u[2], u[1]], [u[2], 0.0, -u[0]], [-u[1], u[0], 0.0]])
    H = np.zeros((N_PARAMS, N_PARAMS))
    g = np.zeros(N_PARAMS)
    H[:3, :3] = weight * J.T @ J
    g[:3] = weight * J.T @ (np.asarray(up, dtype=np.float64) - u)
    return H, g


def median(values):
    """Return ``np.median(values)`` (of the flattened array): the same value, several times faster.

    ``np.median`` costs about 50 us a call whatever the size (its generic reduction and NaN
    check); the registration takes about a hundred medians a frame (each camera's pair
    distances in every iteration, the Huber scale), about 4 % of the tracker node's CPU.
    Here one ``np.partition`` around the middle (and the last element, where NaNs go:
    a NaN anywhere gives NaN, as numpy's) and numpy's arithmetic on the one or two middle
    values: 4-14 us for 7-1,500 values.  Other dtypes than float, int and uint, and empty
    arrays, go to ``np.median`` itself.

    Parameters
    ----------
    values : array_like

    Returns
    -------
    numpy scalar
        Of ``np.median``'s dtype: the input's float type, float64 for integers.
    """
    a = np.asarray(values).ravel()
    n = a.size
    if n == 0 or a.dtype.kind not in 'fiu':
        return np.median(a)
    k = n // 2
    part = np.partition(a, (k, n - 1) if n % 2 else (k - 1, k, n - 1))
    if a.dtype.kind == 'f':
        if np.isnan(part[-1]):
            return part[-1]
        return part[k] if n % 2 else (part[k - 1] + part[k]) / 2
    if n % 2:
        return np.float64(part[k])
    return (np.float64(part[k - 1]) + np.float64(part[k])) / 2


def residual(X, n, m):
    """Return the point-line residuals ``r = X x n - m``, (k, 3); ``|r|`` is the distance."""
    return _cross(np.asarray(X, dtype=np.float64), n) - m


@dataclass
class SolveParams:
    """Parameters of one linearized solve.

    Attributes
    ----------
    damping : float
        Levenberg-Marquardt damping relative to the diagonal.
    huber_scale : float
        Huber threshold as a multiple of the median point-line distance.
    huber_min : float
        Lower bound of the Huber threshold, m.
    prior_weight : (N_JOINTS,) float or float
        Weight of the soft prior pulling the joint angles toward the prediction (m^2/rad^2).
    root_prior_weight : float
        Weight of the prior on the root twist (m^2 per rad^2 and per m^2).
    max_rotation_step : float
        Largest joint or root rotation per iteration, rad.
    max_translation_step : float
        Largest root translation per iteration, m.
    neutral_weight : (N_JOINTS,) float or float
        Weight of a prior pulling joint angles toward 0 (the rest pose), m^2/rad^2: for
        joints the silhouettes barely observe (hip rotation of a straight leg under a skirt).
    tangent_weight : float
        Weight of the residual component along the image contour relative to the component
        across it (1: the plain point-line distance; closest-point pairs slide along the
        contour, so their along-contour residual is mostly matching error).
    """

    damping: float = 1e-3
    huber_scale: float = 2.0
    huber_min: float = 0.004
    prior_weight: float = 2e-4
    root_prior_weight: float = 1e-4
    max_rotation_step: float = 0.35
    max_translation_step: float = 0.15
    tangent_weight: float = 0.1
    neutral_weight: object = 0.0


def normal_equations(corr, M_root, theta, twists, center, params=SolveParams(), axes=None):
    """Build the robustly weighted normal equations of the point-line constraints.

    ``axes = (w, q)`` from :func:`world_joint_axes` may be passed to avoid recomputing them.

    Returns
    -------
    H : (N_PARAMS, N_PARAMS) float64
    g : (N_PARAMS,) float64
    cost : float
        Weighted mean squared point-line distance, m^2.
    """
    if axes is None:
        w_axes, q_axes, _ = world_joint_axes(M_root, theta, twists)
    else:
        w_axes, q_axes = axes
    r = residual(corr.points, corr.n, corr.m)
    dist = np.linalg.norm(r, axis=1)
    delta = max(params.huber_scale * float(median(dist)) if len(dist) else 0.0,
                params.huber_min)
    robust = np.where(dist <= delta, 1.0, delta / np.maximum(dist, 1e-12))
    wt = corr.weight * robust
    a = getattr(corr, 'a', None)
    if a is None or params.tangent_weight >= 1.0:
        A2 = jacobian(corr.points, corr.segment, corr.n, w_axes, q_axes, center).reshape(
            -1, N_PARAMS)
        w3 = np.repeat(wt, 3)
        rr = r.reshape(-1)
    else:
        # Rows in the basis (a x n, a, n) of the residual space: a displacement across the
        # image contour shows along a x n, one along the contour along a, and n x delta has no
        # component along n.  The along-contour row gets the smaller tangent weight.
        b1 = _cross(a, corr.n)
        A2 = tangent_rows(corr.points, corr.segment, corr.n, a, w_axes, q_axes, center)
        rr = np.concatenate([np.sum(b1 * r, axis=1), np.sum(a * r, axis=1)])
        w3 = np.concatenate([wt, wt * params.tangent_weight])
    Aw = A2 * w3[:, None]
    H = Aw.T @ A2
    g = Aw.T @ rr
    cost = float(np.sum(wt * dist ** 2) / max(np.sum(wt), 1e-300))
    return H, g, cost


def solve_step(H, g, theta, lower, upper, theta_prior=None, params=SolveParams(),
               locked=None):
    """Solve the damped system for the parameter update, respecting joint limits.

    Parameters
    ----------
    H, g : from :func:`normal_equations`
    theta : (N_JOINTS,) float
        Current joint angles.
    lower, upper : (N_JOINTS,) float
        Joint limits, rad.
    theta_prior : (N_JOINTS,) float, optional
        Predicted joint angles the soft prior pulls toward.
    locked : (N_JOINTS,) bool, optional
        Joints held at their current value.

    Returns
    -------
    dx : (N_PARAMS,) float64
        ``(omega, v, dtheta)``; ``theta + dtheta`` lies within the limits.
    """
    H = H.copy()
    g = g.copy()
    pw = np.broadcast_to(np.asarray(params.prior_weight, dtype=np.float64), (kin.N_JOINTS,))
    idx = np.arange(N_ROOT, N_PARAMS)
    H[idx, idx] += pw
    if theta_prior is not None:
        g[N_ROOT:] += pw * (theta_prior - theta)
    nw = np.broadcast_to(np.asarray(params.neutral_weight, dtype=np.float64), (kin.N_JOINTS,))
    H[idx, idx] += nw
    g[N_ROOT:] -= nw * theta
    H[np.arange(N_ROOT), np.arange(N_ROOT)] += params.root_prior_weight
    H[np.diag_indices(N_PARAMS)] *= 1.0 + params.damping
    lo = lower - theta
    hi = upper - theta
    fixed = np.zeros(N_PARAMS, dtype=bool)
    value = np.zeros(N_PARAMS)
    if locked is not None:
        fixed[N_ROOT:] = locked
    dx = np.zeros(N_PARAMS)
    for _ in range(kin.N_JOINTS + 1):
        free = ~fixed
        rhs = g[free] - H[np.ix_(free, fixed)] @ value[fixed]
        try:
            sol = np.linalg.solve(H[np.ix_(free, free)], rhs)
        except np.linalg.LinAlgError:
            sol = np.linalg.lstsq(H[np.ix_(free, free)], rhs, rcond=None)[0]
        dx = value.copy()
        dx[free] = sol
        dth = dx[N_ROOT:]
        below = (dth < lo - 1e-12) & ~fixed[N_ROOT:]
        above = (dth > hi + 1e-12) & ~fixed[N_ROOT:]
        if not (below.any() or above.any()):
            break
        # Fix the most violating joints at their bound and re-solve the rest.
        viol = np.where(below, lo - dth, 0.0) + np.where(above, dth - hi, 0.0)
        j = int(np.argmax(viol))
        fixed[N_ROOT + j] = True
        value[N_ROOT + j] = lo[j] if below[j] else hi[j]
    dx[N_ROOT:] = np.clip(dx[N_ROOT:], lo, hi)
    return _limit_step(dx, lo, hi, params)


def _limit_step(dx, lo, hi, params):
    rot = max(np.linalg.norm(dx[:3]), np.abs(dx[N_ROOT:]).max(initial=0.0))
    tr = np.linalg.norm(dx[3:6])
    s = min(1.0, params.max_rotation_step / max(rot, 1e-12),
            params.max_translation_step / max(tr, 1e-12))
    return dx * s


def apply_step(M_root, theta, dx, center):
    """Apply the update with the exponential map.

    ``M_root' = exp(xi^) M_root`` with the world twist ``xi = (omega, v - omega x c)`` (the
    rotation is about ``c``) and ``theta' = theta + dtheta``.

    Returns
    -------
    M_root : (4, 4) float64
    theta : (N_JOINTS,) float64
    """
    omega, v = dx[:3], dx[3:6]
    xi = np.concatenate([omega, v - np.cross(omega, center)])
    return kin.twist_exp(xi) @ M_root, theta + dx[N_ROOT:]


def root_center(subject, M_root):
    """Return the world position of the pelvis joint centre (the root rotation centre)."""
    return M_root[:3, :3] @ np.asarray(subject.joints['pelvis']) + M_root[:3, 3]
