"""Procedural motions: the standing start, joint-angle ranges, floor contact."""

import os

import numpy as np
import pytest

from clothmocap_core import kinematics as kin
from clothmocap_core.errors import ContractError
from clothmocap_studio import body, motions

J = {n: i for i, n in enumerate(kin.JOINT_NAMES)}
MOTIONS = os.path.join(os.path.dirname(__file__), '..', '..', '..', 'bags', 'real', 'motions')
MOT = os.path.join(MOTIONS, 'opencap_walking1_videoAndMocap.mot')


@pytest.fixture(scope='module')
def subj():
    return body.parametric_body()


def deg_range(th, name):
    d = np.degrees(th[:, J[name]])
    return d.min(), d.max()


@pytest.mark.parametrize('mtype', ['walking', 'leg_crossing', 'knee_bending', 'knee_pulling'])
def test_standing_start_then_motion(subj, mtype):
    th, M = motions.generate_motion({'type': mtype, 'standing_frames': 12}, 200, 25, subj,
                                    seed=3)
    assert np.all(th[:12] == 0)
    np.testing.assert_allclose(M[:12], np.repeat(M[:1], 12, axis=0), atol=1e-9)
    np.testing.assert_allclose(M[0, :3, 2], [0, 0, 1], atol=1e-9)  # upright
    assert np.abs(th[40:]).max() > np.radians(15)
    assert np.all(np.isfinite(th)) and np.all(np.isfinite(M))


def test_walking_ranges(subj):
    th, _ = motions.generate_motion('walking', 250, 25, subj, seed=1)
    lo, hi = deg_range(th, 'left_hip_flexion')
    assert -26 <= lo <= -18 and 20 <= hi <= 26
    lo, hi = deg_range(th, 'right_knee_flexion')
    assert -1 <= lo <= 6 and 60 <= hi <= 71


def test_knee_bending_ranges(subj):
    th, M = motions.generate_motion('knee_bending', 250, 25, subj, seed=1)
    assert 90 <= deg_range(th, 'left_knee_flexion')[1] <= 110
    assert 95 <= deg_range(th, 'left_hip_flexion')[1] <= 105
    assert M[:, 2, 3].min() < -0.15  # the pelvis goes down, the feet stay on the floor


def test_knee_pulling_ranges(subj):
    th, _ = motions.generate_motion('knee_pulling', 250, 25, subj, seed=1)
    assert 80 <= deg_range(th, 'left_hip_flexion')[1] <= 90
    assert 95 <= deg_range(th, 'right_knee_flexion')[1] <= 110


def test_leg_crossing_ranges(subj):
    th, M = motions.generate_motion('leg_crossing', 250, 25, subj, seed=1)
    assert deg_range(th, 'left_hip_abduction')[0] == pytest.approx(-20, abs=1.5)
    assert deg_range(th, 'right_hip_rotation')[1] == pytest.approx(20, abs=1.5)
    yaw = np.degrees(np.unwrap(np.arctan2(M[:, 1, 0], M[:, 0, 0])))
    assert np.ptp(yaw) == pytest.approx(80, abs=4)


@pytest.mark.parametrize('mtype', ['walking', 'knee_bending', 'leg_crossing'])
def test_floor_contact(subj, mtype):
    th, M = motions.generate_motion(mtype, 120, 25, subj, seed=2)
    feet = np.isin(subj.segment, (kin.LEFT_FOOT, kin.RIGHT_FOOT))
    for i in range(0, 120, 7):
        z = subj.pose(M[i], th[i])[feet, 2].min()
        assert abs(z) < 1e-6


def test_standing_start_must_be_ten_frames():
    with pytest.raises(ContractError, match='motion.standing_frames'):
        motions.MotionSpec({'type': 'walking', 'standing_frames': 5}, 'm.yaml')
    with pytest.raises(ContractError, match='motion.type'):
        motions.MotionSpec({'type': 'dancing'}, 'm.yaml')


def test_mot_file_drives_a_motion(subj):
    th, M = motions.generate_motion({'type': 'mot', 'file': MOT}, 50, 25, subj, seed=1)
    assert np.all(th[:15] == 0)
    knee = np.degrees(th[15:, J['left_knee_flexion']])
    assert knee.max() > 15 and knee.min() > -10  # flexion positive after the sign mapping


def test_manifest_motion_file_is_relative_to_the_manifest(tmp_path, monkeypatch):
    import shutil
    from clothmocap_studio.sequence import Manifest
    (tmp_path / 'motions').mkdir()
    shutil.copy(MOT, tmp_path / 'motions' / 'walk.mot')
    (tmp_path / 'elsewhere').mkdir()
    monkeypatch.chdir(tmp_path / 'elsewhere')
    doc = {'motion': {'type': 'mot', 'file': 'motions/walk.mot'}, 'frames': 40}
    path = tmp_path / 'seq.yaml'
    path.write_text('{}')
    man = Manifest(doc, where=str(path))
    assert man.motion.file == str(tmp_path / 'motions' / 'walk.mot')
    with pytest.raises(ContractError, match='motions/walk.mot'):
        Manifest(doc, where='not-a-file')    # no manifest directory: as given (CWD)
