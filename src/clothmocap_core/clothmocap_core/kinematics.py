"""Twists, exponential maps and the kinematic chain of the lower body (paper section 2.2).

A rigid motion is ``M = exp(theta xi^)`` with the twist ``xi = (w, v)`` (equation 3); a joint is
a zero-pitch twist with unit axis ``w`` through a point ``q``: ``v = -w x q``.  A rest-pose point
``X`` on segment ``s`` moves to ``X' = M_root exp(th_1 xi_1) ... exp(th_k xi_k) X`` over the joints
on the chain from the pelvis to ``s`` (data contract, "Kinematics and joint names").
"""

import numpy as np

#: Body segments and their index (the PLY ``segment`` vertex property).
SEGMENTS = ('pelvis', 'left_thigh', 'left_shank', 'left_foot',
            'right_thigh', 'right_shank', 'right_foot')
PELVIS, LEFT_THIGH, LEFT_SHANK, LEFT_FOOT, RIGHT_THIGH, RIGHT_SHANK, RIGHT_FOOT = range(7)

#: Joint centres named in subject.yaml.
JOINT_CENTRES = ('pelvis', 'left_hip', 'left_knee', 'left_ankle',
                 'right_hip', 'right_knee', 'right_ankle')

#: The contract's joint table, chain order per leg: (name, axis w in the model frame, centre,
#: segment the joint moves).
JOINT_TABLE = (
    ('left_hip_flexion', (0.0, -1.0, 0.0), 'left_hip', LEFT_THIGH),
    ('left_hip_abduction', (1.0, 0.0, 0.0), 'left_hip', LEFT_THIGH),
    ('left_hip_rotation', (0.0, 0.0, -1.0), 'left_hip', LEFT_THIGH),
    ('left_knee_flexion', (0.0, 1.0, 0.0), 'left_knee', LEFT_SHANK),
    ('left_ankle_flexion', (0.0, -1.0, 0.0), 'left_ankle', LEFT_FOOT),
    ('right_hip_flexion', (0.0, -1.0, 0.0), 'right_hip', RIGHT_THIGH),
    ('right_hip_abduction', (-1.0, 0.0, 0.0), 'right_hip', RIGHT_THIGH),
    ('right_hip_rotation', (0.0, 0.0, 1.0), 'right_hip', RIGHT_THIGH),
    ('right_knee_flexion', (0.0, 1.0, 0.0), 'right_knee', RIGHT_SHANK),
    ('right_ankle_flexion', (0.0, -1.0, 0.0), 'right_ankle', RIGHT_FOOT),
)
JOINT_NAMES = tuple(j[0] for j in JOINT_TABLE)
N_JOINTS = len(JOINT_TABLE)
#: The eight hip and knee joints every output must carry.
REQUIRED_JOINTS = tuple(n for n in JOINT_NAMES if 'ankle' not in n)

#: Joints acting on each segment, in chain order (indices into JOINT_NAMES).
SEGMENT_CHAIN = (
    (),
    (0, 1, 2), (0, 1, 2, 3), (0, 1, 2, 3, 4),
    (5, 6, 7), (5, 6, 7, 8), (5, 6, 7, 8, 9),
)
#: Parent of each segment in the tree (-1 for the pelvis).
SEGMENT_PARENT = (-1, PELVIS, LEFT_THIGH, LEFT_SHANK, PELVIS, RIGHT_THIGH, RIGHT_SHANK)
#: The joints that move each segment relative to its parent.
SEGMENT_JOINTS = ((), (0, 1, 2), (3,), (4,), (5, 6, 7), (8,), (9,))

#: Anatomical joint limits in degrees (lower, upper), per joint kind.
DEFAULT_LIMITS_DEG = {
    'hip_flexion': (-30.0, 130.0),
    'hip_abduction': (-30.0, 50.0),
    'hip_rotation': (-45.0, 45.0),
    'knee_flexion': (-5.0, 150.0),
    'ankle_flexion': (-50.0, 30.0),
}


def joint_kind(name):
    """Return the kind of a joint name (``left_hip_flexion`` -> ``hip_flexion``)."""
    return name.split('_', 1)[1]


def joint_limits(limits_deg=None):
    """Return the joint limits in radians.

    Parameters
    ----------
    limits_deg : dict, optional
        Kind -> (lower, upper) degrees overriding :data:`DEFAULT_LIMITS_DEG`.

    Returns
    -------
    lower, upper : (N_JOINTS,) float64
    """
    table = dict(DEFAULT_LIMITS_DEG)
    table.update(limits_deg or {})
    lo = np.array([table[joint_kind(n)][0] for n in JOINT_NAMES])
    hi = np.array([table[joint_kind(n)][1] for n in JOINT_NAMES])
    return np.radians(lo), np.radians(hi)


def hat(w):
    """Return the skew-symmetric matrix of ``w`` (equation 2).

    Parameters
    ----------
    w : (3,) float

    Returns
    -------
    (3, 3) float64
        ``hat(w) @ x == cross(w, x)``.
    """
    w1, w2, w3 = w
    return np.array([[0.0, -w3, w2], [w3, 0.0, -w1], [-w2, w1, 0.0]])


