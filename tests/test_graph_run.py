"""
The ``run`` orchestrator: pre-flight errors, lockstep accounting, restarts, SIGINT, realtime.

The graph here is made of the real player and recorder and TEST-ONLY stand-in nodes
(tests/graph_fakes: a threshold "segmentation" and a "tracker" that publishes zeros), so the
orchestration is tested quickly on tiny images; test_graph_e2e.py runs the real nodes.
"""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

from clothmocap_bringup import bagio, testing

FAKES = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'graph_fakes')
CAMERAS = ('cam0', 'cam1', 'cam2', 'cam3')


def _driver(tmp_path, seq, out, tracker_args=(), seg_args=None, **run_kwargs):
    """Write a script running ``Run`` with the stand-in nodes; return its argv."""
    seg_args = seg_args or {}
    nodes = {f'segmentation_{c}': [sys.executable, os.path.join(FAKES, 'fake_segmentation.py'),
                                   *seg_args.get(c, ()), '--ros-args', '-r', f'__ns:=/{c}']
             for c in CAMERAS}
    nodes['tracker'] = [sys.executable, os.path.join(FAKES, 'fake_tracker.py'),
                        '--cameras', *CAMERAS, *tracker_args]
    script = tmp_path / 'driver.py'
    script.write_text(textwrap.dedent(f"""
        import sys
        from clothmocap_bringup.run import Run
        run = Run({seq!r}, {out!r}, node_commands={nodes!r}, report=False, **{run_kwargs!r})
        sys.exit(run.execute())
    """))
    return [sys.executable, str(script)]


@pytest.fixture(scope='module')
def seq(tmp_path_factory):
    path = str(tmp_path_factory.mktemp('seq') / 'seq')
    stamps = testing.write_sequence(path, frames=12, cameras=CAMERAS)
    return path, stamps


def _cli(*args):
    return [sys.executable, '-m', 'clothmocap_bringup.cli', *args]


