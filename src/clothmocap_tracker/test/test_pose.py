"""Exponential map, Rodrigues and the linearized point-line pose solve.

The solver is checked against model points posed by hand (explicit rotations about the joint
centres, composed in the order the contract's chain prescribes), not by the solver's own
forward kinematics, so a convention error (axis sign, composition order, adjoint) shows.
"""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from clothmocap_core import kinematics as kin
from clothmocap_tracker import pose as P
from clothmocap_tracker import synthetic_scene as ss
from clothmocap_tracker.correspondences import Correspondences


@pytest.mark.parametrize('seed', range(5))
def test_rodrigues_and_exp_against_reference(seed):
    rng = np.random.default_rng(seed)
    w = rng.normal(size=3)
    w /= np.linalg.norm(w)
    theta = rng.uniform(-3.0, 3.0)
    ref = Rotation.from_rotvec(w * theta).as_matrix()
    assert np.allclose(kin.rodrigues(w, theta), ref, atol=1e-12)
    xi = np.concatenate([w, rng.normal(size=3)])          # a screw with pitch
    assert np.allclose(kin.twist_exp(xi, theta), expm(kin.twist_matrix(xi) * theta), atol=1e-10)
    q = rng.normal(size=3)                                # a zero-pitch joint through q
    xi = np.concatenate([w, -np.cross(w, q)])
    M = kin.twist_exp(xi, theta)
    assert np.allclose(M @ np.r_[q, 1.0], np.r_[q, 1.0])  # the axis point stays put
    assert np.allclose(M, expm(kin.twist_matrix(xi) * theta), atol=1e-10)


def _rot_about(axis, centre, angle, X):
    """Rotate points ``X`` by ``angle`` about the line through ``centre`` along ``axis``."""
    R = Rotation.from_rotvec(np.asarray(axis, float) * angle).as_matrix()
    return (X - centre) @ R.T + centre


def hand_pose(subject, R_root, t_root, theta, X, segment):
    """Pose rest-pose points by explicit rotations (innermost joint first), then the root."""
    Y = np.array(X, dtype=np.float64)
    for s in range(len(kin.SEGMENTS)):
        sel = segment == s
        if not sel.any():
            continue
        for j in reversed(kin.SEGMENT_CHAIN[s]):
            _, axis, centre, _ = kin.JOINT_TABLE[j]
            Y[sel] = _rot_about(axis, subject.joints[centre], theta[j], Y[sel])
    return Y @ R_root.T + t_root


def test_hand_pose_matches_anatomical_signs():
    s = ss.make_subject()
    th = np.zeros(kin.N_JOINTS)
    knee_l, ankle_l = s.joints['left_knee'], s.joints['left_ankle']
    I3, z3 = np.eye(3), np.zeros(3)
    th[0] = 0.5    # left hip flexion: the knee moves forward (+x)
    assert hand_pose(s, I3, z3, th, knee_l[None], np.array([kin.LEFT_SHANK]))[0, 0] > 0.1
    th[:] = 0.0
    th[1] = 0.3    # left hip abduction: the knee moves out (+y)
    assert hand_pose(s, I3, z3, th, knee_l[None], np.array([kin.LEFT_SHANK]))[0, 1] > 0.15
    th[:] = 0.0
    th[6] = 0.3    # right hip abduction: the right knee moves out (-y)
    knee_r = s.joints['right_knee']
    assert hand_pose(s, I3, z3, th, knee_r[None], np.array([kin.RIGHT_SHANK]))[0, 1] < -0.15
    th[:] = 0.0
    th[3] = 0.8    # left knee flexion: the ankle moves backward (-x)
    assert hand_pose(s, I3, z3, th, ankle_l[None], np.array([kin.LEFT_FOOT]))[0, 0] < -0.2


def _solve(subject, X_rest, seg, n, m, M, th, iterations=12, lower=None, upper=None,
           locked=None):
    lo, hi = kin.joint_limits()
    lo = lo - 10 if lower is None else lower
    hi = hi + 10 if upper is None else upper
    prm = P.SolveParams(damping=0.0, prior_weight=0.0, root_prior_weight=0.0,
                        max_rotation_step=1.0, max_translation_step=1.0)
    k = len(X_rest)
    for _ in range(iterations):
        X = kin.transform_points(subject.transforms(M, th), X_rest, seg)
        corr = Correspondences(X, seg, n, m, None, np.full(k, 1.0 / k), np.zeros(k, np.int64),
                               np.zeros(k))
        c = P.root_center(subject, M)
        H, g, _ = P.normal_equations(corr, M, th, subject.twists, c, prm)
        dx = P.solve_step(H, g, th, lo, hi, None, prm, locked=locked)
        M, th = P.apply_step(M, th, dx, c)
    return M, th


def _lines_through(Y, rng):
    n = rng.normal(size=Y.shape)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return n, np.cross(Y, n)


