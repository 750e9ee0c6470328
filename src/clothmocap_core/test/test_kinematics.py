"""Twists, exponential maps and the contract's joint signs, against hand-computed positions."""

import numpy as np
import pytest
from scipy.linalg import expm
from scipy.spatial.transform import Rotation

from clothmocap_core import kinematics as kin

JOINTS = {
    'pelvis': np.array([0.0, 0.0, 0.95]),
    'left_hip': np.array([0.0, 0.09, 0.90]), 'left_knee': np.array([0.0, 0.09, 0.50]),
    'left_ankle': np.array([0.0, 0.09, 0.08]),
    'right_hip': np.array([0.0, -0.09, 0.90]), 'right_knee': np.array([0.0, -0.09, 0.50]),
    'right_ankle': np.array([0.0, -0.09, 0.08]),
}


def _posed(joint, degrees, point_on, point):
    theta = np.zeros(kin.N_JOINTS)
    theta[kin.JOINT_NAMES.index(joint)] = np.radians(degrees)
    T = kin.segment_transforms(np.eye(4), theta, kin.joint_twists(JOINTS))
    return kin.transform_points(T[point_on], np.asarray(point)[None])[0]


@pytest.mark.parametrize('seed', range(5))
def test_twist_exp_matches_matrix_exponential(seed):
    rng = np.random.default_rng(seed)
    w = rng.normal(size=3)
    w /= np.linalg.norm(w)
    xi = np.concatenate([w, rng.normal(size=3)])
    theta = rng.uniform(-3, 3)
    np.testing.assert_allclose(kin.twist_exp(xi, theta), expm(kin.twist_matrix(xi) * theta),
                               atol=1e-10)


def test_twist_exp_pure_translation():
    M = kin.twist_exp(np.array([0, 0, 0, 1.0, 2.0, 3.0]), 0.5)
    np.testing.assert_allclose(M[:3, 3], [0.5, 1.0, 1.5])
    np.testing.assert_allclose(M[:3, :3], np.eye(3))


@pytest.mark.parametrize('seed', range(5))
def test_rodrigues_and_log_against_scipy(seed):
    rng = np.random.default_rng(seed)
    rv = rng.normal(size=3)
    rv *= rng.uniform(0.01, 3.1) / np.linalg.norm(rv)
    R = kin.rodrigues(rv / np.linalg.norm(rv), np.linalg.norm(rv))
    np.testing.assert_allclose(R, Rotation.from_rotvec(rv).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(kin.log_rotation(R), rv, atol=1e-9)
    q = kin.quaternion_from_matrix(R)
    np.testing.assert_allclose(kin.matrix_from_quaternion(q), R, atol=1e-12)


def test_zero_pitch_joint_keeps_its_centre_fixed():
    xis = kin.joint_twists(JOINTS)
    for j, (_, _, centre, _) in enumerate(kin.JOINT_TABLE):
        M = kin.twist_exp(xis[j], 0.7)
        q = JOINTS[centre]
        np.testing.assert_allclose(M[:3, :3] @ q + M[:3, 3], q, atol=1e-12)


def test_left_hip_flexion_puts_knee_in_front_at_hip_height():
    knee = _posed('left_hip_flexion', 90, kin.LEFT_THIGH, JOINTS['left_knee'])
    np.testing.assert_allclose(knee, [0.40, 0.09, 0.90], atol=1e-12)


def test_right_hip_flexion_puts_knee_in_front():
    knee = _posed('right_hip_flexion', 90, kin.RIGHT_THIGH, JOINTS['right_knee'])
    np.testing.assert_allclose(knee, [0.40, -0.09, 0.90], atol=1e-12)


@pytest.mark.parametrize('side', ['left', 'right'])
def test_knee_flexion_moves_ankle_backward(side):
    seg = kin.LEFT_SHANK if side == 'left' else kin.RIGHT_SHANK
    ankle = _posed(f'{side}_knee_flexion', 90, seg, JOINTS[f'{side}_ankle'])
    y = JOINTS[f'{side}_knee'][1]
    np.testing.assert_allclose(ankle, [-0.42, y, 0.50], atol=1e-12)


@pytest.mark.parametrize('side, sign', [('left', 1.0), ('right', -1.0)])
def test_hip_abduction_swings_thigh_away_from_midline(side, sign):
    seg = kin.LEFT_THIGH if side == 'left' else kin.RIGHT_THIGH
    knee = _posed(f'{side}_hip_abduction', 90, seg, JOINTS[f'{side}_knee'])
    hip = JOINTS[f'{side}_hip']
    np.testing.assert_allclose(knee, [0.0, hip[1] + sign * 0.40, 0.90], atol=1e-12)


@pytest.mark.parametrize('side, sign', [('left', -1.0), ('right', 1.0)])
def test_internal_hip_rotation_turns_toes_toward_midline(side, sign):
    seg = kin.LEFT_FOOT if side == 'left' else kin.RIGHT_FOOT
    hip = JOINTS[f'{side}_hip']
    toe = np.array([0.15, hip[1], 0.02])
    moved = _posed(f'{side}_hip_rotation', 90, seg, toe)
    np.testing.assert_allclose(moved, [0.0, hip[1] + sign * 0.15, 0.02], atol=1e-12)


def test_ankle_dorsiflexion_lifts_toes():
    toe = np.array([0.15, 0.09, 0.02])
    moved = _posed('left_ankle_flexion', 30, kin.LEFT_FOOT, toe)
    assert moved[2] > toe[2] + 0.05


def test_chain_order_is_flexion_then_abduction_then_rotation():
    # exp(flex) exp(abd) X: read intrinsically, flex 90 and then abduct about the flexed x axis;
    # read extrinsically, abduct about the rest x axis and then flex about -y.
    theta = np.zeros(kin.N_JOINTS)
    theta[kin.JOINT_NAMES.index('left_hip_flexion')] = np.pi / 2
    theta[kin.JOINT_NAMES.index('left_hip_abduction')] = np.pi / 2
    T = kin.segment_transforms(np.eye(4), theta, kin.joint_twists(JOINTS))
    knee = kin.transform_points(T[kin.LEFT_THIGH], JOINTS['left_knee'][None])[0]
    # Either way the knee ends out at the side (+y) at hip height.
    np.testing.assert_allclose(knee, [0.0, 0.09 + 0.40, 0.90], atol=1e-12)


def test_root_pose_moves_everything():
    M = kin.pose_from_rt(kin.rodrigues([0, 0, 1], np.pi / 2), [1.0, 2.0, 0.0])
    T = kin.segment_transforms(M, np.zeros(kin.N_JOINTS), kin.joint_twists(JOINTS))
    p = kin.transform_points(T[kin.PELVIS], JOINTS['left_hip'][None])[0]
    np.testing.assert_allclose(p, [1.0 - 0.09, 2.0, 0.90], atol=1e-12)


def test_joint_limits_defaults_in_radians():
    lo, hi = kin.joint_limits()
    i = kin.JOINT_NAMES.index('right_knee_flexion')
    assert np.degrees(lo[i]) == pytest.approx(-5) and np.degrees(hi[i]) == pytest.approx(150)
    lo, hi = kin.joint_limits({'knee_flexion': (0.0, 120.0)})
    assert np.degrees(hi[i]) == pytest.approx(120)
