"""
Faults in the graph: the real tracker killed mid-sequence under ``clothmocap run``.

The run restarts it with the last pose the recorder wrote (``initial_root_pose``,
``initial_joint_angles``, ``resume_frame``): the run finishes with exit status 0, every input
frame has exactly one joint state, root pose and status in the output bag, the first status
after the restart is REINITIALIZED "from the last recorded pose (frame N)", and the pose after
the restart continues the one before it (mid-stride, not a standing start).
"""

import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import yaml

from clothmocap_bringup import bagio

FRAMES = 24
KILL_AFTER = 16          # frames done when the tracker is killed (the walk is under way)
MANIFEST = {
    'name': 'restart_walking', 'motion': {'type': 'walking', 'standing_frames': 10,
                                          'ramp': 0.2},
    'garment': {'type': 'skirt'}, 'frames': FRAMES, 'fps': 25, 'seed': 7,
}


def _cli(*args):
    return [sys.executable, '-m', 'clothmocap_bringup.cli', *args]


@pytest.fixture(scope='module')
def walking(tmp_path_factory):
    pytest.importorskip('clothmocap_studio.cli')
    root = tmp_path_factory.mktemp('restart')
    man = root / 'restart_walking.yaml'
    man.write_text(yaml.safe_dump(MANIFEST))
    seq = str(root / 'seq')
    r = subprocess.run(_cli('studio', 'generate', str(man), seq), capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return seq


def _tracker_pid(run_pid):
    """Return the pid of the tracker node among the descendants of the run.

    (It is a child of the run's fork server, not of the run itself.)
    """
    todo = [run_pid]
    while todo:
        for pid in subprocess.run(['pgrep', '-P', str(todo.pop())], capture_output=True,
                                  text=True).stdout.split():
            todo.append(int(pid))
            try:
                with open(f'/proc/{pid}/cmdline', 'rb') as f:
                    argv = f.read().split(b'\0')
                with open(f'/proc/{pid}/comm', 'rb') as f:
                    name = f.read().strip()
            except FileNotFoundError:
                continue
            if b'clothmocap_tracker.node' in argv or name == b'tracker':
                return int(pid)
    return None


def test_tracker_killed_resumes_from_last_recorded_pose(walking, tmp_path):
    from clothmocap_core import kinematics as kin
    from clothmocap_core.sequence import load_sequence, read_ground_truth
    from clothmocap_bringup.report import read_estimates
    seq = load_sequence(walking, check_images=False)
    stamps = [int(t) for t in seq.bag.stamps]
    out = str(tmp_path / 'out')
    script = tmp_path / 'driver.py'
    script.write_text(textwrap.dedent(f"""
        import sys
        from clothmocap_bringup.run import Run
        run = Run({walking!r}, {out!r}, report=False, frame_timeout=8.0, progress_every=1)
        sys.exit(run.execute())
    """))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    lines = []
    try:
        while True:
            line = proc.stdout.readline()
            assert line, f'run ended early: {"".join(lines)}'
            lines.append(line)
            if line.startswith(f'progress: {KILL_AFTER}/'):
                break
        pid = _tracker_pid(proc.pid)
        assert pid is not None
        os.kill(pid, signal.SIGKILL)          # a crash: no chance to clean up
        rest, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    text = ''.join(lines) + rest
    assert proc.returncode == 0, text + err
    assert err == ''
    assert 'tracker exited with status -9; restarting it from the last recorded pose ' \
           '(frame ' in text
    with open(os.path.join(out, 'run.json')) as f:
        summary = json.load(f)
    assert summary['restarts'] == {'tracker': 1}
    assert summary['frames_done'] == FRAMES and summary['timeouts'] == 0
    resumed = summary['resumed_from'][0]['frame']
    assert KILL_AFTER - 1 <= resumed < FRAMES - 1

    msgs = bagio.read_messages(os.path.join(out, 'bag'))
    for topic in ('/joint_states', '/root_pose', '/tracking_status'):
        assert [bagio.stamp_of(m) for _, m in msgs[topic]] == stamps, topic
    statuses = [m for _, m in msgs['/tracking_status']]
    after = statuses[resumed + 1]
    assert after.outcome == 2, after.reason        # OUTCOME_REINITIALIZED
    assert after.reason.startswith(
        f're-initialized from the last recorded pose (frame {resumed})'), after.reason
    assert after.frame_index == resumed + 1
    assert [s.frame_index for s in statuses] == list(range(FRAMES))
    assert sum(s.outcome == 2 for s in statuses[1:]) == 1     # only the restart

    est = read_estimates(os.path.join(out, 'bag'))
    theta = est['theta']
    # The root position as issue 5 measures it: at the pelvis joint, M_root * joints.pelvis.
    pelvis = np.asarray(seq.subject.joints['pelvis'])
    root = np.array([est['M_root'][t][:3, :3] @ pelvis + est['M_root'][t][:3, 3]
                     for t in stamps])
    assert np.all(np.isfinite(theta)) and np.all(np.isfinite(root))
    gt = read_ground_truth(seq.bag_dir)
    assert [int(t) for t in gt['stamps']] == stamps
    knees = [kin.JOINT_NAMES.index(n) for n in ('left_knee_flexion', 'right_knee_flexion')]
    k0, k1 = resumed, resumed + 1
    true_root = gt['M_root'][:, :3, :3] @ pelvis + gt['M_root'][:, :3, 3]
    # Mid-stride: a standing start would put both knees near 0.
    assert np.degrees(gt['theta'][k1, knees]).max() > 15.0
    step_gt = np.degrees(np.abs(gt['theta'][k1, knees] - gt['theta'][k0, knees]))
    step = np.degrees(np.abs(theta[k1, knees] - theta[k0, knees]))
    err = np.degrees(np.abs(theta[k1, knees] - gt['theta'][k1, knees]))
    err0 = np.degrees(np.abs(theta[k0, knees] - gt['theta'][k0, knees]))
    print(f'resumed from frame {k0}: knee step {step.round(1)} deg (ground truth '
          f'{step_gt.round(1)}), knee error before / after the restart {err0.round(1)} / '
          f'{err.round(1)} deg, ground-truth knees {np.degrees(gt["theta"][k1, knees]).round(1)}'
          f' deg, root step at the pelvis '
          f'{1000 * np.linalg.norm(root[k1] - root[k0]):.1f} mm (ground truth '
          f'{1000 * np.linalg.norm(true_root[k1] - true_root[k0]):.1f})')
    assert np.all(step <= step_gt + 10.0)
    assert np.all(err <= 10.0)
    # No jump: the pelvis moves about as far as the subject walked (26-30 mm per frame here;
    # a restart from the standing start would jump by the 0.18 m walked since).  Measured at
    # the root frame's origin (on the floor) a 3 deg turn of the root alone moves it 50 mm.
    assert (np.linalg.norm(root[k1] - root[k0])
            < np.linalg.norm(true_root[k1] - true_root[k0]) + 0.04)
