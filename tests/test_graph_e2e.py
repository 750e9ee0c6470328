"""
End to end: ``clothmocap run`` with the real nodes (4 segmentation nodes, the tracker, player,
recorder as separate processes) on a short studio sequence.

The output bag must hold one joint state per input frame with the image stamps (finite hip
and knee angles), one root pose per frame in frame world, one full-size mono8 silhouette per
camera and frame, one status per frame; the report must exist.
"""

import json
import math
import os
import subprocess
import sys

import pytest

from clothmocap_bringup import bagio

FRAMES = 16


def _cli(*args):
    return [sys.executable, '-m', 'clothmocap_bringup.cli', *args]


@pytest.fixture(scope='module')
def sample(tmp_path_factory):
    pytest.importorskip('clothmocap_studio.cli')
    seq = str(tmp_path_factory.mktemp('e2e') / 'seq')
    r = subprocess.run(_cli('studio', 'sample', seq, '--frames', str(FRAMES)),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return seq


def test_run_end_to_end(sample, tmp_path):
    from clothmocap_core.kinematics import REQUIRED_JOINTS
    from clothmocap_core.sequence import load_sequence
    seq = load_sequence(sample, check_images=False)
    out = str(tmp_path / 'out')
    r = subprocess.run(_cli('run', sample, '--out', out), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stderr == ''
    assert f'{FRAMES}/{FRAMES} frames' in r.stdout
    assert f'report: {out}/report/summary.md' in r.stdout
    stamps = [int(t) for t in seq.bag.stamps]
    assert len(stamps) == FRAMES
    msgs = bagio.read_messages(os.path.join(out, 'bag'))
    js = [m for _, m in msgs['/joint_states']]
    assert [bagio.stamp_of(m) for m in js] == stamps
    for m in js:
        pos = dict(zip(m.name, m.position))
        assert all(math.isfinite(pos[n]) for n in REQUIRED_JOINTS)
    poses = [m for _, m in msgs['/root_pose']]
    assert [bagio.stamp_of(m) for m in poses] == stamps
    assert {m.header.frame_id for m in poses} == {'world'}
    assert [bagio.stamp_of(m) for _, m in msgs['/tracking_status']] == stamps
    for cam in seq.rig.cameras:
        sil = [m for _, m in msgs[f'/{cam.name}/silhouette']]
        assert [bagio.stamp_of(m) for m in sil] == stamps, cam.name
        assert {(m.encoding, m.width, m.height) for m in sil} == {
            ('mono8', cam.width, cam.height)}
    with open(os.path.join(out, 'run.json')) as f:
        summary = json.load(f)
    assert summary['frames_done'] == FRAMES and summary['timeouts'] == 0
    assert sum(summary['outcomes'].values()) == FRAMES
    assert os.path.isfile(os.path.join(out, 'report', 'metrics.json'))
    assert len([n for n in os.listdir(os.path.join(out, 'report'))
                if n.startswith('overlay_')]) >= 3
    for name in ['player', 'recorder', 'tracker'] + [f'segmentation_{c}' for c in seq.rig.names]:
        assert os.path.isfile(os.path.join(out, 'logs', f'{name}.log')), name