def test_refuses_non_empty_out_dir(seq, tmp_path):
    path, _ = seq
    out = tmp_path / 'out'
    out.mkdir()
    (out / 'old.txt').write_text('x')
    r = subprocess.run(_cli('run', path, '--out', str(out)), capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2
    assert r.stderr == f'{out}: output directory exists and is not empty (use --overwrite)\n'
    assert (out / 'old.txt').exists()


@pytest.mark.parametrize('breakage, expected', [
    ('rig', 'rig.yaml: cameras[1].K: expected 9 numbers, got 8'),
    ('rig_nan', 'rig.yaml: cameras[0].t: non-finite value'),
    ('subject', 'subject.yaml: garment.type: unknown garment type'),
    ('subject_key', 'subject.yaml: joints.left_knee: missing key'),
    ('mesh', 'subject.yaml: mesh: mesh'),
    ('bag', 'bag/metadata.yaml: file not found (not a rosbag2 bag)'),
    ('truncated', 'bag: bag cannot be read'),
    ('topic', '/cam9/image_raw: camera topic missing from bag'),
    ('size', '/cam2/image_raw: image size'),
])
def test_structural_problem_is_one_line_exit_2(seq, tmp_path, breakage, expected):
    import shutil
    import yaml
    path, _ = seq
    bad = tmp_path / 'bad'
    shutil.copytree(path, bad)
    if breakage == 'rig':
        doc = yaml.safe_load((bad / 'rig.yaml').read_text())
        doc['cameras'][1]['K'] = doc['cameras'][1]['K'][:8]
        (bad / 'rig.yaml').write_text(yaml.safe_dump(doc))
    elif breakage == 'rig_nan':
        doc = yaml.safe_load((bad / 'rig.yaml').read_text())
        doc['cameras'][0]['t'][1] = float('nan')
        (bad / 'rig.yaml').write_text(yaml.safe_dump(doc))
    elif breakage == 'topic':
        doc = yaml.safe_load((bad / 'rig.yaml').read_text())
        doc['cameras'].append(dict(doc['cameras'][0], name='cam9'))
        (bad / 'rig.yaml').write_text(yaml.safe_dump(doc))
    elif breakage == 'size':
        doc = yaml.safe_load((bad / 'rig.yaml').read_text())
        doc['cameras'][2]['width'] += 8
        (bad / 'rig.yaml').write_text(yaml.safe_dump(doc))
    elif breakage == 'subject':
        doc = yaml.safe_load((bad / 'subject.yaml').read_text())
        doc['garment']['type'] = 'kilt'
        (bad / 'subject.yaml').write_text(yaml.safe_dump(doc))
    elif breakage == 'subject_key':
        doc = yaml.safe_load((bad / 'subject.yaml').read_text())
        del doc['joints']['left_knee']
        (bad / 'subject.yaml').write_text(yaml.safe_dump(doc))
    elif breakage == 'mesh':
        doc = yaml.safe_load((bad / 'subject.yaml').read_text())
        (bad / doc['mesh']).write_bytes(b'ply\nformat binary_little_endian 1.0\ngarbage')
    elif breakage == 'truncated':
        storage = next(f for f in os.listdir(bad / 'bag') if f.endswith(('.mcap', '.db3')))
        data = (bad / 'bag' / storage).read_bytes()
        (bad / 'bag' / storage).write_bytes(data[:len(data) // 3])
    else:
        os.remove(bad / 'bag' / 'metadata.yaml')
    out = tmp_path / 'out'
    r = subprocess.run(_cli('run', str(bad), '--out', str(out)), capture_output=True,
                       text=True, timeout=60)
    assert r.returncode == 2
    assert r.stderr.count('\n') == 1 and 'Traceback' not in r.stderr
    # The line names the file (under the sequence) or the bag topic that is wrong.
    assert expected in r.stderr and r.stderr.startswith((str(bad), '/cam'))
    assert not (out / 'logs').exists()  # nothing started


def _outputs(out):
    msgs = bagio.read_messages(os.path.join(out, 'bag'))
    with open(os.path.join(out, 'run.json')) as f:
        return msgs, json.load(f)


def test_lockstep_defect_and_restart(seq, tmp_path):
    """Every frame gets one outcome, also with a dropped image and a crashing tracker."""
    path, stamps = seq
    out = str(tmp_path / 'out')
    argv = _driver(tmp_path, path, out, tracker_args=('--die-after', '5'),
                   seg_args={'cam2': ('--drop-index', '8')}, camera_timeout=0.5,
                   frame_timeout=4.0)
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stderr == ''
    msgs, summary = _outputs(out)
    js = [bagio.stamp_of(m) for _, m in msgs['/joint_states']]
    assert js == stamps  # one joint state per input frame, same stamps, in order
    for topic in ('/root_pose', '/tracking_status', '/cloth_mesh', '/cloth_marker',
                  *(f'/{c}/silhouette' for c in CAMERAS if c != 'cam2')):
        assert [bagio.stamp_of(m) for _, m in msgs[topic]] == stamps, topic
    assert len(msgs['/cam2/silhouette']) == len(stamps) - 1
    statuses = [m for _, m in msgs['/tracking_status']]
    defects = [m for m in statuses if m.outcome == 4]
    assert len(defects) == 1 and 'cam2' in defects[0].reason  # the dropped image's frame
    assert summary['retries'] >= 1  # the frame sent while the tracker was down
    assert summary['frames_done'] == len(stamps) and summary['timeouts'] == 0
    assert summary['outcomes']['defect'] == 1 and summary['outcomes']['ok'] == len(stamps) - 1
    assert summary['restarts'] == {'tracker': 2}  # it dies every 5 frames (12 frames)
    assert 'tracker exited with status 3; restarting it' in r.stdout
    assert f'{len(stamps)}/{len(stamps)} frames' in r.stdout
    for name in ('player', 'recorder', 'tracker', 'segmentation_cam0'):
        assert os.path.getsize(os.path.join(out, 'logs', f'{name}.log')) > 0


def _descendants_alive(pids):
    alive = []
    for pid in pids:
        try:
            os.kill(pid, 0)
            alive.append(pid)
        except ProcessLookupError:
            pass
    return alive


@pytest.mark.parametrize('signum, status', [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_interrupt_leaves_readable_bag(tmp_path, signum, status):
    """Ctrl-C or SIGTERM mid-run: the bag holds every finished frame, no process left."""
    path = str(tmp_path / 'seq')
    stamps = testing.write_sequence(path, frames=60, cameras=CAMERAS)
    out = str(tmp_path / 'out')
    argv = _driver(tmp_path, path, out, tracker_args=('--delay', '0.1'))
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    lines = []
    while True:
        line = proc.stdout.readline()
        assert line, f'run ended early: {lines}'
        lines.append(line)
        if line.startswith('progress: 10/'):
            break
    children = [int(p) for p in subprocess.run(['pgrep', '-P', str(proc.pid)],
                                               capture_output=True, text=True).stdout.split()]
    assert len(children) == len(CAMERAS) + 3  # segmentation x4, tracker, player, recorder
    os.killpg(proc.pid, signum)  # as the terminal's Ctrl-C: the whole process group
    out_text, err = proc.communicate(timeout=60)
    assert proc.returncode == status, err
    assert err == ''
    msgs, summary = _outputs(out)
    done = summary['frames_done']
    assert 10 <= done < len(stamps)
    name = signal.Signals(signum).name
    assert f'interrupted by {name} after {done} of {len(stamps)} frames' in out_text
    js = [bagio.stamp_of(m) for _, m in msgs['/joint_states']]
    st = [bagio.stamp_of(m) for _, m in msgs['/tracking_status']]
    assert st == stamps[:done] and js[:done] == stamps[:done]
    deadline = time.monotonic() + 5.0   # orphans are reaped by init, not at once
    while _descendants_alive(children) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _descendants_alive(children)


def test_realtime_accounts_for_every_frame(seq, tmp_path):
    path, stamps = seq
    out = str(tmp_path / 'out')
    argv = _driver(tmp_path, path, out, tracker_args=(), realtime=True, frame_timeout=3.0)
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    msgs, summary = _outputs(out)
    assert summary['mode'] == 'realtime'
    done = summary['frames_done']
    assert done + summary['missing_status'] == len(stamps)
    assert 'not kept up:' in r.stdout
    got = [bagio.stamp_of(m) for _, m in msgs['/joint_states']]
    assert got == sorted(got) and set(got) <= set(stamps) and len(got) == done


def test_repeat_restamps_later_passes(seq, tmp_path):
    """``--repeat 2`` (long load runs from a short bag): stamps keep increasing, all done."""
    path, stamps = seq
    out = str(tmp_path / 'out')
    argv = _driver(tmp_path, path, out, repeat=2)
    r = subprocess.run(argv, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    msgs, summary = _outputs(out)
    got = [bagio.stamp_of(m) for _, m in msgs['/joint_states']]
    shift = stamps[-1] - stamps[0] + (stamps[1] - stamps[0])
    assert got == stamps + [t + shift for t in stamps]
    assert summary['frames_done'] == summary['frames_total'] == 2 * len(stamps)