def twist_matrix(xi):
    """Return the 4x4 matrix form of the twist ``xi = (w, v)`` (equation 3)."""
    X = np.zeros((4, 4))
    X[:3, :3] = hat(xi[:3])
    X[:3, 3] = xi[3:]
    return X


def rodrigues(w, theta):
    """Return ``exp(theta hat(w))`` by the Rodrigues formula.

    Parameters
    ----------
    w : (3,) float
        Rotation axis (any length: the rotation angle is ``theta * |w|``).
    theta : float

    Returns
    -------
    (3, 3) float64
    """
    w = np.asarray(w, dtype=np.float64)
    angle = theta * np.linalg.norm(w)
    if angle == 0.0:
        return np.eye(3)
    k = w / np.linalg.norm(w)
    K = hat(k)
    return np.eye(3) + np.sin(angle) * K + (1.0 - np.cos(angle)) * (K @ K)


def twist_exp(xi, theta=1.0):
    """Return the rigid motion ``exp(theta xi^)`` in SE(3).

    Parameters
    ----------
    xi : (6,) float
        Twist ``(w, v)``.  For ``|w| = 1`` this is a screw motion (Rodrigues formula);
        ``w = 0`` is a pure translation ``theta v``.
    theta : float

    Returns
    -------
    (4, 4) float64
    """
    xi = np.asarray(xi, dtype=np.float64)
    w, v = xi[:3], xi[3:]
    M = np.eye(4)
    nw = np.linalg.norm(w)
    if nw < 1e-12:
        M[:3, 3] = theta * v
        return M
    # Scale so that the axis is a unit vector (theta absorbs |w|).
    angle = theta * nw
    k, vk = w / nw, v / nw
    R = rodrigues(k, angle)
    M[:3, :3] = R
    M[:3, 3] = (np.eye(3) - R) @ np.cross(k, vk) + k * (k @ vk) * angle
    return M


def log_rotation(R):
    """Return the rotation vector ``w * angle`` of a rotation matrix (inverse of Rodrigues)."""
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(c)
    if angle < 1e-9:
        return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    if np.pi - angle < 1e-6:
        # Near pi: axis from the symmetric part.
        A = (R + np.eye(3)) / 2.0
        k = np.sqrt(np.clip(np.diag(A), 0.0, None))
        i = int(np.argmax(k))
        k = A[i] / k[i]
        return k / np.linalg.norm(k) * angle
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w / (2.0 * np.sin(angle)) * angle


def joint_twists(joints):
    """Return the zero-pitch twists of the contract's joint table.

    Parameters
    ----------
    joints : dict
        Joint centre name -> (3,) rest-pose position (model frame).

    Returns
    -------
    (N_JOINTS, 6) float64
        Row ``j`` is ``(w_j, -w_j x q_j)``.
    """
    xis = np.zeros((N_JOINTS, 6))
    for j, (_, w, centre, _) in enumerate(JOINT_TABLE):
        w = np.asarray(w)
        q = np.asarray(joints[centre], dtype=np.float64)
        xis[j, :3] = w
        xis[j, 3:] = -np.cross(w, q)
    return xis


def segment_transforms(M_root, theta, twists):
    """Forward kinematics: the world transform of every segment.

    Parameters
    ----------
    M_root : (4, 4) float
        Root pose (model frame -> world).
    theta : (N_JOINTS,) float
        Joint angles in radians (contract order).
    twists : (N_JOINTS, 6) float
        From :func:`joint_twists`.

    Returns
    -------
    (7, 4, 4) float64
        ``T[s]`` maps a rest-pose model point of segment ``s`` to the world.
    """
    E = [twist_exp(twists[j], theta[j]) for j in range(N_JOINTS)]
    T = np.empty((len(SEGMENTS), 4, 4))
    for s in range(len(SEGMENTS)):
        parent = SEGMENT_PARENT[s]
        A = np.asarray(M_root, dtype=np.float64) if parent < 0 else T[parent]
        for j in SEGMENT_JOINTS[s]:
            A = A @ E[j]
        T[s] = A
    return T


def transform_points(T, X, segment=None):
    """Apply per-segment rigid motions to points.

    Parameters
    ----------
    T : (4, 4) or (S, 4, 4) float
        One transform, or one per segment.
    X : (n, 3) float
    segment : (n,) int, optional
        Segment of each point (required when ``T`` is per segment).

    Returns
    -------
    (n, 3) float64
    """
    X = np.asarray(X, dtype=np.float64)
    T = np.asarray(T, dtype=np.float64)
    if T.ndim == 2:
        return X @ T[:3, :3].T + T[:3, 3]
    R = T[segment, :3, :3]
    return np.einsum('nij,nj->ni', R, X) + T[segment, :3, 3]


def pose_from_rt(R, t):
    """Return the 4x4 rigid motion with rotation ``R`` and translation ``t``."""
    M = np.eye(4)
    M[:3, :3] = R
    M[:3, 3] = t
    return M


def quaternion_from_matrix(R):
    """Return the unit quaternion ``(x, y, z, w)`` of a rotation matrix (ROS order)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def matrix_from_quaternion(q):
    """Return the rotation matrix of a quaternion ``(x, y, z, w)`` (normalized first)."""
    x, y, z, w = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])