@pytest.mark.parametrize('seed', range(3))
def test_root_only_recovered_exactly(seed):
    rng = np.random.default_rng(seed)
    s = ss.make_subject()
    idx = rng.choice(len(s.vertices), 150, replace=False)
    X, seg = s.vertices[idx], s.segment[idx]
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.3).as_matrix()
    t = rng.normal(size=3) * 0.3
    zero = np.zeros(kin.N_JOINTS)
    n, m = _lines_through(hand_pose(s, R, t, zero, X, seg), rng)
    M, th = _solve(s, X, seg, n, m, np.eye(4), zero, locked=np.ones(kin.N_JOINTS, bool))
    assert np.allclose(M[:3, :3], R, atol=1e-9)
    assert np.allclose(M[:3, 3], t, atol=1e-9)
    assert np.all(th == 0.0)


@pytest.mark.parametrize('seed', range(4))
def test_root_and_joints_recovered_exactly(seed):
    rng = np.random.default_rng(10 + seed)
    s = ss.make_subject()
    idx = rng.choice(len(s.vertices), 500, replace=False)
    X, seg = s.vertices[idx], s.segment[idx]
    R = Rotation.from_rotvec(rng.normal(size=3) * 0.25).as_matrix()
    t = np.r_[rng.normal(size=2), 0.02]
    theta = rng.uniform(-0.4, 0.6, kin.N_JOINTS)
    n, m = _lines_through(hand_pose(s, R, t, theta, X, seg), rng)
    M0 = kin.pose_from_rt(Rotation.from_rotvec(rng.normal(size=3) * 0.05).as_matrix()
                          @ R, t + rng.normal(size=3) * 0.03)
    M, th = _solve(s, X, seg, n, m, M0, np.zeros(kin.N_JOINTS))
    assert np.allclose(th, theta, atol=1e-8)
    assert np.allclose(M[:3, :3], R, atol=1e-8)
    assert np.allclose(M[:3, 3], t, atol=1e-8)


def test_joint_limits_hold():
    rng = np.random.default_rng(3)
    s = ss.make_subject()
    idx = rng.choice(len(s.vertices), 500, replace=False)
    X, seg = s.vertices[idx], s.segment[idx]
    theta = np.zeros(kin.N_JOINTS)
    theta[3] = np.radians(-25.0)    # knee hyperextension beyond the -5 deg limit
    theta[0] = np.radians(40.0)
    theta[7] = np.radians(60.0)     # hip rotation beyond 45 deg
    n, m = _lines_through(hand_pose(s, np.eye(3), np.zeros(3), theta, X, seg), rng)
    lo, hi = kin.joint_limits()
    M, th = _solve(s, X, seg, n, m, np.eye(4), np.zeros(kin.N_JOINTS), lower=lo, upper=hi)
    assert np.all(th >= lo - 1e-12) and np.all(th <= hi + 1e-12)
    assert th[3] == pytest.approx(lo[3])
    assert th[7] == pytest.approx(hi[7])
    # Without the limits the same data give the true (out-of-range) angles back.
    M, th = _solve(s, X, seg, n, m, np.eye(4), np.zeros(kin.N_JOINTS))
    assert np.allclose(th, theta, atol=1e-8)


def test_world_joint_axes_follow_the_chain():
    s = ss.make_subject()
    th = np.zeros(kin.N_JOINTS)
    th[0] = np.pi / 2                   # left hip flexed 90 deg
    w, q, _ = P.world_joint_axes(np.eye(4), th, s.twists)
    # The knee axis stays along y; the knee centre moves forward to hip height.
    assert np.allclose(np.abs(w[3]), (0, 1, 0), atol=1e-12)
    hip, knee = s.joints['left_hip'], s.joints['left_knee']
    assert q[3][0] == pytest.approx(hip[2] - knee[2])
    assert q[3][2] == pytest.approx(hip[2])
    # The hip rotation axis (rest: -z) is carried by flexion and abduction (adjoint).
    R = Rotation.from_rotvec(np.array([0, -1.0, 0]) * np.pi / 2).as_matrix()
    assert np.allclose(w[2], R @ np.array([0, 0, -1.0]), atol=1e-12)


def _world_joint_axes_reference(M_root, theta, twists):
    """Forward kinematics and world joint axes in plain numpy (twist_exp per joint)."""
    T = np.empty((len(kin.SEGMENTS), 4, 4))
    w = np.empty((kin.N_JOINTS, 3))
    q = np.empty((kin.N_JOINTS, 3))
    for s in range(len(kin.SEGMENTS)):
        parent = kin.SEGMENT_PARENT[s]
        A = np.asarray(M_root, float) if parent < 0 else T[parent]
        for j in kin.SEGMENT_JOINTS[s]:
            wj = twists[j, :3] / np.linalg.norm(twists[j, :3])
            qj = np.cross(wj, twists[j, 3:])
            w[j] = A[:3, :3] @ wj
            q[j] = A[:3, :3] @ qj + A[:3, 3]
            A = A @ kin.twist_exp(twists[j], theta[j])
        T[s] = A
    return w, q, T


