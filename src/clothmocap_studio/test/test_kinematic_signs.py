"""The contract's joint signs, checked against hand-computed positions on a generated body."""

import numpy as np
import pytest

from clothmocap_core import kinematics as kin
from clothmocap_studio.body import parametric_body

J = {n: i for i, n in enumerate(kin.JOINT_NAMES)}


@pytest.fixture(scope='module')
def subj():
    return parametric_body()


def pose(subj, **deg):
    th = np.zeros(kin.N_JOINTS)
    for k, v in deg.items():
        th[J[k]] = np.radians(v)
    return subj.joint_positions(np.eye(4), th), th


def toe(subj, th, side):
    seg = kin.LEFT_FOOT if side == 'left' else kin.RIGHT_FOOT
    X = subj.pose(np.eye(4), th)[subj.segment == seg]
    rest = subj.vertices[subj.segment == seg]
    return X[np.argmax(rest[:, 0])]


@pytest.mark.parametrize('side', ['left', 'right'])
def test_hip_flexion_90_puts_knee_in_front_at_hip_height(subj, side):
    p, _ = pose(subj, **{f'{side}_hip_flexion': 90})
    hip, knee = p[f'{side}_hip'], p[f'{side}_knee']
    thigh = subj.joints[f'{side}_hip'][2] - subj.joints[f'{side}_knee'][2]
    # hand-computed: the knee is one thigh length in front (+x) of the hip, at hip height
    np.testing.assert_allclose(knee, hip + [thigh, 0, 0], atol=1e-9)


@pytest.mark.parametrize('side', ['left', 'right'])
def test_knee_flexion_moves_ankle_backward(subj, side):
    p, _ = pose(subj, **{f'{side}_knee_flexion': 90})
    knee, ankle = p[f'{side}_knee'], p[f'{side}_ankle']
    shank = subj.joints[f'{side}_knee'][2] - subj.joints[f'{side}_ankle'][2]
    np.testing.assert_allclose(ankle, knee + [-shank, 0, 0], atol=1e-9)


@pytest.mark.parametrize('side,sign', [('left', 1.0), ('right', -1.0)])
def test_hip_abduction_moves_knee_away_from_midline(subj, side, sign):
    p, _ = pose(subj, **{f'{side}_hip_abduction': 30})
    hip, knee = p[f'{side}_hip'], p[f'{side}_knee']
    thigh = subj.joints[f'{side}_hip'][2] - subj.joints[f'{side}_knee'][2]
    expect = hip + [0.0, sign * thigh * np.sin(np.radians(30)), -thigh * np.cos(np.radians(30))]
    np.testing.assert_allclose(knee, expect, atol=1e-9)


@pytest.mark.parametrize('side,sign', [('left', 1.0), ('right', -1.0)])
def test_internal_rotation_turns_toes_to_midline(subj, side, sign):
    _, th0 = pose(subj)
    _, th = pose(subj, **{f'{side}_hip_rotation': 30})
    t0, t1 = toe(subj, th0, side), toe(subj, th, side)
    assert sign * (t1[1] - t0[1]) < -0.03  # toward the midline (y = 0)


@pytest.mark.parametrize('side', ['left', 'right'])
def test_ankle_dorsiflexion_raises_toes(subj, side):
    _, th0 = pose(subj)
    _, th = pose(subj, **{f'{side}_ankle_flexion': 20})
    assert toe(subj, th, side)[2] - toe(subj, th0, side)[2] > 0.03


def test_root_pose_maps_model_origin(subj):
    M = np.eye(4)
    M[:3, :3] = np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]])  # heading +90 deg
    M[:3, 3] = [1.0, 2.0, 0.0]
    p = subj.joint_positions(M, np.zeros(kin.N_JOINTS))
    np.testing.assert_allclose(p['pelvis'], M[:3, :3] @ subj.joints['pelvis'] + M[:3, 3])