@pytest.mark.parametrize('seed', range(3))
def test_world_joint_axes_kernel_matches_reference(seed):
    rng = np.random.default_rng(seed)
    s = ss.make_subject()
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    M[:3, 3] = rng.normal(size=3)
    th = rng.uniform(-1.0, 1.0, kin.N_JOINTS)
    w, q, T = P.world_joint_axes(M, th, s.twists)
    w0, q0, T0 = _world_joint_axes_reference(M, th, s.twists)
    assert np.allclose(w, w0, atol=1e-12) and np.allclose(q, q0, atol=1e-12)
    assert np.allclose(T, T0, atol=1e-12)
    assert np.allclose(T, kin.segment_transforms(M, th, s.twists), atol=1e-12)
    # A point on each joint's world axis stays put under a rotation about that axis.
    for j in range(kin.N_JOINTS):
        R = Rotation.from_rotvec(w[j] * 0.3).as_matrix()
        p = q[j] + 0.2 * w[j]
        assert np.allclose((p - q[j]) @ R.T + q[j], p)


def test_tangent_rows_are_the_contour_components_of_the_jacobian():
    rng = np.random.default_rng(4)
    s = ss.make_subject()
    k = 200
    X = rng.normal(size=(k, 3)) * 0.3
    seg = rng.integers(0, 2 * len(kin.SEGMENTS), k)
    n = rng.normal(size=(k, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    a = np.cross(n, rng.normal(size=(k, 3)))
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    w, q, _ = P.world_joint_axes(np.eye(4), rng.uniform(-0.5, 0.5, kin.N_JOINTS), s.twists)
    c = np.array([0.1, -0.2, 0.9])
    A = P.jacobian(X, seg, n, w, q, c)
    rows = P.tangent_rows(X, seg, n, a, w, q, c)
    assert rows.shape == (2 * k, P.N_PARAMS)
    assert np.allclose(rows[:k], np.einsum('ki,kip->kp', np.cross(a, n), A), atol=1e-12)
    assert np.allclose(rows[k:], np.einsum('ki,kip->kp', a, A), atol=1e-12)


def test_upright_prior_turns_a_tilted_root_back_and_leaves_heading_free():
    # Tilted 0.2 rad about a horizontal axis after a heading of 1 rad: iterating the prior's
    # step alone brings the root's z axis back to vertical and keeps the heading.
    R0 = Rotation.from_rotvec([0.0, 0.0, 1.0]).as_matrix()
    M = np.eye(4)
    M[:3, :3] = Rotation.from_rotvec([0.2 * np.cos(0.4), 0.2 * np.sin(0.4), 0.0]).as_matrix() @ R0
    M[:3, 3] = [0.5, -0.2, 0.9]
    center = M[:3, 3].copy()
    for _ in range(6):
        H, g = P.upright_terms(M, 1e-3)
        H[np.diag_indices(P.N_PARAMS)] += 1e-12
        dx = np.linalg.lstsq(H, g, rcond=None)[0]
        assert np.allclose(dx[3:], 0.0)
        M, _ = P.apply_step(M, np.zeros(kin.N_JOINTS), dx, center)
    assert np.allclose(M[:3, 2], [0.0, 0.0, 1.0], atol=1e-9)
    heading = np.arctan2(M[1, 0], M[0, 0])
    assert abs(heading - 1.0) < 0.05
    assert np.allclose(M[:3, 3], center)


def test_tilt_prior_turns_the_root_toward_a_given_up_axis():
    # The same prior toward a tilted target (the last frame's axis): the root's z axis ends
    # there, not at the vertical.
    up = Rotation.from_rotvec([0.15, -0.1, 0.0]).as_matrix()[:, 2]
    M = np.eye(4)
    M[:3, 3] = [0.1, 0.2, 0.9]
    center = M[:3, 3].copy()
    for _ in range(6):
        H, g = P.upright_terms(M, 1e-3, up)
        H[np.diag_indices(P.N_PARAMS)] += 1e-12
        dx = np.linalg.lstsq(H, g, rcond=None)[0]
        M, _ = P.apply_step(M, np.zeros(kin.N_JOINTS), dx, center)
    assert np.allclose(M[:3, 2], up, atol=1e-9)


@pytest.mark.parametrize('dtype', [np.float64, np.float32, np.int64, np.uint8])
def test_median_is_numpys_median(dtype):
    rng = np.random.default_rng(3)
    for n in [1, 2, 3, 4, 7, 8, 300, 301, 1500]:
        for _ in range(5):
            a = (rng.random(n) * 200).astype(dtype)
            ours, theirs = P.median(a), np.median(a)
            assert ours == theirs and np.asarray(ours).dtype == np.asarray(theirs).dtype, n
    a = np.array([[3.0, 1.0], [2.0, 8.0]])              # flattened, as numpy's
    assert P.median(a) == np.median(a) == 2.5
    assert P.median([4, 1, 3]) == 3.0
    with_nan = rng.random(9)
    with_nan[2] = np.nan
    assert np.isnan(P.median(with_nan)) and np.isnan(np.median(with_nan))
